"""The pose network's learning-rate schedule.

``pose_net_lr``: ``step`` is the paper's, lr * gamma ** (epoch // lr_step_epochs); ``cosine``
falls from lr to lr * final_lr_ratio along the run's progress, which is the time spent over the
time budget when there is one (so a short run ends annealed, whatever the machine's speed; then
the lr of a step depends on the clock and a resumed run is not bit-identical) and the step count
over epochs * steps per epoch otherwise. Either may start with a linear warm-up over
``warmup_iters`` steps from lr / 100. Under torchrun rank 0's clock decides for every rank.
"""

from __future__ import annotations

import math


def pose_net_lr(tc, step: int, epoch: int, progress: float) -> float:
    """The learning rate of global step ``step`` (0-based) in ``epoch``; progress in [0, 1] (cosine)."""
    if tc.schedule == "cosine":
        f = tc.final_lr_ratio + (1 - tc.final_lr_ratio) * 0.5 * (1 + math.cos(math.pi * min(max(progress, 0.0), 1.0)))
    else:
        f = tc.lr_gamma ** (epoch // tc.lr_step_epochs)
    if tc.warmup_iters and step < tc.warmup_iters:
        f *= 0.01 + 0.99 * step / tc.warmup_iters
    return tc.lr * f
