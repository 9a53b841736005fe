"""Devices, autocast and threads: where the networks run and in what precision.

``resolve_device``: ``auto`` is CUDA where there is one, else the CPU; ``cuda`` without a device is one line.
``autocast_dtype``: the precision setting (auto / fp32 / bf16) as an autocast dtype, None for fp32.
``intra_op_threads``: torch's intra-op threads for a block, set back after it.
"""

from __future__ import annotations

import contextlib

import torch

from common.errors import UserError


def resolve_device(name: str) -> torch.device:
    if name == "cuda" and not torch.cuda.is_available():
        raise UserError("train.device is 'cuda' but no CUDA device is available")
    return torch.device("cuda" if name == "cuda" or (name == "auto" and torch.cuda.is_available()) else "cpu")


def autocast_dtype(precision: str, device: torch.device) -> torch.dtype | None:
    """The autocast dtype of a ``precision`` setting (auto / fp32 / bf16) on ``device``; None = fp32.

    auto picks bfloat16 where the hardware computes it natively: CUDA GPUs that support it, and CPUs
    with AMX or AVX512-BF16 (their fp32 / bf16 step times: BENCHMARKS.md).
    """
    if precision == "fp32":
        return None
    if precision == "bf16":
        return torch.bfloat16
    if device.type == "cuda":
        return torch.bfloat16 if torch.cuda.is_bf16_supported() else None
    native = any(getattr(torch.cpu, f, lambda: False)() for f in
                 ("_is_amx_tile_supported", "_is_avx512_bf16_supported"))
    return torch.bfloat16 if native else None


@contextlib.contextmanager
def intra_op_threads(n: int):
    """torch's intra-op threads set to ``n`` (0: left as they are) inside the block, then set back."""
    if n < 0:
        raise ValueError(f"threads must be >= 0, got {n}")
    before = torch.get_num_threads()
    if n:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if n:
            torch.set_num_threads(before)
