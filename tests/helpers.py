"""Helpers the tests share: the tiny config in a tmp folder, its frames, the depth detector's test settings, a
refinement scene. Imported by tests of every tier; conftest files hold fixtures only."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
TINY = yaml.safe_load((REPO / "configs" / "tiny.yaml").read_text())
# a depth detector that trains in seconds on the tiny frames
DEPTH_DETECTOR = {"kind": "depth", "epochs": 2, "batch_size": 8, "iters_per_epoch": 3, "lr": 2.0e-3,
                  "schedule": "cosine", "classifier_width": 8, "crop": 32, "min_score": 0.0, "max_detections": 8,
                  "workers": 0}
# the intrinsics of the refinement scene: 64 x 48 pixels
SCENE_K = (500.0, 500.0, 32.0, 24.0)


def write_config(folder: Path, **overrides) -> Path:
    """configs/tiny.yaml with its meshes and frames under ``folder`` and sections updated by ``overrides``."""
    cfg = {k: (dict(v) if isinstance(v, dict) else v) for k, v in TINY.items()}
    cfg["data"] = dict(TINY["data"], meshes=str(folder / "meshes"))
    cfg["dataset"] = str(folder / "frames")
    for key, value in overrides.items():
        cfg[key] = dict(cfg.get(key, {}), **value) if isinstance(value, dict) else value
    path = folder / f"config_{len(list(folder.glob('config_*.yaml')))}.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def ground_truth_items(folder: Path, img_size: int = 64, n_pts: int = 256):
    """(source, item) for every frame of both splits of the tiny world in ``folder``: ``EvalDataset``
    items, ground-truth samples included."""
    from pipelines.config import load_pipeline_config
    from pipelines.data.datasets import EvalDataset
    from pipelines.data.frames import open_source
    from pipelines.data.prepare import ensure_priors

    cfg = load_pipeline_config(write_config(folder))
    priors, _ = ensure_priors(cfg)
    for split in ("train", "val"):
        source = open_source(cfg.dataset_root, split)
        ds = EvalDataset(source, priors, img_size, n_pts)
        for k in range(len(ds)):
            yield source, ds[k]


def gt_detections_of(source, prefix: str) -> dict:
    """The frame's category instances (mask + meta) as an SPD-layout detections dict with score 1."""
    from bench.gt_detections import gt_detections

    return gt_detections(str(source.root / prefix))


def mug_points(rng: np.random.Generator) -> np.ndarray:
    """(1200, 3) NOCS-like points: a cylinder's wall and a handle on its +x side, the heading's only cue."""
    a = rng.uniform(0, 2 * np.pi, 1000)
    body = np.stack([0.25 * np.cos(a), rng.uniform(-0.3, 0.3, 1000), 0.25 * np.sin(a)], 1)
    b = rng.uniform(-np.pi / 2, np.pi / 2, 200)
    handle = np.stack([0.25 + 0.12 * np.cos(b), 0.15 * np.sin(b), rng.normal(0, 0.01, 200)], 1)
    return np.concatenate([body, handle])


def mug_scene(rng):
    """A mug model, a true pose that shows its handle, and the points a camera at the origin sees of it."""
    from pipelines.pose.refine import y_rotations

    model = mug_points(rng)
    s = 0.2
    R = y_rotations(8)[1] @ np.array([[1, 0, 0], [0, np.cos(0.3), -np.sin(0.3)], [0, np.sin(0.3), np.cos(0.3)]])
    t = np.array([0.02, 0.01, 0.8])
    X = s * model @ R.T + t
    normals_out = X - t  # the camera sees the half facing it (a crude visibility, enough here)
    seen = X[(normals_out * (X - 0)).sum(1) < 0]
    return model, s, R, t, seen


def mug_frame_instances(rng: np.random.Generator, n: int = 3):
    """n instances of the test model, each turned and shifted, started off its heading, and their points."""
    from pipelines.pose.refine import y_rotations
    from pipelines.pose.umeyama_ransac import PoseEstimate, similarity_matrix

    ests, points, models, truth = [], [], [], []
    for k in range(n):
        model, s, R, t, seen = mug_scene(rng)
        t = t + np.array([0.25 * (k - 1), 0.0, 0.1 * k])
        start = R @ y_rotations(12)[(3 * k + 1) % 12]
        ests.append(PoseEstimate(similarity_matrix(s, start, t), s, np.ones(3), True))
        points.append(seen[rng.choice(len(seen), 200 + 20 * k, replace=False)] + (t - mug_scene_t()))
        models.append(model)
        truth.append(PoseEstimate(similarity_matrix(s, R, t), s, np.ones(3), True))
    return ests, points, np.stack(models), truth


def mug_scene_t() -> np.ndarray:
    return np.array([0.02, 0.01, 0.8])
