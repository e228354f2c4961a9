"""What polishing ambiguous active sets costs and changes on NeuRO's planner game, side by side.

The ``qp`` backend settles inequalities whose dual and slack are within ``AMBIGUOUS_RATIO`` of
each other by polishing (``tbro.layers.qp_backend.settle_active_set``). For each planner case of
``layer_speed_small_qp.py`` (64 members), the same batch goes forward and backward with the
polish (ratio 1e4, the default) and without it (ratio 1: no row is ambiguous, the plain "dual >
slack" rule), interleaved; reported: members with an ambiguous row, members whose active set the
polish changed, the median forward + backward ms per member of each, and the largest relative
difference of the PICNN-parameter gradients.

    OMP_NUM_THREADS=1 python benchmarks/active_set_polish.py [--reps 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from layer_speed_small_qp import CASES, instance, run_once  # noqa: E402

from tbro.io import atomic_write_text  # noqa: E402
from tbro.layers import qp_backend as qb  # noqa: E402
from tbro.provenance import git_commit  # noqa: E402
from tbro_domains.navigation.path_library import PathLibrary  # noqa: E402
from tbro_domains.navigation.planner import SearchPlanner  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--out", type=Path, default=RESULTS / "active_set_polish.md")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    settle = qb.settle_active_set
    count = {"ambiguous": 0, "moved": 0}

    def counting(p_, a_, b, q, z, s, nz, nn, dense, max_iter=4):
        zi, si = z[nz : nz + nn], s[nz : nz + nn]
        amb = (zi < qb.AMBIGUOUS_RATIO * si) & (si < qb.AMBIGUOUS_RATIO * zi)
        act, system, note = settle(p_, a_, b, q, z, s, nz, nn, dense, max_iter)
        plain = np.concatenate([np.ones(nz, dtype=bool), zi > si, act[nz + nn :]])
        count["ambiguous"] += int(amb.any())
        count["moved"] += int(not np.array_equal(plain, act))
        return act, system, note

    qb.settle_active_set = counting
    lines = [f"Polishing ambiguous active sets on the planner game: {a.batch} members, median of "
             f"{a.reps} interleaved repetitions, ms per member (commit {git_commit()}, 1 thread).",
             "", "| case | members with an ambiguous row | active set changed | fwd+bwd polish | "
             "fwd+bwd plain rule | max rel. gradient difference |", "|---|---|---|---|---|---|"]
    saved = qb.AMBIGUOUS_RATIO
    try:
        for name, E, tau, n in CASES:
            lib = PathLibrary(E, tau)
            net, x, q = instance(lib, n, a.batch, seed=3)
            planner = SearchPlanner.from_picnn(lib, net, backend="qp", temperature=0.1)
            times: dict[float, list[float]] = {1e4: [], 1.0: []}
            grads, seen = {}, {}
            for rep in range(a.reps + 1):  # the first round warms up (discarded)
                for ratio in (1e4, 1.0):
                    qb.AMBIGUOUS_RATIO = ratio
                    count.update(ambiguous=0, moved=0)
                    _, both, out = run_once(planner, net, x, q, a.batch, n)
                    if rep:
                        times[ratio].append(both)
                    grads[ratio], seen[ratio] = out["grads"], dict(count)
            diff = max(float((u - v).abs().max() / (u.abs().max() + 1e-300))
                       for u, v in zip(grads[1e4], grads[1.0], strict=True))
            ms = {r: 1e3 * statistics.median(t) / a.batch for r, t in times.items()}
            lines.append(f"| {name} | {seen[1e4]['ambiguous']} | {seen[1e4]['moved']} | "
                         f"{ms[1e4]:.2f} | {ms[1.0]:.2f} | {diff:.1e} |")
            print(lines[-1], flush=True)
    finally:
        qb.AMBIGUOUS_RATIO = saved
        qb.settle_active_set = settle
    atomic_write_text(a.out, "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
