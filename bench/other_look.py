"""A run folder's detector and poses on unseen frames of other looks than its own val split: new layouts, other
cameras, light, depth and photographs, and another draw of unseen instances.

    .venv/bin/python bench/other_look.py --run runs/default [--frames 100] [--looks a,b] [--set eval.KEY=VALUE]

Looks (each a val split of the run's own config with another data seed; none tuned to):
- ``noisy-room``: the synthetic room, depth noise on (``data.noise``: the sensor model of datagen/noise.py);
- ``noisy-photo``: CAMERA-style compositing over photographs (``background: images``; the colour
  photographs that scikit-image ships, ``pip install scikit-image``), depth noise on. The photographs have no
  depth, so the written depth is the objects' alone;
- ``real275``: REAL275's intrinsics, the camera 0.45-0.8 m from the objects, 4-10 objects, dim light (point
  lights at a third to half the power, a third of the ambient light), depth noise on, the room;
- ``other-photos``: as noisy-photo over photographs of other sources: matplotlib's sample photographs and,
  where scikit-learn is installed, its two (``--backgrounds DIR`` replaces both photo sets);
- ``unseen-draw``: another draw of unseen instances (a mesh library of another seed), the room, exact depth.

For each look: ``datagen render``; ``pipeline detect`` with the run's detector checkpoint (COCO AP);
``pipeline predict --run`` with the run's detector and again with the ground-truth masks
(``--masks``, bench/gt_detections.py), each with ``--set``; ``pipeline evaluate-results`` on both. Prints
the share of objects found (detections matched to an instance at mask IoU >= 0.5, over the instances), mask
AP50 and the pose mAP of both, and appends a row per look to BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.record import append_row, load_note  # noqa: E402

# scikit-image's bundled photographs (colour; the grey ones as grey RGB)
PHOTOS = ("astronaut", "chelsea", "coffee", "rocket", "hubble_deep_field", "immunohistochemistry", "retina",
          "stereo_motorcycle", "grass", "gravel", "brick", "camera")
SEED = 7  # other layouts and views than the run's own val split (seed 0)


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def _call(args: list[str], log: Path) -> None:
    print("$", " ".join(args), f">> {log}", flush=True)
    with log.open("a") as fh:
        code = subprocess.call(args, stdout=fh, stderr=subprocess.STDOUT, cwd=REPO)
    if code:
        sys.exit(f"bench/other_look.py: `{' '.join(args[:2])}` failed (exit {code}); see {log}")


LOOKS = ("noisy-room", "noisy-photo", "real275", "other-photos", "unseen-draw")
REAL275_K = {"fx": 591.0125, "fy": 590.16775, "cx": 322.525, "cy": 244.11084}
OTHER_SEED = 1  # the mesh library of the unseen-draw look (the run's own: seed 0)


def _write_rgb(path: Path, img: np.ndarray) -> None:
    import cv2

    img = np.repeat(img[:, :, None], 3, 2) if img.ndim == 2 else img[:, :, :3]
    if img.dtype != np.uint8:
        img = (np.clip(img, 0, 1) * 255).astype(np.uint8)
    cv2.imwrite(str(path), np.ascontiguousarray(img[:, :, ::-1]))


def photo_folder(out: Path) -> Path:
    """The colour photographs of scikit-image's data folder, copied into ``out``."""
    try:
        import skimage.data
    except ImportError:
        sys.exit("bench/other_look.py: the photographs come from scikit-image (pip install scikit-image), "
                 "or give --backgrounds DIR")
    out.mkdir(parents=True, exist_ok=True)
    for name in PHOTOS:
        img = getattr(skimage.data, name)()
        _write_rgb(out / f"{name}.png", img[0] if isinstance(img, tuple) else img)  # a stereo pair: its left image
    return out


def other_photo_folder(out: Path) -> Path:
    """Photographs of other sources than scikit-image: matplotlib's sample photographs, scikit-learn's if there."""
    import matplotlib
    import matplotlib.image

    out.mkdir(parents=True, exist_ok=True)
    sample = Path(matplotlib.get_data_path()) / "sample_data"
    for name in ("grace_hopper.jpg", "Minduka_Present_Blue_Pack.png"):
        if (sample / name).is_file():
            _write_rgb(out / f"mpl_{Path(name).stem}.png", matplotlib.image.imread(sample / name))
    try:
        from sklearn.datasets import load_sample_images

        for k, img in enumerate(load_sample_images().images):
            _write_rgb(out / f"sklearn_{k}.png", img)
    except ImportError:
        pass
    if not any(out.glob("*.png")):
        sys.exit("bench/other_look.py: no photographs of other sources found (matplotlib's sample data)")
    return out


