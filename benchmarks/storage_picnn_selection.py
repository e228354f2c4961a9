"""PICNN set of the storage benchmark: hidden width and ε chosen on the validation split only.

For every (``picnn_hidden``, ``picnn_eps``) of the sweep, train the ETO PICNN predictor of one seed
exactly as the benchmark does (same seed, splits, trainer settings: the model equals the
benchmark's ETO model of that configuration) and record what selection may look at, never the
test split (``StorageDomain.validation_metrics``): the validation task loss ($/day) and coverage
of the robust decisions over the set calibrated on the calibration split at level α, and the ε
ratio (median on calibration days of the ε-term of the score over its learned part; below 1 the
learned part dominates). The rule: among the configurations whose ε ratio is below 1, the lowest
validation task loss.

    python benchmarks/storage_picnn_selection.py                   # the committed sweep
    python benchmarks/storage_picnn_selection.py --epss 0.05,0.01,0.002,0.0005

One row per configuration in ``benchmarks/results/storage_picnn_selection.csv`` (resumable: a rerun
skips the configurations done; refuses rows of other code), and the table with the command, the
commit and the choice in ``storage_picnn_selection.md``.
"""

from __future__ import annotations

import argparse
import math
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import pandas as pd
import torch

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import tbro  # noqa: E402
from tbro_domains.storage.domain import StorageDomain  # noqa: E402

RESULTS = REPO / "benchmarks" / "results"
KEY = ["seed", "alpha", "picnn_hidden", "picnn_eps"]


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",") if v]


