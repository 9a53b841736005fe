"""The run report: metrics.json, report.md (paper-style tables), AP-vs-threshold plots, drawn boxes.

metrics.json holds the ``evaluate-results`` summary (``published`` / ``corrected`` / ``per_class``
/ ``images``, fractions in [0, 1]) plus ``chamfer_x1e3`` (per category) and ``run`` (what was
trained on, for how long, with which model). report.md shows the same numbers x 100, beside the
paper's CAMERA25 / REAL275 rows, which are marked as such: ours are this project's synthetic data.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from common.fileio import atomic_write, atomic_write_text  # noqa: E402
from pipelines.evaluation.protocol import NOCSMetrics
from pipelines.evaluation.summary import TURNED_DEG  # noqa: E402

TABLE_KEYS = ("3D50", "3D75", "5deg2cm", "5deg5cm", "10deg2cm", "10deg5cm", "10deg10cm")
HEADERS = ("3D50", "3D75", "5°2cm", "5°5cm", "10°2cm", "10°5cm", "10°10cm")
# The paper's Table III (mAP %), for reference only: real CAMERA25 / REAL275 data.
PAPER_ROWS = {
    "6D-ViT, CAMERA25 (paper)": (93.5, 88.5, 72.6, 76.7, 82.3, 88.0, 89.3),
    "6D-ViT, REAL275 (paper)": (83.1, 64.4, 38.2, 41.9, 59.1, 67.9, 69.9),
    "SPD, CAMERA25 (paper)": (93.2, 83.1, 54.3, 59.0, 73.3, 81.5, None),
}
# The paper's Table IV, CAMERA25 reconstruction Chamfer (x 1e-3) of 6D-ViT.
PAPER_CHAMFER = {"bottle": 0.68, "bowl": 0.12, "camera": 0.85, "can": 0.18, "laptop": 0.29, "mug": 0.15}


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def _cd(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def _row(name: str, summary: dict) -> str:
    return f"| {name} | " + " | ".join(_fmt(summary.get(k)) for k in TABLE_KEYS) + " |"


def plot_curves(metrics: NOCSMetrics, out: Path) -> list[Path]:
    """AP vs 3D IoU, rotation and translation thresholds (the paper's Figs. 8, 9 and 11)."""
    made = []
    for name, (x, ap), xlabel in (
        ("ap_iou.png", metrics.iou_curve(), "3D IoU threshold"),
        ("ap_rotation.png", metrics.rotation_curve(), "rotation error threshold (degrees)"),
        ("ap_translation.png", metrics.translation_curve(), "translation error threshold (cm)"),
    ):
        fig, ax = plt.subplots(figsize=(5.2, 3.6), dpi=110)
        for c, cat in enumerate(metrics.classes):
            ax.plot(x, 100 * ap[c], lw=1.3, label=cat)
        ax.plot(x, 100 * ap[-1], "k--", lw=2.0, label="mean")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("AP (%)")
        ax.set_ylim(0, 101)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
        ax.set_title(f"{xlabel.split(' threshold')[0]} ({metrics.formula} IoU)" if "IoU" in xlabel
                     else xlabel.split(" threshold")[0])
        fig.tight_layout()
        path = out / name
        atomic_write(path, lambda p, fig=fig: fig.savefig(p, format="png"))
        plt.close(fig)
        made.append(path)
    return made


def write_metrics(out: Path, summary: dict, chamfer: dict, run: dict) -> dict:
    data = dict(summary)
    data["chamfer_x1e3"] = chamfer
    data["run"] = run
    atomic_write_text(out / "metrics.json", json.dumps(data, indent=2) + "\n")
    return data


def _det_rows(det: dict) -> list[str]:
    """COCO box and mask AP (%) of the detector, overall and per category."""
    cats = list(det["segm"]["per_class"])
    lines = [
        "| | AP | AP50 | AP75 | " + " | ".join(f"{c} AP50" for c in cats) + " |",
        "|---" * (4 + len(cats)) + "|",
    ]
    for kind, name in (("segm", "mask"), ("bbox", "box")):
        m = det[kind]
        lines.append(f"| {name} | {_fmt(m['AP'])} | {_fmt(m['AP50'])} | {_fmt(m['AP75'])} | "
                     + " | ".join(_fmt(m["per_class"][c]["AP50"]) for c in cats) + " |")
    return lines


def _failures(errors: dict) -> tuple[int, int]:
    return sum(e["scale_failures"] for e in errors.values()), sum(e["pairs"] for e in errors.values())


def _error_rows(data: dict[str, Any]) -> list[str]:
    """The error split (pipelines/evaluation/error_split.py): medians per category and the scale failures."""
    blocks = [("ground-truth masks", data.get("errors"))]
    if data.get("with_detections") is not None:
        blocks.insert(0, ("detections", data["with_detections"].get("errors")))
    lines = ["", "## Where the poses go wrong (medians per category; pairs by 2D box IoU >= 0.5)", "",
             "| category | masks | pairs | rotation error ° | translation error cm | size, predicted / true | "
             "scale failures |", "|---|---|---|---|---|---|---|"]
    for name, errors in blocks:
        if not errors:
            continue
        for c, e in errors.items():
            f = (lambda x, d: "-" if x is None or x != x else f"{x:.{d}f}")  # noqa: E731  (nan: no pairs)
            lines.append(f"| {c} | {name} | {e['pairs']} | {f(e['rotation_deg'], 1)} | {f(e['translation_cm'], 1)} | "
                         f"{f(e['size_ratio'], 2)} | {e['scale_failures']} |")
    lines += ["", "A scale failure is a pose whose box is more than twice, or less than half, the size of its "
              "object (box diagonals)."]
    for name, errors in blocks:
        if errors:
            n, m = _failures(errors)
            lines.append(f"- {name}: {n} scale failures in {m} poses.")
    return lines


def _pose_recovery(run: dict[str, Any], wd: dict[str, Any] | None) -> str:
    if not run.get("scale_check") and not run.get("refine"):
        return "Umeyama + RANSAC (the paper's)"
    text = "Umeyama + RANSAC"
    if run.get("scale_check"):
        sizes = f"; {run['size_range']}" if run.get("size_range") else ""
        text += (f", each scale checked against the depth image (pipelines/pose/scale_check.py, not in the "
                 f"paper{sizes}): {run['scales_corrected']} of {run['eval_instances']} corrected with "
                 f"ground-truth masks")
        if wd is not None:
            text += f", {wd['scales_corrected']} of {wd['instances']} on detections"
    if run.get("refine"):
        turned = f"{run.get('poses_turned', 0)} of {run['eval_instances']} turned by more than {TURNED_DEG:.0f}°"
        spans = {c: v for c, v in (run.get("refine_span_deg") or {}).items() if v < 180}
        spans = "".join(f"; {c}'s search within {v:g}° of the network's heading" for c, v in spans.items())
        about = (", upright categories about the support plane's normal (pipelines/pose/support.py)"
                 if run.get("refine_support") else "")
        text += (f"; then each pose refined against the depth, a heading search and ICP (pipelines/pose/refine.py, "
                 f"not in the paper{about}{spans}): {turned} with ground-truth masks")
        if wd is not None:
            text += f", {wd.get('poses_turned', 0)} of {wd['instances']} on detections"
    if run.get("reject_frayed"):
        text += "; each mask's frayed edge left out of the network's points (pipelines/data/frayed.py)"
    return text


def _category_rows(data: dict[str, Any], cats: list[str]) -> list[str]:
    """A row per category, each followed by its row before the refinement where the run has those."""
    before = (data.get("unrefined") or {}).get("per_class")
    lines = []
    for c in cats:
        lines.append(_row(c, data["per_class"][c]))
        if before is not None and c in before:
            lines.append(_row(f"{c}, before the refinement", before[c]))
    return lines


def write_report_md(out: Path, data: dict[str, Any], images: list[str], mask_images: list[str] = ()) -> Path:
    run = data["run"]
    wd = data.get("with_detections")
    det = data.get("detection")
    lines = [f"# Run report: {run.get('name', '')}", ""]
    lines += [
        "## What was trained and evaluated",
        f"- Model: {run['model']} ({run['parameters']:,} parameters), crop {run['img_size']}, "
        f"{run['n_pts']} points.",
        f"- Training data: {run['train_data']}.",
        f"- Training: {run['epochs']} epochs, {run['train_steps']} steps of batch {run['batch_size']}, "
        f"{run['train_minutes']:.1f} min on {run['device']}"
        + (" (stopped by the time budget)" if run.get("stopped_by_budget") else "") + ".",
        f"- Evaluation data: {run['eval_data']}; {data['images']} images, {run['eval_instances']} instances "
        f"with ground-truth masks; {run['pose_failures']} RANSAC failures (identity pose).",
        f"- Pose recovery: {_pose_recovery(run, wd)}.",
        f"- Priors: {run['priors']}.",
    ]
    if det is not None:
        unit = det.get("train_unit", "images")
        lines.append(f"- Detector: {det['detector']}, trained {det['train_minutes']:.1f} min ({det['train_images']} "
                     f"{unit}, {det['train_epochs']} epochs); detections with score >= {det['min_score']} feed the "
                     f"pose network; {det['frames_per_s']} frames/s.")
    if wd is not None:
        lines.append(f"- On detections ({wd['detections']}): {wd['instances']} detected instances, "
                     f"{wd['pose_failures']} RANSAC failures.")
    lines += [
        "",
        f"## Pose (mAP %, mean over the {len(data['per_class'])} categories)",
        "",
        "| | " + " | ".join(HEADERS) + " |",
        "|---" * (len(HEADERS) + 1) + "|",
    ]
    if wd is not None:
        lines += [_row("ours, detections (the paper's protocol), published IoU", wd["published"]),
                  _row("ours, detections, corrected IoU", wd["corrected"])]
        if wd.get("unrefined"):
            lines.append(_row("ours, detections, before the refinement, published IoU", wd["unrefined"]["published"]))
    lines += [
        _row("ours, ground-truth masks, published IoU formula", data["published"]),
        _row("ours, ground-truth masks, corrected IoU formula", data["corrected"]),
    ]
    if data.get("unrefined"):
        lines.append(_row("ours, ground-truth masks, before the refinement, published IoU",
                          data["unrefined"]["published"]))
    nocs = set(data["per_class"]) == set(PAPER_CHAMFER)  # the paper's rows mean the six NOCS categories
    for name, vals in PAPER_ROWS.items() if nocs else ():
        lines.append(f"| {name} | " + " | ".join("-" if v is None else f"{v:.1f}" for v in vals) + " |")
    lines += [
        "",
        ("The paper's rows are measured on the real CAMERA25 / REAL275 benchmarks; ours on this project's "
         "synthetic frames of unseen instances. They are shown for scale, not as a like-for-like comparison. "
         if nocs else "The paper's rows are left out: this run's categories are not the six NOCS ones. ")
        + "'published' reproduces the 3D IoU of every paper's evaluation code (bounds taken per corner "
        "instead of per axis); 'corrected' takes the bounds per axis.",
        "",
        "The paper's numbers are on Mask R-CNN detections; the ground-truth-mask rows isolate the pose "
        "network from the detector.",
        "",
        "## Per category (mAP %, published IoU formula, ground-truth masks)",
        "",
        "| category | " + " | ".join(HEADERS) + " |",
        "|---" * (len(HEADERS) + 1) + "|",
    ]
    cats = list(data["per_class"])  # the run's categories, in class-id order
    lines += _category_rows(data, cats)
    if wd is not None:
        lines += ["", "## Per category on detections (mAP %, published IoU formula)", "",
                  "| category | " + " | ".join(HEADERS) + " |", "|---" * (len(HEADERS) + 1) + "|"]
        lines += _category_rows(wd, cats)
    if data.get("unrefined"):
        lines += ["", "'before the refinement': the network's poses through Umeyama + RANSAC and the scale check "
                  "alone, as the paper's pipeline has them."]
    if det is not None:
        seen = "unseen instances" if run["eval_data"].startswith("synthetic") else "the eval split"
        lines += ["", f"## Detection (COCO AP %, pycocotools, {det['frames']} frames of {seen})", ""]
        lines += _det_rows(det)
    lines += _error_rows(data)
    ch = data["chamfer_x1e3"]
    lines += [
        "",
        "## Reconstruction (Chamfer distance x 1e-3, prior + D vs the GT model)",
        "",
        "| | " + " | ".join(cats) + " | mean |",
        "|---" * (len(cats) + 2) + "|",
        "| ours | " + " | ".join(_cd(ch.get(c)) for c in cats) + f" | {_cd(ch.get('mean'))} |",
        "| 6D-ViT, CAMERA25 (paper) | " + " | ".join(f"{PAPER_CHAMFER[c]:.2f}" if c in PAPER_CHAMFER else "-"
                                                     for c in cats)
        + f" | {np.mean(list(PAPER_CHAMFER.values())):.2f} |",
        "",
        "## AP vs threshold",
        "",
        "![AP vs 3D IoU](ap_iou.png) ![AP vs rotation](ap_rotation.png) ![AP vs translation](ap_translation.png)",
        "",
        "## Boxes (ground truth green, prediction red" + (", poses on detections)" if wd is not None else ")"),
        "",
    ]
    lines += [f"![{Path(p).stem}]({p})" for p in images]
    if mask_images:
        lines += ["", "## Detected masks (category and score)", ""]
        lines += [f"![{Path(p).stem}]({p})" for p in mask_images]
    path = out / "report.md"
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path
