"""A rendered dataset in BOP's layout (the BOP toolkit's docs/bop_datasets_format.md, BOP-scenewise), category-level:
each instance is an object id.

    camera.json                      fx, fy, cx, cy, width, height, depth_scale
    models/obj_NNNNNN.ply            the instance's mesh at its metric size, in mm, with vertex normals
    models/models_info.json          diameter, min_x/y/z, size_x/y/z (mm); symmetries_continuous (a
                                     continuous category: about y) / symmetries_discrete (N-fold: the N - 1
                                     turns about y, 4 x 4 row-major, mm)
    obj_categories.json              obj_id -> category, class id (the set's), model id, synset
    <split>/NNNNNN/                  one BOP scene per scene folder of the split (scene id = its number,
                                     image id = the frame's number in it)
        rgb/NNNNNN.png               the frame's _color.png
        depth/NNNNNN.png             its _depth.png: uint16, depth in mm = value x depth_scale (1.0)
        mask/NNNNNN_KKKKKK.png       amodal: the object rendered alone (K: its index in scene_gt)
        mask_visib/NNNNNN_KKKKKK.png the object's pixels of _mask.png
        scene_camera.json            cam_K (row-major), depth_scale
        scene_gt.json                cam_R_m2c (row-major), cam_t_m2c (mm), obj_id
        scene_gt_info.json           bbox_obj, bbox_visib, px_count_all, px_count_valid, px_count_visib,
                                     visib_fract, as the toolkit's calc_gt_info.py computes them
    test_targets_bop19.json          the val split's targets: im_id, inst_count, obj_id, scene_id

Frames. A model is in the frame of the label's pose, so that ``cam_R_m2c p + cam_t_m2c`` places it:
the plain NOCS model scaled by the instance's metric size s, and a mug in SPD's mug frame (p_mug =
s0 (p + T0), label scale s / s0): its model is s (p + T0), its translation the label's t - s R T0.
Model axes are NOCS's (y up), not BOP's z-up habit: the poses and symmetries say so exactly.

Objects: those of the set's categories that a frame shows (distractors are not objects of the dataset; an
object hidden entirely has no pose in the frame's files and is left out).

Silhouettes (mask/, px_count_all, bbox_obj) are rendered alone into a canvas three times the frame's
size, the frame in its middle (as calc_gt_info.py does), so they count the part outside the frame;
``mask/`` holds the frame's part. px_count_valid counts the silhouette's frame pixels with a depth reading,
px_count_visib the visible mask's pixels, visib_fract = px_count_visib / px_count_all.

The meshes come from the library that rendered the dataset: ``data.meshes`` of its datagen_config.yaml,
a path as it was given there (relative to where the dataset was rendered), looked up as it is, then
beside the dataset; ``--meshes`` names it where it moved.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from common.errors import UserError
from common.fileio import atomic_write, atomic_write_text, ensure_dir
from datagen import nocs_io
from datagen.export import Dataset


def find_library(ds: Dataset, meshes: str | None):
    """The mesh library of the dataset's instances (see the module doc)."""
    from datagen.library import MeshLibrary

    if meshes is not None:
        return MeshLibrary(meshes)
    named = Path(ds.meshes_named())
    for cand in ([named] if named.is_absolute() else [named, ds.root / named, ds.root.parent / named]):
        if (cand / "models").is_dir():
            return MeshLibrary(cand)
    raise UserError(f"the dataset's mesh library {named} (data.meshes of {ds.root / 'datagen_config.yaml'}, a "
                    f"path relative to where the dataset was rendered) is not found from here; give it with "
                    f"--meshes DIR")


def _json(path: Path, data) -> None:
    atomic_write_text(path, json.dumps(data, indent=1) + "\n")


def _png(path: Path, img: np.ndarray) -> None:
    _bytes(path, nocs_io.png_bytes(img))


