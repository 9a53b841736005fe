"""`datagen`: procedural meshes, mean-shape priors and NOCS-format renders.

    datagen meshes --category all --split train --count 20 --out data/meshes
    datagen priors --per-category 50 --out data/priors.npy
    datagen render --config configs/tiny.yaml --shard 0 --num-shards 1 --out data/tiny
    datagen render --config configs/bench.yaml --shard auto --out data/bench   # in a Slurm array task
    datagen verify --config configs/tiny.yaml --out data/tiny
    datagen export --format bop --dataset data/tiny --out data/tiny_bop   # or --format coco

Importing this module never parses arguments; handlers import their stage lazily.
"""

from __future__ import annotations

import argparse
import sys

from common.errors import run_cli


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got '{text}'") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def _non_negative(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got '{text}'") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {v}")
    return v


def _categories(config: str | None):
    """The category set of a config's ``data.categories`` (the NOCS six without a config)."""
    from datagen.categories import NOCS
    from datagen.dataset_config import load_categories

    return NOCS if config is None else load_categories(config)


def _meshes(args: argparse.Namespace) -> None:
    from datagen.library_cli import make_meshes

    make_meshes(category=args.category, split=args.split, count=args.count, out=args.out, seed=args.seed,
                categories=_categories(args.config))


def _priors(args: argparse.Namespace) -> None:
    from datagen.priors import make_priors

    make_priors(per_category=args.per_category, out=args.out, seed=args.seed, iterations=args.iterations,
                categories=_categories(args.config))


def _shard(text: str) -> str | int:
    return "auto" if text == "auto" else _non_negative(text)


def _render(args: argparse.Namespace) -> None:
    from datagen.shard_plan import resolve_shard
    from datagen.shard_writer import render_shard

    shard = resolve_shard(args.shard, args.num_shards)
    if shard.source != "command line":
        print(f"shard {shard.index} of {shard.count} ({shard.source})", file=sys.stderr, flush=True)
    render_shard(config=args.config, shard=shard.index, num_shards=shard.count, out=args.out,
                 frames=args.frames, workers=args.workers, seed=args.seed, split=args.split)


def _verify(args: argparse.Namespace) -> int:
    from datagen.shard_writer import resolve_config
    from datagen.verify import verify_dataset

    cfg = resolve_config(args.config, args.frames, args.seed, args.split)
    report = verify_dataset(cfg, args.out, splits=[args.split] if args.split else None, num_shards=args.num_shards,
                            remove_incomplete=args.remove_incomplete)
    print(report.text())
    return 0 if report.ok else 1


def _export(args: argparse.Namespace) -> None:
    from datagen.export import export_dataset

    out = export_dataset(args.format, args.dataset, args.out, tuple(args.split or ()), args.overwrite, args.meshes)
    print(f"wrote {out} ({args.format})")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="datagen", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    fmt = argparse.ArgumentDefaultsHelpFormatter

    p = sub.add_parser("meshes", help="write category instances (procedural, a mesh folder, ShapeNetCore) and SPD "
                       "point sets", formatter_class=fmt)
    p.add_argument("--category", default="all", help="a category of the set, or all")
    p.add_argument("--config", default=None, help="a config whose data.categories is the set (default: the six "
                   "NOCS categories)")
    p.add_argument("--split", default="train", help="train, val or test (disjoint instance sets)")
    p.add_argument("--count", type=_positive, required=True, help="instances per category")
    p.add_argument("--out", required=True, help="library root folder")
    p.add_argument("--seed", type=_non_negative, default=0, help="library seed")
    p.set_defaults(func=_meshes)

    p = sub.add_parser("priors", help="category mean shapes (K, 1024, 3) from training instances",
                       formatter_class=fmt)
    p.add_argument("--config", default=None, help="a config whose data.categories is the set (default: the six "
                   "NOCS categories)")
    p.add_argument("--per-category", type=_positive, required=True, help="training instances per category")
    p.add_argument("--out", required=True, help="output .npy file")
    p.add_argument("--seed", type=_non_negative, default=0, help="library seed of the training instances")
    p.add_argument("--iterations", type=_positive, default=30, help="Chamfer-barycentre iterations")
    p.set_defaults(func=_priors)

    p = sub.add_parser("render", help="render one shard of the dataset a config describes", formatter_class=fmt)
    p.add_argument("--config", required=True, help="dataset config (YAML)")
    p.add_argument("--shard", type=_shard, default=0, help="shard index I in [0, N), or 'auto': from a Slurm array "
                   "(SLURM_ARRAY_TASK_ID) or a Kubernetes Indexed Job (JOB_COMPLETION_INDEX)")
    p.add_argument("--num-shards", type=_positive, default=None, help="number of shards N (default: 1, or "
                   "SLURM_ARRAY_TASK_COUNT with --shard auto)")
    p.add_argument("--out", required=True, help="dataset root folder")
    p.add_argument("--frames", type=_positive, default=None, help="override the config's frame count")
    p.add_argument("--workers", type=_positive, default=1, help="rendering processes on this machine")
    p.add_argument("--seed", type=_non_negative, default=None, help="override the config's seed")
    p.add_argument("--split", default=None, help="render only this split (default: every split in the config)")
    p.set_defaults(func=_render)

    p = sub.add_parser("verify", help="after all shards: missing or incomplete frames by shard, totals, checksum; "
                       "exit status 1 when incomplete", formatter_class=fmt)
    p.add_argument("--config", required=True, help="dataset config (YAML) the dataset was rendered from")
    p.add_argument("--out", required=True, help="dataset root folder")
    p.add_argument("--num-shards", type=_positive, default=None, help="shards it was rendered in (default: from "
                   "its manifests)")
    p.add_argument("--frames", type=_positive, default=None, help="the --frames the render was given, if any")
    p.add_argument("--seed", type=_non_negative, default=None, help="the --seed the render was given, if any")
    p.add_argument("--split", default=None, help="check only this split")
    p.add_argument("--remove-incomplete", action="store_true", help="delete the files of incomplete frames, so that "
                   "re-running their shards renders them again")
    p.set_defaults(func=_verify)

    p = sub.add_parser("export", help="a rendered dataset in BOP's layout or as COCO instance annotations, into a "
                       "new folder", formatter_class=fmt)
    p.add_argument("--format", required=True, help="bop or coco")
    p.add_argument("--dataset", required=True, help="the rendered dataset's folder (only read)")
    p.add_argument("--out", required=True, help="the destination: a new or empty folder")
    p.add_argument("--split", action="append", default=None, help="a split to export (repeatable; default: all)")
    p.add_argument("--meshes", default=None, help="bop: the mesh library, where it is no longer at the "
                   "datagen_config.yaml's data.meshes")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty --out")
    p.set_defaults(func=_export)
    return parser


def main(argv: list[str] | None = None) -> int:
    return run_cli(build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