def _ints(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data-path", default="", help="storage_data.csv (default: $TBRO_PJM_DATA "
                   "or ../shared/data/pjm/storage_data.csv from the repo root)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--alpha", type=float, default=0.1)
    p.add_argument("--hiddens", type=_ints, default=[16, 64], help="picnn_hidden values")
    p.add_argument("--epss", type=_floats, default=[0.05, 0.01, 0.002], help="picnn_eps values")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override another StorageConfig key of the 'full' preset (repeatable)")
    p.add_argument("--out", default=str(RESULTS / "storage_picnn_selection.csv"))
    return p.parse_args(argv)


def evaluate_config(hidden: int, eps: float, seed: int, alpha: float,
                    extra: dict[str, Any]) -> dict[str, Any]:
    """Train the ETO PICNN predictor of (``hidden``, ``eps``, ``seed``) as the benchmark's runner
    does and return its validation figures (the test split is not read)."""
    cfg = {"seeds": [seed], "sets": ["picnn"], "methods": ["eto"], "alphas": [alpha],
           "picnn_hidden": hidden, "picnn_eps": eps, **extra}
    domain = StorageDomain.from_preset("full", cfg)
    splits = domain.data(seed)
    t0 = time.perf_counter()
    torch.manual_seed(seed)  # as tbro.experiment.train_eto_job
    model = domain.make_predictor("picnn", splits)
    hist = tbro.ETOTrainer(domain.train_config("eto", seed, alpha), progress=False).fit(
        model, splits)
    eto_seconds = time.perf_counter() - t0
    vm = domain.validation_metrics("picnn", model, splits, alpha, domain.task(splits))
    vals = [h["val"] for h in hist if h.get("val") is not None and h["epoch"] >= 0]
    return {"seed": seed, "alpha": alpha, "picnn_hidden": hidden, "picnn_eps": eps,
            "eps_ratio": vm["picnn_eps_ratio"], "val_task_loss": vm["val_task_loss"],
            "val_coverage": vm["val_coverage"], "val_q": vm["val_q"],
            "val_pred_loss": min(vals) if vals else math.nan, "epochs": len(vals),
            "eto_seconds": eto_seconds, "seconds": time.perf_counter() - t0,
            **tbro.provenance.provenance({"domain": domain.name,
                                          **tbro.config.to_dict(domain.config)})}


def choose(rows: pd.DataFrame) -> pd.Series | None:
    """The lowest validation task loss among the rows whose ε ratio is below 1 (None if none)."""
    ok = rows[(rows["eps_ratio"] < 1) & rows["val_task_loss"].notna()]
    if ok.empty:
        return None
    return ok.sort_values(["val_task_loss", "picnn_hidden", "picnn_eps"]).iloc[0]


def write_markdown(rows: pd.DataFrame, path: Path) -> None:
    """The sweep as a table, with the commands, the commit and the choice."""
    rows = rows.sort_values(["picnn_hidden", "picnn_eps"], ascending=[True, False])
    best = choose(rows)
    lines = ["# PICNN set: hidden width and ε chosen on the validation split", ""]
    lines += [f"`{c}`" for c in dict.fromkeys(rows["command"].astype(str))] + [""]
    lines += [
        f"Commit {', '.join(sorted(set(rows['commit'].astype(str))))}, code hash "
        f"{', '.join(sorted(set(rows['code_hash'].astype(str))))}. ETO PICNN predictor of seed "
        f"{', '.join(map(str, sorted(set(rows['seed']))))} at α = "
        f"{', '.join(f'{a:g}' for a in sorted(set(rows['alpha'])))} trained as in the benchmark; "
        "validation split only (210 days; the test split is not read). ε ratio: median on "
        "calibration days of ε‖y − μ − y_ref‖₁ over the learned part of the score (< 1: the "
        "learned part dominates). Validation task loss: realised cost ($/day, lower is better) "
        "of the robust decisions over the split-conformal set; coverage on the validation days.",
        "",
        "| picnn_hidden | picnn_eps | ε ratio | val task loss $/day | val coverage | val q "
        "| val pred loss | epochs | ETO s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows.itertuples():
        mark = "**" if best is not None and (r.picnn_hidden, r.picnn_eps) == (
            best["picnn_hidden"], best["picnn_eps"]) else ""
        lines.append(f"| {mark}{r.picnn_hidden}{mark} | {mark}{r.picnn_eps:g}{mark} | "
                     f"{r.eps_ratio:.3f} | {r.val_task_loss:.3f} | {r.val_coverage:.3f} | "
                     f"{r.val_q:.4f} | {r.val_pred_loss:.4f} | {r.epochs} | {r.eto_seconds:.0f} |")
    lines.append("")
    if best is None:
        lines.append("No configuration has ε ratio < 1: extend the sweep (smaller ε).")
    else:
        lines.append(f"Chosen (lowest validation task loss with ε ratio < 1): picnn_hidden = "
                     f"{int(best['picnn_hidden'])}, picnn_eps = {best['picnn_eps']:g} (ε ratio "
                     f"{best['eps_ratio']:.3f}, validation task loss {best['val_task_loss']:.3f} "
                     f"$/day, coverage {best['val_coverage']:.3f}).")
    tbro.io.atomic_write_text(path, "\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(1)
    out = Path(args.out)
    extra: dict[str, Any] = {"data_path": args.data_path}
    for item in args.overrides:
        k, _, v = item.partition("=")
        extra[k] = tbro.config.parse_value(v)
    code = tbro.provenance.code_hash()
    command = " ".join(["python benchmarks/storage_picnn_selection.py",
                        shlex.join(sys.argv[1:] if argv is None else argv)]).strip()
    old = pd.read_csv(out) if out.exists() else pd.DataFrame(columns=KEY + ["code_hash"])
    if set(old["code_hash"].astype(str)) - {code}:
        raise SystemExit(f"{out} holds rows of other code (code_hash "
                         f"{sorted(set(old['code_hash'].astype(str)))}, this is {code}): "
                         "use another --out")
    done = {(int(r.seed), float(r.alpha), int(r.picnn_hidden), float(r.picnn_eps))
            for r in old.itertuples()}
    for hidden in args.hiddens:
        for eps in args.epss:
            if (args.seed, args.alpha, hidden, eps) in done:
                continue
            row = {**evaluate_config(hidden, eps, args.seed, args.alpha, extra),
                   "command": command}
            print(f"hidden {hidden} eps {eps:g}: ratio {row['eps_ratio']:.3f}, val task loss "
                  f"{row['val_task_loss']:.3f}, val coverage {row['val_coverage']:.3f} "
                  f"({row['seconds']:.0f} s)", flush=True)
            tbro.io.append_csv_row(out, row)
    rows = pd.read_csv(out)
    write_markdown(rows, out.with_suffix(".md"))
    best = choose(rows)
    print("chosen: none with ratio < 1" if best is None else
          f"chosen: picnn_hidden={int(best['picnn_hidden'])} picnn_eps={best['picnn_eps']:g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
