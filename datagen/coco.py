"""A rendered dataset's instance masks as COCO instance annotations (cocodataset.org's format, what pycocotools,
detectron2's ``register_coco_instances`` and mmdetection's ``CocoDataset`` read): one ``<split>.json`` a split.

- ``images``: id (1.., in the split list's order), ``file_name`` the frame's ``_color.png`` relative to the
  dataset root (give the dataset folder as the image root), width, height.
- ``annotations``: one per object of the set's categories with visible pixels (distractors, class 0, are
  left out): ``segmentation`` the visible mask as compressed RLE (``{"size": [h, w], "counts": str}``),
  ``area`` its pixel count, ``bbox`` [x, y, w, h] of the mask, ``iscrowd`` 0, ``category_id`` the class id.
- ``categories``: the set's, ids 1..K as its class ids (for the NOCS six: 1 bottle ... 6 mug).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from datagen import nocs_io
from datagen.export import Dataset


def write_coco(ds: Dataset, out: Path, progress: bool = True) -> None:
    from pycocotools import mask as mask_utils

    cats = [{"id": ds.categories.class_id(c.name), "name": c.name, "supercategory": "object"}
            for c in ds.categories]
    for split, prefixes in ds.frames.items():
        images, anns = [], []
        for image_id, prefix in enumerate(tqdm(prefixes, desc=f"coco {split}", unit="frame", disable=not progress,
                                               leave=False), start=1):
            src = ds.root / prefix
            inst = nocs_io.read_mask(f"{src}_mask.png")
            h, w = inst.shape
            images.append({"id": image_id, "file_name": f"{prefix}_color.png", "width": int(w), "height": int(h)})
            for line in nocs_io.read_meta(f"{src}_meta.txt"):
                if line.class_id <= 0:
                    continue
                m = inst == line.inst_id
                if not m.any():
                    continue
                rle = mask_utils.encode(np.asfortranarray(m.astype(np.uint8)))
                bbox = [float(x) for x in mask_utils.toBbox(rle)]
                rle["counts"] = rle["counts"].decode("ascii")
                anns.append({"id": len(anns) + 1, "image_id": image_id, "category_id": int(line.class_id),
                             "segmentation": rle, "area": int(m.sum()), "bbox": bbox, "iscrowd": 0})
        data = {"info": {"description": f"{ds.root.name} {split}, from datagen export"}, "images": images,
                "annotations": anns, "categories": cats}
        (out / f"{split}.json").write_text(json.dumps(data) + "\n")
