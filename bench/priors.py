"""Realism of the built priors: Chamfer distance of each built category mean to SPD's published means.

    .venv/bin/python bench/priors.py --per-category 50            # builds, then compares
    .venv/bin/python bench/priors.py --priors data/priors.npy      # compares an existing file

Prints a markdown table (x 1e-3; rows: built prior, columns: reference category) and whether
each category meets the target (own distance < 2.0e-3 and smallest in its row). A second table
separates shape from size: the uniform scale s (about the origin) that brings each built prior
nearest its reference, and the distance there. SPD's means are decoded mean embeddings, smaller
than the unit-diagonal instances they average (bench/camera_reference.py measures how much).
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench.record import append_row  # noqa: E402
from datagen.categories import CATEGORIES  # noqa: E402
from datagen.priors import build_priors, distance_table, load_priors, scale_aligned_chamfer  # noqa: E402

REFERENCE = Path(__file__).resolve().parents[1] / "assets" / "spd_mean_shapes.npy"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-category", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument("--priors", default=None, help="an existing priors .npy instead of building")
    ap.add_argument("--reference", default=str(REFERENCE))
    ap.add_argument("--no-record", action="store_true", help="do not append the row to BENCHMARKS.md")
    args = ap.parse_args()
    t0 = time.perf_counter()
    if args.priors:
        priors = load_priors(args.priors)
        what = args.priors
    else:
        priors = build_priors(args.per_category, args.seed, args.iterations)
        what = f"built from {args.per_category} training instances per category, seed {args.seed}"
    elapsed = time.perf_counter() - t0
    reference = load_priors(args.reference)
    table = distance_table(priors, reference) * 1e3
    print(f"priors: {what} ({elapsed:.1f} s on {platform.processor() or platform.machine()}, "
          f"{time.strftime('%Y-%m-%d')})")
    print("| built \\ reference | " + " | ".join(CATEGORIES) + " | target met |")
    print("|---" * (len(CATEGORIES) + 2) + "|")
    for c, cat in enumerate(CATEGORIES):
        ok = table[c, c] < 2.0 and int(np.argmin(table[c])) == c
        cells = [f"**{x:.2f}**" if j == c else f"{x:.2f}" for j, x in enumerate(table[c])]
        print(f"| {cat} | " + " | ".join(cells) + f" | {'yes' if ok else 'NO'} |")
    print()
    print("| category | box diagonal, built | box diagonal, reference | best uniform scale | Chamfer there (x 1e-3) |")
    print("|---|---|---|---|---|")
    for c, cat in enumerate(CATEGORIES):
        s, cd = scale_aligned_chamfer(priors[c].astype(np.float64), reference[c].astype(np.float64))
        diag = [float(np.linalg.norm(p.max(0) - p.min(0))) for p in (priors[c], reference[c])]
        print(f"| {cat} | {diag[0]:.3f} | {diag[1]:.3f} | {s:.3f} | {cd * 1e3:.2f} |")
    if not args.no_record:
        met = sum(table[c, c] < 2.0 and int(np.argmin(table[c])) == c for c in range(len(CATEGORIES)))
        append_row("priors", ["priors", *CATEGORIES, "categories meeting the target"],
                   [what, *(f"{table[c, c]:.2f}" for c in range(len(CATEGORIES))), f"{met} / {len(CATEGORIES)}"])


if __name__ == "__main__":
    main()
