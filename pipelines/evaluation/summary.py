"""What a prediction over a dataset's frames counts: its results, reconstruction Chamfer distances, frames,
instances, failed poses, scales the depth check changed and poses the refinement turned."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

TURNED_DEG = 15.0  # the summary and the report count the poses turned by more than this


@dataclass
class PredictionSummary:
    results: list[dict]
    chamfer: dict[str, list[float]] = field(default_factory=dict)  # category name -> reconstruction CDs
    frames: int = 0
    skipped_frames: int = 0
    instances: int = 0
    pose_failures: int = 0
    scales_corrected: int = 0  # poses whose Umeyama scale the depth check changed
    poses_turned: int = 0  # poses the depth refinement turned by more than TURNED_DEG (the y axis: bottle, bowl, can)
    unrefined: list[dict] = field(default_factory=list)  # with the refinement: the frames' results before it
    seconds: float = 0.0

    def chamfer_table(self) -> dict[str, float | None]:
        """Mean Chamfer distance per category (x 1e-3) and their mean over present categories."""
        out = {c: (float(np.mean(v)) * 1e3 if v else None) for c, v in self.chamfer.items()}
        present = [v for v in out.values() if v is not None]
        out["mean"] = float(np.mean(present)) if present else None
        return out
