"""The detectors' learning-rate schedule (Mask R-CNN's and the depth detector's crop classifier's).

- ``step``: a linear warm-up over ``warmup_iters`` steps from lr / 1000, then lr * gamma ** (epoch //
  lr_step_epochs).
- ``cosine``: a linear warm-up over the first ``warmup_fraction`` of the run's steps, then a cosine
  decay to 0 that ends with them.
"""

from __future__ import annotations

import math

from pipelines.config import DetectorConfig


def detector_lr(dc: DetectorConfig, step: int, epoch: int, total: int) -> float:
    """The learning rate of global step ``step`` (0-based) of ``total`` (the module doc gives the schedules)."""
    if dc.schedule == "cosine":
        warm = max(1, round(dc.warmup_fraction * total))
        if step < warm:
            return dc.lr * (step + 1) / warm
        return dc.lr * 0.5 * (1 + math.cos(math.pi * min(step - warm, total - warm) / max(total - warm, 1)))
    warm = 1.0 if step >= dc.warmup_iters else 1e-3 + (1 - 1e-3) * step / max(dc.warmup_iters, 1)
    return dc.lr * warm * dc.lr_gamma ** (epoch // dc.lr_step_epochs)
