"""How far the navigation layout splits are from training (``layouts.split_distance_report``).

For each house family of the train / val / test splits ("rooms", the earlier default, and
"house", the current one), each size and each split: every layout's Hamming distance (cells whose
wall / free state differs) to its *nearest* layout of the whole training pool (1000 training
seeds), with min / median / mean / max. test_family is the held-out "bsp" family, measured
against the same family's training pool. Writes ``benchmarks/results/nav_layout_distance.{md,json}``.

    python benchmarks/nav_layout_distance.py [--sizes 11,17] [--families rooms,house]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from tbro.io import atomic_write_text
from tbro.provenance import provenance
from tbro_domains.navigation.layouts import SPLITS, split_distance_report, training_pool

RESULTS = Path(__file__).resolve().parent / "results"


def build(sizes: list[int], families: list[str]) -> list[dict]:
    rows = []
    for family in families:
        for size in sizes:
            for split in SPLITS:
                rep = split_distance_report(split, None, size, family)
                rows.append(rep)
    return rows


def table(rows: list[dict]) -> str:
    lines = [
        "# Navigation layouts: distance of each split to the training pool",
        "",
        "Distance = number of cells whose wall/free state differs (Hamming distance of the wall",
        "maps); for each layout of a split, the distance to its nearest layout of the whole",
        "training pool (`training_pool(size, family)`: the distinct layouts of training seeds",
        "0-999). Splits at their default sizes (train 20, val / test / test_family 50).",
        "`rooms` is the earlier train/val/test family, `house` the current default; test_family",
        "is the held-out `bsp` family in both. Command: `python benchmarks/nav_layout_distance.py`.",
        "",
        "| train family | size | split | family | layouts | pool | min | median | mean | max |",
        "|---|---:|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['train_family']} | {r['size']} | {r['split']} | {r['family']} | {r['n_layouts']} "
            f"| {r['pool_size']} | {r['min']} | {r['median']:g} | {r['mean']:.2f} | {r['max']} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="11,17")
    p.add_argument("--families", default="rooms,house")
    p.add_argument("--out", type=Path, default=RESULTS / "nav_layout_distance")
    args = p.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    families = args.families.split(",")
    rows = build(sizes, families)
    prov = provenance({"sizes": sizes, "families": families})
    md = table(rows) + (f"\n`python benchmarks/nav_layout_distance.py` at commit {prov['commit']}, "
                        f"code_hash {prov['code_hash']}, config_hash {prov['config_hash']}.\n")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out.with_suffix(".md"), md)
    pools = {f"{f}:{s}": len(training_pool(s, f)) for f in families for s in sizes}
    atomic_write_text(args.out.with_suffix(".json"), json.dumps(
        {"rows": rows, "pool_sizes": pools, **prov}, indent=1, default=str) + "\n")
    print(md)


if __name__ == "__main__":
    main()