def _bytes(path: Path, data: bytes) -> None:
    atomic_write(path, lambda p: p.write_bytes(data))


def _box(mask: np.ndarray, dx: int = 0, dy: int = 0) -> list[int]:
    """BOP's [x, y, w, h] of a mask (offset by -dx, -dy); [-1, -1, -1, -1] when empty."""
    from datagen.render import _count_and_box

    n, (x, y, w, h) = _count_and_box(mask)
    return [x - dx, y - dy, w, h] if n else [-1, -1, -1, -1]


def _symmetries(folds: int) -> dict:
    if folds == 0:
        return {"symmetries_continuous": [{"axis": [0, 1, 0], "offset": [0, 0, 0]}]}
    if folds >= 2:
        out = []
        for k in range(1, folds):
            a = 2 * np.pi * k / folds
            c, s = np.cos(a), np.sin(a)
            T = np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1]])
            out.append([float(round(x, 12)) for x in T.reshape(-1)])
        return {"symmetries_discrete": out}
    return {}


def _diameter(v: np.ndarray) -> float:
    """The largest distance between two vertices (over the convex hull's vertices)."""
    from scipy.spatial import ConvexHull

    h = v[ConvexHull(v).vertices] if len(v) >= 4 else v
    best = 0.0
    for i in range(0, len(h), 512):
        d = np.linalg.norm(h[i:i + 512, None] - h[None], axis=-1)
        best = max(best, float(d.max()))
    return best


def instances(ds: Dataset, library) -> dict:
    """{model id: InstanceMeta} of the library instances the exported splits draw from."""
    metas = {}
    for split in ds.frames:
        for m in library.instances(_library_split(ds, split), categories=ds.categories):
            metas.setdefault(m.model_id, m)
    return metas


def object_ids(metas, categories) -> dict[str, int]:
    """BOP's object id of each instance: 1.. in class id order, then model id (the same in every shard)."""
    order = sorted(metas, key=lambda m: (categories.class_id(m.category), m.model_id))
    return {m.model_id: k + 1 for k, m in enumerate(order)}


def write_models(categories, out: Path, library, metas: dict) -> dict[str, int]:
    """models/ and obj_categories.json for the instances ``metas``; {model id: obj id}."""
    import trimesh

    if not metas:
        raise UserError(f"mesh library {library.root} holds none of the dataset's instances")
    ids = object_ids(metas.values(), categories)
    order = sorted(metas.values(), key=lambda m: ids[m.model_id])
    models = ensure_dir(out / "models")
    info, cats = {}, {}
    for m in order:
        scene = library.load_scene(m)
        parts = [g for g in scene.dump() if len(g.faces)]
        v = np.concatenate([np.asarray(g.vertices, np.float64) for g in parts])
        offsets = np.cumsum([0] + [len(g.vertices) for g in parts[:-1]])
        f = np.concatenate([np.asarray(g.faces, np.int64) + o for g, o in zip(parts, offsets)])
        if m.category == "mug":  # SPD's mug frame, as the label
            v = v + np.asarray(m.mug_T0)
        v_mm = (v * m.scale * 1000.0).astype(np.float32).astype(np.float64)  # as the PLY holds them
        mesh = trimesh.Trimesh(v_mm, f, process=False)
        _bytes(models / f"obj_{ids[m.model_id]:06d}.ply",
               trimesh.exchange.ply.export_ply(mesh, encoding="binary", vertex_normal=True))
        lo, hi = v_mm.min(0), v_mm.max(0)
        info[str(ids[m.model_id])] = {
            "diameter": _diameter(v_mm), "min_x": float(lo[0]), "min_y": float(lo[1]), "min_z": float(lo[2]),
            "size_x": float(hi[0] - lo[0]), "size_y": float(hi[1] - lo[1]), "size_z": float(hi[2] - lo[2]),
            **_symmetries(categories[m.category].symmetry.folds)}
        cats[str(ids[m.model_id])] = {"category": m.category, "class_id": categories.class_id(m.category),
                                      "model_id": m.model_id, "synset": m.synset}
    _json(models / "models_info.json", info)
    _json(out / "obj_categories.json", cats)
    return ids


