"""The depth refinement on rendered frames: render -> decode -> back-project -> true pose turned about the
model's up axis -> refine -> the true pose again."""

from __future__ import annotations

import numpy as np

from tests.helpers import ground_truth_items

TURN_DEG = 60.0


def _errors(tiny_world, turn_deg: float) -> np.ndarray:
    """Rotation errors (degrees) after refining the true pose of every camera, laptop and handle-visible mug,
    turned by ``turn_deg`` about the model's y axis, with the instance's own model."""
    from datagen.categories import CATEGORIES
    from pipelines.data.frames import read_frame
    from pipelines.data.size_prior import model_size
    from pipelines.pose.refine import refine_pose, rotation_change
    from pipelines.pose.scale_check import FrameDepth
    from pipelines.pose.umeyama_ransac import PoseEstimate, similarity_matrix

    a = np.radians(turn_deg)
    turn = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    errors = []
    for source, item in ground_truth_items(tiny_world):
        frame = FrameDepth.from_mm(read_frame(item["prefix"]).depth, source.K)
        hv = np.asarray(item["label"].get("handle_visibility", np.ones(len(item["kept"])))).reshape(-1)
        for i, s in zip(item["kept"], item["samples"]):
            cat = CATEGORIES[int(s["cat_id"])]
            if cat not in ("camera", "laptop", "mug") or (cat == "mug" and not hv[i]):
                continue
            scale, R, t = float(s["scale"]), s["rotation"].astype(np.float64), s["translation"].astype(np.float64)
            true = PoseEstimate(similarity_matrix(scale, R, t), scale, model_size(s["model"]), True)
            start = PoseEstimate(similarity_matrix(scale, R @ turn, t), scale, true.size, True)
            got = refine_pose(start, s["points"], s["model"], frame)
            assert got.scale == scale
            errors.append(rotation_change(got, true))
    return np.array(errors)


def test_refine_turns_a_wrong_heading_back(tiny_world) -> None:
    errors = _errors(tiny_world, TURN_DEG)
    print(f"{len(errors)} poses turned by {TURN_DEG:.0f}°, error after refining:",
          np.round(np.percentile(errors, [0, 25, 50, 75, 100]), 1))
    assert len(errors) >= 5
    assert np.median(errors) < 5.0
    assert np.mean(errors < 10.0) >= 0.7


def test_refine_keeps_true_poses(tiny_world) -> None:
    errors = _errors(tiny_world, 0.0)
    print("true poses, error after refining:", np.round(np.percentile(errors, [0, 25, 50, 75, 100]), 1))
    assert np.median(errors) < 3.0
    assert np.mean(errors < 10.0) >= 0.8
