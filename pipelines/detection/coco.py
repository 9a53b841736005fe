"""COCO box and mask AP of detections, with pycocotools (the kept COCO evaluator).

Ground truth: every category instance of each frame (``data.frame_instances``: _mask.png ids
with a 1..K class in _meta.txt), its box from the mask, ``iscrowd`` 0. Detections: every detection
above 0.05. AP is COCO's: mean over IoU 0.50:0.95 (AP), at 0.50 (AP50) and 0.75 (AP75), all areas,
100 detections per image; per category from COCOeval's precision array. Fractions in [0, 1];
None for a category without ground truth.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Sequence

import numpy as np

from datagen.categories import NOCS
from pipelines.detection.data import Instances, masks_to_boxes
from pipelines.detection.infer import FrameDetections


def _rle(mask: np.ndarray) -> dict:
    from pycocotools import mask as mask_utils

    rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    rle["counts"] = rle["counts"].decode("ascii")
    return rle


def _xywh(box: np.ndarray) -> list[float]:
    x1, y1, x2, y2 = (float(v) for v in box)
    return [x1, y1, x2 - x1, y2 - y1]


def coco_metrics(gts: list[Instances], dets: list[FrameDetections], names: Sequence[str] = NOCS.names) -> dict:
    """{"bbox": {...}, "segm": {...}}, each {"AP", "AP50", "AP75", "per_class": {category: {AP, AP50, AP75}}},
    for frames given in the same order as ground truth and detections; class id k + 1 is ``names[k]``."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    if len(gts) != len(dets):
        raise ValueError(f"need one detections entry per ground-truth frame, got {len(dets)} and {len(gts)}")
    images, anns, results = [], [], []
    for i, (gt, det) in enumerate(zip(gts, dets)):
        H, W = det.masks.shape[1:] if det.masks.ndim == 3 else gt.masks.shape[1:]
        images.append({"id": i, "height": int(H), "width": int(W)})
        for m, c, box in zip(gt.masks, gt.class_ids, masks_to_boxes(gt.masks)):
            anns.append({"id": len(anns) + 1, "image_id": i, "category_id": int(c), "segmentation": _rle(m),
                         "area": float(m.sum()), "bbox": _xywh(box), "iscrowd": 0})
        for m, c, s, box in zip(det.masks, det.class_ids, det.scores, det.boxes):
            results.append({"image_id": i, "category_id": int(c), "segmentation": _rle(m), "score": float(s),
                            "bbox": _xywh(box)})
    cats = [{"id": k + 1, "name": n} for k, n in enumerate(names)]
    out = {}
    with contextlib.redirect_stdout(io.StringIO()):  # pycocotools prints its progress
        coco = COCO()
        coco.dataset = {"images": images, "annotations": anns, "categories": cats}
        coco.createIndex()
        for kind in ("bbox", "segm"):
            if not results:
                out[kind] = _empty(gts, names)
                continue
            ev = COCOeval(coco, coco.loadRes([dict(r) for r in results]), kind)
            ev.evaluate()
            ev.accumulate()
            ev.summarize()
            out[kind] = _summary(ev, gts, names)
    return out


def _ap(prec: np.ndarray) -> float | None:
    valid = prec[prec > -1]
    return float(valid.mean()) if valid.size else None


def _present(gts: list[Instances]) -> set[int]:
    return {int(c) for g in gts for c in g.class_ids}


def _summary(ev, gts: list[Instances], names: Sequence[str]) -> dict:
    # precision: (T IoU thresholds, R recall points, K categories, A areas, M max-dets); area "all" = 0,
    # 100 detections = the last max-dets setting
    p = ev.eval["precision"][:, :, :, 0, -1]
    t50 = int(np.argmin(np.abs(ev.params.iouThrs - 0.5)))
    t75 = int(np.argmin(np.abs(ev.params.iouThrs - 0.75)))
    present = _present(gts)
    per = {}
    for k, cat_id in enumerate(ev.params.catIds):
        name = names[cat_id - 1]
        per[name] = ({"AP": _ap(p[:, :, k]), "AP50": _ap(p[t50, :, k]), "AP75": _ap(p[t75, :, k])}
                     if cat_id in present else {"AP": None, "AP50": None, "AP75": None})
    return {"AP": float(ev.stats[0]), "AP50": float(ev.stats[1]), "AP75": float(ev.stats[2]), "per_class": per}


def _empty(gts: list[Instances], names: Sequence[str]) -> dict:
    present = _present(gts)
    per = {c: {k: (0.0 if k2 + 1 in present else None) for k in ("AP", "AP50", "AP75")}
           for k2, c in enumerate(names)}
    return {"AP": 0.0, "AP50": 0.0, "AP75": 0.0, "per_class": per}