def _library_split(ds: Dataset, split: str) -> str:
    import yaml

    try:
        data = yaml.safe_load((ds.root / "datagen_config.yaml").read_text())["data"]
        return data["splits"][split].get("instances") or split
    except (OSError, KeyError, TypeError, AttributeError, yaml.YAMLError):
        return split


def camera_json(K: dict) -> dict:
    return {"cx": K["cx"], "cy": K["cy"], "depth_scale": 1.0, "fx": K["fx"], "fy": K["fy"], "height": K["height"],
            "width": K["width"]}


def write_bop(ds: Dataset, out: Path, meshes: str | None = None, progress: bool = True) -> None:
    """The BOP layout of ``ds`` into ``out`` (see the module doc)."""
    from datagen.render import AloneRenderer
    from datagen.scene import Intrinsics

    library = find_library(ds, meshes)
    metas = instances(ds, library)
    ids = write_models(ds.categories, out, library, metas)
    K = ds.intrinsics
    _json(out / "camera.json", camera_json(K))
    alone = AloneRenderer(Intrinsics(int(K["width"]), int(K["height"]), K["fx"], K["fy"], K["cx"], K["cy"]), library)
    try:
        for split, prefixes in ds.frames.items():
            scenes: dict[int, list[tuple[int, str]]] = {}
            for prefix in prefixes:
                folder, frame = prefix.split("/")[-2:]
                scenes.setdefault(int(folder), []).append((int(frame), prefix))
            for scene_id, frames in tqdm(sorted(scenes.items()), desc=f"bop {split}", unit="scene",
                                         disable=not progress, leave=False):
                d = out / split / f"{scene_id:06d}"
                entries = {}
                for im_id, prefix in frames:
                    src = ds.root / prefix
                    objects = nocs_io.read_gt_info(f"{src}_gt_info.json")["objects"]
                    entries[im_id] = write_frame(d, im_id, Path(f"{src}_color.png").read_bytes(),
                                                 Path(f"{src}_depth.png").read_bytes(),
                                                 nocs_io.read_depth(f"{src}_depth.png"),
                                                 nocs_io.read_mask(f"{src}_mask.png"), objects, ids, metas, alone,
                                                 K, f"{src}_gt_info.json", fragment=False)
                write_scene(d, entries)
    finally:
        alone.close()
    write_targets(out)


