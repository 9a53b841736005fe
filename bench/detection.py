"""The detector benchmark: the detector of configs/bench.yaml trained for its steps, COCO AP on the unseen
instances, and a pose checkpoint scored with ground-truth masks and on those detections.

    .venv/bin/python bench/detection.py                                  # runs/bench-detector
    .venv/bin/python bench/detection.py --pose-run runs/bench-6dvit      # + both pose tables of that run
    .venv/bin/python bench/detection.py --report-only                    # tables of finished runs

Steps: the config's meshes, priors and frames (bench/accuracy.py's prepare); `pipeline
train-detector` (resumes; every core); `pipeline detect` over the whole val split (COCO box and
mask AP with pycocotools, runs/bench-detector/detections/coco_metrics.json); then, when the pose
run has a checkpoint, `pipeline eval` of it with `eval.masks: detections` on those files, which
writes both pose tables (ground-truth masks, detections) into that run's metrics.json. Prints
markdown tables and appends a history row to BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.accuracy import prepare  # noqa: E402
from bench.record import append_row, load_note  # noqa: E402

CATS = ("bottle", "bowl", "camera", "can", "laptop", "mug")
KEYS = ("3D50", "3D75", "5deg2cm", "5deg5cm", "10deg2cm", "10deg5cm", "10deg10cm")


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def _run(args: list[str], log: Path) -> None:
    cmd = [str(REPO / ".venv" / "bin" / "pipeline"), *args]
    print("$", " ".join(cmd[1:]), f"> {log}", flush=True)
    with log.open("a") as fh:
        code = subprocess.call(cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=REPO)
    if code:
        sys.exit(f"bench/detection.py: `pipeline {args[0]}` failed (exit {code}); see {log}")


def tables(det_dir: Path, pose_run: Path | None) -> tuple[list[str], dict]:
    coco = json.loads((det_dir / "coco_metrics.json").read_text())
    unit = coco.get("train_unit", "images")
    lines = [f"Detector: {coco['detector']}, {coco['train_minutes']:.1f} min of training ({coco['train_images']} "
             f"{unit}, {coco['train_epochs']} epochs); {coco['frames']} frames of unseen instances, "
             f"{coco['frames_per_s']} frames/s.", "",
             "| COCO AP (%) | AP | AP50 | AP75 | " + " | ".join(CATS) + " (AP50) |",
             "|---" * (4 + len(CATS)) + "|"]
    for kind, name in (("segm", "mask"), ("bbox", "box")):
        m = coco[kind]
        lines.append(f"| {name} | {_pct(m['AP'])} | {_pct(m['AP50'])} | {_pct(m['AP75'])} | "
                     + " | ".join(_pct(m["per_class"][c]["AP50"]) for c in CATS) + " |")
    facts = {"mask_AP50": coco["segm"]["AP50"], "box_AP50": coco["bbox"]["AP50"], "coco": coco}
    if pose_run is not None and (pose_run / "metrics.json").is_file():
        m = json.loads((pose_run / "metrics.json").read_text())
        if "with_detections" in m:
            lines += ["", f"Pose ({pose_run}, mAP %, published IoU):", "",
                      "| masks | " + " | ".join(KEYS) + " |", "|---" * (len(KEYS) + 1) + "|",
                      "| ground truth | " + " | ".join(_pct(m["published"][k]) for k in KEYS) + " |",
                      "| detections | " + " | ".join(_pct(m["with_detections"]["published"][k]) for k in KEYS) + " |"]
            facts["pose"] = m
    return lines, facts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/bench.yaml")
    ap.add_argument("--out", default="runs/bench-detector", help="the detector's run folder")
    ap.add_argument("--pose-run", default="runs/bench-6dvit", help="a pose run of the same config to score")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config overrides")
    ap.add_argument("--report-only", action="store_true", help="print (and record) the tables of finished runs")
    ap.add_argument("--no-record", action="store_true", help="do not append a row to BENCHMARKS.md")
    args = ap.parse_args()
    out, pose_run = REPO / args.out, REPO / args.pose_run
    sets = [x for s in args.set for x in ("--set", s)]
    if not args.report_only:
        prepare(args.config, args.set)
        out.mkdir(parents=True, exist_ok=True)
        log = out.with_suffix(".log")
        t0 = time.perf_counter()
        _run(["train-detector", "--config", args.config, "--out", str(out), "--resume", *sets], log)
        minutes = (time.perf_counter() - t0) / 60
        _run(["detect", "--config", args.config, "--checkpoint", str(out / "checkpoints" / "detector_last.pt"),
              "--out", str(out / "detections"), *sets], log)
        if (pose_run / "checkpoints" / "last.pt").is_file():
            _run(["eval", "--config", args.config, "--out", str(pose_run), "--set", "detector=null",
                  "--set", "eval.masks=detections", "--set", f"eval.detections={out / 'detections'}", *sets], log)
        print(f"detector trained {minutes:.1f} min in this invocation")
    lines, facts = tables(out / "detections", pose_run)
    print("\n".join(lines))
    if not args.no_record:
        pose = facts.get("pose")
        append_row("detector", ["config", "train min", "mask AP / AP50 / AP75", "box AP50", "mask AP50 per category",
                                "pose 3D50 / 10°5cm, GT masks -> detections", "load"],
                   [args.config, f"{facts['coco']['train_minutes']:.0f}",
                    " / ".join(_pct(facts["coco"]["segm"][k]) for k in ("AP", "AP50", "AP75")),
                    _pct(facts["box_AP50"]),
                    ", ".join(f"{c} {_pct(facts['coco']['segm']['per_class'][c]['AP50'])}" for c in CATS),
                    "-" if pose is None else
                    f"{_pct(pose['published']['3D50'])} / {_pct(pose['published']['10deg5cm'])} -> "
                    f"{_pct(pose['with_detections']['published']['3D50'])} / "
                    f"{_pct(pose['with_detections']['published']['10deg5cm'])}", load_note()])


if __name__ == "__main__":
    main()
