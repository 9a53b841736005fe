"""`pipeline`: model summary, training, detection, evaluation and the end-to-end job.

``train`` and ``train-detector`` also run data-parallel under torchrun (pipelines/training/distributed.py):
``torchrun --nproc-per-node K -m pipelines.cli train --config FILE --out DIR``.

Each subcommand's handler imports its module lazily so that `pipeline --help` stays fast and
importing this module never parses arguments.
"""

from __future__ import annotations

import argparse
import sys

from common.errors import run_cli
from common.locks import FolderLock
from model.backbones import POINT_BACKBONES, RGB_BACKBONES


def _model_summary(args: argparse.Namespace) -> None:
    from pipelines.model_summary import print_model_summary

    print_model_summary(rgb=args.rgb, point=args.point, variant=args.variant, img_size=args.img_size,
                        repeats=args.repeats)


def _evaluate_results(args: argparse.Namespace) -> None:
    from datagen.categories import NOCS
    from pipelines.config import load_pipeline_config
    from pipelines.evaluation.protocol import evaluate_results

    cats = NOCS if args.config is None else load_pipeline_config(args.config).categories
    summary = evaluate_results(args.results, args.out, cats)
    keys = list(summary["published"])
    print(f"{'':10s}" + "".join(f"{k:>10s}" for k in keys))
    for name in ("published", "corrected"):
        print(f"{name:10s}" + "".join(f"{100 * summary[name][k]:10.1f}" for k in keys))
    print(f"{summary['images']} images; mAP in %; wrote {args.out}")


def _run_train_eval(args: argparse.Namespace) -> None:
    from pipelines.run import run_train_eval

    run_train_eval(args.config, out=args.out, workers=args.workers, overrides=args.set)


def _train(args: argparse.Namespace) -> None:
    from pathlib import Path

    from common.configtools import save_config
    from pipelines.config import load_pipeline_config
    from pipelines.data.prepare import ensure_meshes, ensure_priors
    from pipelines.device import resolve_device
    from pipelines.run import make_validator
    from pipelines.training import distributed as ddp
    from pipelines.training.loop import train

    cfg = load_pipeline_config(args.config, args.set)
    run_dir = Path(args.out or Path("runs") / cfg.name)
    d = ddp.init_from_env(resolve_device(cfg.train.device))  # under torchrun: rank 0 makes and writes the files
    lock = None
    try:
        lock = FolderLock(run_dir, "run folder").acquire() if d.is_main else None  # torchrun's ranks: one writer
        if d.is_main:
            ensure_meshes(cfg)
            priors, _ = ensure_priors(cfg)
            save_config(cfg, run_dir / "config.yaml")
        ddp.barrier(d)
        if not d.is_main:
            priors, _ = ensure_priors(cfg)  # the file rank 0 built
        validate = make_validator(cfg, priors) if d.is_main else None
        res = train(cfg, run_dir, priors, resume=args.resume, validate=validate)
        if d.is_main:
            print(f"trained {res.epochs} epochs; checkpoint {res.checkpoint}"
                  + (f" ({d.world} processes)" if d.active else ""))
    finally:
        if lock is not None:
            lock.release()
        ddp.shutdown(d)


def _eval(args: argparse.Namespace) -> None:
    import json
    from pathlib import Path

    from pipelines.config import load_pipeline_config
    from pipelines.data.prepare import ensure_priors
    from pipelines.run import evaluate_run

    cfg = load_pipeline_config(args.config, args.set)
    run_dir = Path(args.out or Path("runs") / cfg.name)
    ckpt = Path(args.checkpoint) if args.checkpoint else run_dir / "checkpoints" / "last.pt"
    priors, how = ensure_priors(cfg)
    done = run_dir / "train_done.json"
    facts = json.loads(done.read_text()) if done.is_file() else {}
    with FolderLock(run_dir, "run folder"):
        data = evaluate_run(cfg, run_dir, priors, how, facts, checkpoint=ckpt)
    print(json.dumps({k: data[k] for k in ("published", "corrected", "images")}, indent=1))