def write_frame(d: Path, im_id: int, color_png: bytes, depth_png: bytes, depth: np.ndarray, inst: np.ndarray,
                objects: list[dict], ids: dict, metas: dict, alone, K: dict, where: str, fragment: bool = True,
                summary: dict | None = None) -> dict:
    """One frame into scene folder ``d``: rgb/, depth/, mask/, mask_visib/ and its entries of the scene's three JSON
    files, returned; with ``fragment`` also kept in ``d/.frames/IMID.json``, written last (the frame is whole)."""
    name = f"{im_id:06d}"
    for sub in ("rgb", "depth", "mask", "mask_visib"):
        ensure_dir(d / sub)
    _bytes(d / "rgb" / f"{name}.png", color_png)
    _bytes(d / "depth" / f"{name}.png", depth_png)
    # the objects of the set's categories that the frame shows (one with no visible pixel has no pose on disk)
    objects = [o for o in objects if o["class_id"] > 0 and "cam_T_obj" in o]
    gts, infos = [], []
    for k, o in enumerate(objects):
        meta = metas.get(o["model_id"])
        if meta is None:
            raise UserError(f"{where}: instance {o['model_id']} is not in the mesh library")
        cam_T_obj = np.asarray(o["cam_T_obj"], np.float64)
        s = float(np.linalg.norm(cam_T_obj[:3, 0]))
        R, t = cam_T_obj[:3, :3] / s, cam_T_obj[:3, 3].copy()
        if meta.category == "mug":  # the label's pose in SPD's mug frame
            t = t - s * R @ np.asarray(meta.mug_T0)
        gts.append({"cam_R_m2c": [float(x) for x in R.reshape(-1)], "cam_t_m2c": [float(x) for x in t * 1000.0],
                    "obj_id": ids[o["model_id"]]})
        large = alone.silhouette(meta, cam_T_obj)
        amodal = alone.crop(large)
        visib = inst == o["inst_id"]
        _png(d / "mask" / f"{name}_{k:06d}.png", amodal.astype(np.uint8) * 255)
        _png(d / "mask_visib" / f"{name}_{k:06d}.png", visib.astype(np.uint8) * 255)
        n_all, n_visib = int(large.sum()), int(visib.sum())
        infos.append({"bbox_obj": _box(large, alone.mx, alone.my), "bbox_visib": _box(visib),
                      "px_count_all": n_all, "px_count_valid": int((amodal & (depth > 0)).sum()),
                      "px_count_visib": n_visib, "visib_fract": n_visib / n_all if n_all else 0.0})
    entry = {"scene_camera": {"cam_K": [K["fx"], 0.0, K["cx"], 0.0, K["fy"], K["cy"], 0.0, 0.0, 1.0],
                              "depth_scale": 1.0}, "scene_gt": gts, "scene_gt_info": infos}
    if fragment:  # with the frame's summary for the render's manifest (not part of BOP's files)
        atomic_write_text(ensure_dir(d / FRAGMENTS) / f"{name}.json", json.dumps(entry | {"summary": summary}) + "\n")
    return entry


def frame_summary(d: Path, im_id: int) -> dict:
    """The render summary a rendered frame's fragment keeps."""
    return json.loads((d / FRAGMENTS / f"{im_id:06d}.json").read_text())["summary"]


FRAGMENTS = ".frames"  # a scene folder's per-frame entries while it is rendered (datagen render)


def frame_done(d: Path, im_id: int) -> bool:
    """Whether a frame rendered into scene folder ``d`` is whole (its fragment, written last, is there)."""
    return (d / FRAGMENTS / f"{im_id:06d}.json").is_file()


def write_scene(d: Path, entries: dict[int, dict] | None = None) -> None:
    """A scene folder's scene_camera.json, scene_gt.json and scene_gt_info.json from ``entries`` (image id ->
    write_frame's entry), or from the fragments its rendered frames left."""
    if entries is None:
        entries = {int(p.stem): json.loads(p.read_text()) for p in sorted((d / FRAGMENTS).glob("*.json"))}
    ids = sorted(entries)
    for key in ("scene_camera", "scene_gt", "scene_gt_info"):  # (a fragment's summary is not BOP's)
        atomic_write_text(d / f"{key}.json", json.dumps({str(i): entries[i][key] for i in ids}, indent=1) + "\n")


def write_targets(out: Path) -> None:
    """test_targets_bop19.json: the val split's (image, object) targets, from its scenes' scene_gt.json. Shards
    that finish together take turns (a blocking flock), so the last one writes every scene there is."""
    import fcntl

    val = out / "val"
    if not val.is_dir():
        return
    with open(out / ".lock-targets", "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        targets = []
        for d in sorted(p for p in val.iterdir() if (p / "scene_gt.json").is_file()):
            for im, gts in sorted(json.loads((d / "scene_gt.json").read_text()).items(), key=lambda x: int(x[0])):
                for obj_id in sorted({g["obj_id"] for g in gts}):
                    targets.append({"im_id": int(im), "inst_count": sum(g["obj_id"] == obj_id for g in gts),
                                    "obj_id": obj_id, "scene_id": int(d.name)})
        atomic_write_text(out / "test_targets_bop19.json", json.dumps(targets, indent=1) + "\n")
