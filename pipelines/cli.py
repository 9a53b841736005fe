"""`pipeline`: model summary, training, evaluation and the end-to-end job.

Each subcommand's handler imports its module lazily so that `pipeline --help` stays fast and
importing this module never parses arguments.
"""

from __future__ import annotations

import argparse
import sys

from datagen.errors import UserError


def _model_summary(args: argparse.Namespace) -> None:
    from pipelines.model_summary import print_model_summary

    print_model_summary(rgb=args.rgb, point=args.point, variant=args.variant, img_size=args.img_size,
                        repeats=args.repeats)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pipeline", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("model-summary", help="parameter counts and CPU forward latency of a network, as JSON",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--rgb", default="pixelformer", choices=["pixelformer", "psp", "pvt"], help="RGB backbone")
    p.add_argument("--point", default="pointformer", choices=["pointformer", "mlp", "pt"], help="point backbone")
    p.add_argument("--variant", default="paper", choices=["paper", "lite"], help="network size")
    p.add_argument("--img-size", type=int, default=None, help="crop size S (default: the variant's)")
    p.add_argument("--repeats", type=int, default=5, help="timed forward passes for the latency")
    p.set_defaults(func=_model_summary)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        args.func(args)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