def look_config(run: Path, look: str, frames: int, photos: Path | None, out: Path, workdir: Path = REPO) -> Path:
    """The look's config: the run's with its data changed (its relative mesh path resolved from ``workdir``)."""
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    data = cfg["data"]
    data["meshes"] = str(workdir / data.get("meshes", "data/meshes"))
    data["seed"] = SEED
    data["splits"] = {"val": {"frames": frames, "instances": "val"}}
    data["noise"] = dict(data.get("noise") or {}, enabled=look != "unseen-draw")
    data["background"] = {"mode": "images", "images": str(photos)} if photos is not None else {"mode": "room"}
    if look == "real275":
        data["camera"] = dict(data.get("camera") or {}, **REAL275_K, distance=[0.45, 0.8])
        data["scene"] = dict(data.get("scene") or {}, min_objects=4, max_objects=10)
        data["lights"] = dict(data.get("lights") or {}, intensity=[2.0, 12.0], directional_intensity=[0.5, 2.0],
                              ambient=[0.07, 0.17])
    if look == "unseen-draw":
        data["meshes"] = str(out / "meshes")
    cfg["dataset"] = str(out / "frames")
    cfg["name"] = f"{cfg['name']}-{look}"
    path = out / "config.yaml"
    out.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def objects_found(frames: Path, detections: Path) -> tuple[int, int]:
    """(instances matched by a detection of score >= min_score with mask IoU >= 0.5, instances) of a split."""
    from pipelines.data.frames import detections_path, open_source, read_detections
    from pipelines.detection.data import frame_instances

    source = open_source(frames, "val")
    hit = total = 0
    for p in source.prefixes:
        inst = frame_instances(str(source.root / p))
        det = read_detections(detections_path(detections, p))
        masks = det["masks"].transpose(2, 0, 1)
        for m in inst.masks:
            total += 1
            if len(masks):
                iou = (masks & m).sum((1, 2)) / np.maximum((masks | m).sum((1, 2)), 1)
                hit += bool(iou.max() >= 0.5)
    return hit, total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", default="runs/default", help="a run folder of pipeline run train-eval")
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--backgrounds", help="a folder of background images (default: scikit-image's photographs)")
    ap.add_argument("--out", default="runs/other-look")
    ap.add_argument("--workdir", default=str(REPO), help="where the run's relative paths lie (its working directory)")
    ap.add_argument("--looks", default=",".join(LOOKS), help=f"of {', '.join(LOOKS)}")
    ap.add_argument("--set", action="append", default=[], metavar="eval.KEY=VALUE",
                    help="how pipeline predict recovers the poses (its --set)")
    ap.add_argument("--detector-only", action="store_true",
                    help="COCO AP and objects found only (a run folder of pipeline train-detector: no pose network)")
    ap.add_argument("--no-record", action="store_true")
    args = ap.parse_args()
    run, root = REPO / args.run, REPO / args.out
    bin_ = REPO / ".venv" / "bin"
    looks = args.looks.split(",")
    unknown = sorted(set(looks) - set(LOOKS))
    if unknown:
        sys.exit(f"bench/other_look.py: unknown looks {unknown} (expected some of {', '.join(LOOKS)})")
    photos = {}
    if "noisy-photo" in looks:
        photos["noisy-photo"] = Path(args.backgrounds) if args.backgrounds else photo_folder(root / "photos")
    if "other-photos" in looks:
        photos["other-photos"] = Path(args.backgrounds) if args.backgrounds else \
            other_photo_folder(root / "photos-other")
    sets = [x for item in args.set for x in ("--set", item)]
    rows = []
    for look in looks:
        out = root / look
        log = out / "bench.log"
        cfg = look_config(run, look, args.frames, photos.get(look), out, Path(args.workdir).resolve())
        frames = out / "frames"
        if look == "unseen-draw":
            _call([str(bin_ / "datagen"), "meshes", "--config", str(cfg), "--split", "val", "--count",
                   str(yaml.safe_load(cfg.read_text())["meshes"]["val"]), "--seed", str(OTHER_SEED), "--out",
                   str(out / "meshes")], log)
        _call([str(bin_ / "datagen"), "render", "--config", str(cfg), "--out", str(frames)], log)
        _call([str(bin_ / "pipeline"), "detect", "--config", str(cfg), "--checkpoint",
               str(run / "checkpoints" / "detector_last.pt"), "--split", "val", "--out", str(out / "detections")], log)
        coco = json.loads((out / "detections" / "coco_metrics.json").read_text())
        hit, total = objects_found(frames, out / "detections")
        _call([str(bin_ / "python"), "bench/gt_detections.py", "--root", str(frames), "--split", "val", "--out",
               str(out / "gt_masks")], log)
        pose = {"detector": {}, "gt masks": {}}
        hows = (("detector", []), ("gt masks", ["--masks", str(out / "gt_masks")]))
        for how, extra in () if args.detector_only else hows:
            pred = out / f"predict_{how.replace(' ', '_')}"
            shutil.rmtree(pred, ignore_errors=True)
            # the dataset root as input: frames are named val/<scene>/<frame>, as the detections files are
            _call([str(bin_ / "pipeline"), "predict", "--run", str(run), "--input", str(frames), "--out", str(pred),
                   *extra, *sets], log)
            _call([str(bin_ / "pipeline"), "evaluate-results", "--results", str(pred / "results"), "--out",
                   str(pred / "metrics.json")], log)
            pose[how] = json.loads((pred / "metrics.json").read_text())["published"]
        row = [look, " ".join([args.run, *args.set]), f"{hit} / {total} ({100 * hit / max(total, 1):.1f} %)",
               _pct(coco["segm"]["AP50"]),
               ", ".join(f"{c} {_pct(v['AP50'])}" for c, v in coco["segm"]["per_class"].items()),
               " / ".join(_pct(pose["detector"].get(k)) for k in ("3D50", "10deg5cm", "5deg5cm")),
               " / ".join(_pct(pose["gt masks"].get(k)) for k in ("3D50", "10deg5cm", "5deg5cm"))]
        rows.append(row)
        print(" | ".join(row), flush=True)
    if not args.no_record:
        for row in rows:
            append_row("other-look", ["look", "run", "objects found", "mask AP50", "mask AP50 per category",
                                      "3D50 / 10°5cm / 5°5cm, run's detector", "same, ground-truth masks", "load"],
                       [*row, load_note()])


if __name__ == "__main__":
    main()