def _train_detector(args: argparse.Namespace) -> None:
    from pathlib import Path

    from common.configtools import save_config
    from common.errors import UserError
    from pipelines.config import load_pipeline_config
    from pipelines.detection.train import train_detector
    from pipelines.device import resolve_device
    from pipelines.training import distributed as ddp

    cfg = load_pipeline_config(args.config, args.set)
    if cfg.detector is None:
        raise UserError(f"{args.config} has no detector: section")
    run_dir = Path(args.out or Path("runs") / cfg.name)
    d = ddp.init_from_env(resolve_device(cfg.detector.device))
    lock = None
    try:
        lock = FolderLock(run_dir, "run folder").acquire() if d.is_main else None  # torchrun's ranks: one writer
        if d.is_main:
            save_config(cfg, run_dir / "config.yaml")
        res = train_detector(cfg, run_dir, resume=args.resume)
        if d.is_main:
            print(f"trained the detector {res.epochs} epochs; checkpoint {res.checkpoint}"
                  + (f" ({d.world} processes)" if d.active else ""))
    finally:
        if lock is not None:
            lock.release()
        ddp.shutdown(d)


def _detect(args: argparse.Namespace) -> None:
    import dataclasses
    from pathlib import Path

    from common.errors import UserError
    from pipelines.config import load_pipeline_config
    from pipelines.data.sources import resolve_source
    from pipelines.run import run_detector

    cfg = load_pipeline_config(args.config, args.set)
    if cfg.detector is None:
        raise UserError(f"{args.config} has no detector: section")
    run_dir = Path("runs") / cfg.name
    ckpt = Path(args.checkpoint) if args.checkpoint else run_dir / "checkpoints" / "detector_last.pt"
    source = resolve_source(dataclasses.replace(cfg.eval.source, split=args.split), cfg)
    out = Path(args.out or run_dir / f"detections_{args.split}")
    coco = run_detector(cfg, ckpt, source, out, max_frames=args.max_frames or None)
    n = len(list(out.glob("results_*.pkl")))
    print(f"{n} detections files in {out}")
    if coco is not None:
        print(f"COCO mask AP {100 * coco['segm']['AP']:.1f}, AP50 {100 * coco['segm']['AP50']:.1f}, "
              f"box AP {100 * coco['bbox']['AP']:.1f}, AP50 {100 * coco['bbox']['AP50']:.1f} "
              f"({coco['frames']} frames; {out / 'coco_metrics.json'})")


def _workers(text: str) -> int | str:
    if text == "auto":
        return text
    if not text.isdigit():
        raise argparse.ArgumentTypeError(f"expected 'auto' or an integer >= 0, got {text!r}")
    return int(text)


def _predict(args: argparse.Namespace) -> None:
    from pipelines.predict.user_frames import predict_frames

    flags = (args.fx, args.fy, args.cx, args.cy)
    s = predict_frames(args.run, args.input, args.out, intrinsics=args.intrinsics, flags=flags, depth=args.depth,
                       depth_scale=args.depth_scale, masks=args.masks, min_score=args.min_score, device=args.device,
                       batch_size=args.batch_size, pose_workers=args.pose_workers, threads=args.threads,
                       overrides=args.set)
    for name, why in s.failed:
        print(f"failed: {name}: {why}")
    print(s.table())
    print(f"wrote {args.out}")
    if s.failed and not s.frames:
        from common.errors import UserError

        raise UserError(f"no frame could be processed ({len(s.failed)} failed, reasons above)")


def _config_args(p: argparse.ArgumentParser, config_help: str = "pipeline config (YAML)") -> None:
    """--config, --out and --set: what every subcommand that runs a config takes."""
    p.add_argument("--config", required=True, help=config_help)
    p.add_argument("--out", default=None, help="run folder (default: runs/<name>)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key, e.g. --set model.rgb=psp --set train.time_budget_min=30 (repeatable)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pipeline", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("model-summary", help="parameter counts and CPU forward latency of a network, as JSON",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--rgb", default="pixelformer", choices=list(RGB_BACKBONES), help="RGB backbone")
    p.add_argument("--point", default="pointformer", choices=list(POINT_BACKBONES), help="point backbone")
    p.add_argument("--variant", default="paper", choices=["paper", "lite"], help="network size")
    p.add_argument("--img-size", type=int, default=None, help="crop size S (default: the variant's)")
    p.add_argument("--repeats", type=int, default=5, help="timed forward passes for the latency")
    p.set_defaults(func=_model_summary)

    p = sub.add_parser("evaluate-results", help="NOCS metrics (published and corrected 3D IoU) of a results folder")
    p.add_argument("--results", required=True, help="folder of per-image results pickles (*.pkl, NOCS layout)")
    p.add_argument("--out", required=True, help="JSON file to write (fractions in [0, 1])")
    p.add_argument("--config", default=None, help="a config whose data.categories gives the class ids and their "
                   "symmetries (default: the six NOCS categories)")
    p.set_defaults(func=_evaluate_results)

    fmt = argparse.ArgumentDefaultsHelpFormatter
    p = sub.add_parser("run", help="end-to-end jobs")
    jobs = p.add_subparsers(dest="job", required=True, metavar="JOB")
    j = jobs.add_parser("train-eval", help="meshes, priors, frames, training, poses, metrics and report; resumes",
                        formatter_class=fmt)
    _config_args(j, "pipeline config (YAML), e.g. configs/default.yaml")
    j.add_argument("--workers", type=int, default=2, help="rendering processes")
    j.set_defaults(func=_run_train_eval)

    p = sub.add_parser("train", help="train the config's model (its meshes, priors and frames must exist)",
                       formatter_class=fmt)
    _config_args(p)
    p.add_argument("--resume", action="store_true", help="continue from the run folder's last checkpoint")
    p.set_defaults(func=_train)

    p = sub.add_parser("train-detector", help="train the config's detector (Mask R-CNN) on its training frames",
                       formatter_class=fmt)
    _config_args(p)
    p.add_argument("--resume", action="store_true", help="continue from the run folder's last detector checkpoint")
    p.set_defaults(func=_train_detector)

    p = sub.add_parser("detect", help="detections of a split in SPD's layout (results_<split>_<scene>_<frame>.pkl), "
                       "and COCO AP where the frames have masks", formatter_class=fmt)
    p.add_argument("--config", required=True, help="pipeline config (YAML) with a detector: section")
    p.add_argument("--checkpoint", default=None, help="detector checkpoint (default: runs/<name>/checkpoints/"
                   "detector_last.pt)")
    p.add_argument("--split", default="val", help="split of the config's eval source")
    p.add_argument("--out", default=None, help="folder of detections files (default: runs/<name>/detections_<split>)")
    p.add_argument("--max-frames", type=int, default=0, help="a subset spread over the split (0: all frames)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    p.set_defaults(func=_detect)

    p = sub.add_parser("predict", help="6D poses and sizes in your own RGB-D frames, with a run's detector and "
                       "pose network", formatter_class=fmt)
    p.add_argument("--run", required=True, help="run folder of `pipeline run train-eval` (checkpoints, config, priors)")
    p.add_argument("--input", required=True, help="folder of <prefix>_color.png + <prefix>_depth.png (searched "
                   "recursively), or one colour image with --depth")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--depth", default=None, help="the depth image of a single --input colour image")
    p.add_argument("--intrinsics", default=None, help="JSON with fx, fy, cx, cy [, width, height] (default: "
                   "intrinsics.json at the input's root)")
    for k in ("fx", "fy", "cx", "cy"):
        p.add_argument(f"--{k}", type=float, default=None, help=f"intrinsics {k} (pixels), instead of a file")
    p.add_argument("--depth-scale", type=float, default=1.0, help="millimetres per depth unit")
    p.add_argument("--masks", default=None, help="folder of given masks in the detections layout (replaces the "
                   "detector)")
    p.add_argument("--min-score", type=float, default=None, help="detections kept (default: the run's "
                   "detector.min_score; 0 with --masks)")
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"], help="where the networks run")
    p.add_argument("--batch-size", type=int, default=4, help="frames per detector batch")
    p.add_argument("--pose-workers", type=_workers, default=None, metavar="N|auto",
                   help="processes for the scale check and refinement (default: the run's eval.pose_workers)")
    p.add_argument("--threads", type=int, default=None, metavar="N",
                   help="torch's intra-op threads of the networks (default: the run's eval.threads; 0: torch's)")
    p.add_argument("--set", action="append", default=[], metavar="eval.KEY=VALUE",
                   help="override how the run recovers poses, e.g. eval.refine=false")
    p.set_defaults(func=_predict)

    p = sub.add_parser("eval", help="poses, NOCS metrics and report of a checkpoint on the config's eval split",
                       formatter_class=fmt)
    _config_args(p)
    p.add_argument("--checkpoint", default=None, help="checkpoint (default: <run>/checkpoints/last.pt)")
    p.set_defaults(func=_eval)
    return parser


def main(argv: list[str] | None = None) -> int:
    return run_cli(build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
