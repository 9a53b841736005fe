"""Two linear layers with nothing between them, run as one: when it pays, and its weights kept.

Pixelformer's C-FFN (1x1 conv then 3x3 conv) and Pointformer's FFN (1x1 then 1x1) open with two
linear layers that meet without an activation, as the paper writes them. Their product is one
linear layer with fewer multiply-adds per position than the pair, but composing its weight costs a
product of the two weights. ``composition_pays`` decides from the counts; ``KeptComposition`` keeps
a composed weight while it is valid, so inference composes once.

A composition is reused only where no gradient is taken through it (grad mode off, or no
parameter requiring one); it is computed again when any parameter is replaced or changed in place
(its version counter, as an optimiser step or ``load_state_dict`` bumps it) or the key's other
parts (e.g. the map size) change. A write through ``.data`` bypasses the version counter:
``forget_compositions(net)`` after one. It is computed in the parameters' dtype outside autocast,
so a bf16 forward rounds the composed weight once, as it rounds a plain one. The composed layer
runs the layers' parameters, not their modules: forward hooks on the two layers do not fire.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch


def composition_pays(positions: int, plain: int, composed: int, composing: int, reused: bool) -> bool:
    """Whether the composed layer pays at ``positions`` (B * H * W or B * N), given the multiply-adds a
    position of the plain pair and of the composed layer costs and those of composing the weight (counted
    unless reused). It must need under 3/4 of the plain count: the composition's thin GEMM and its copies
    run slower than the layers, so near the plain count it loses (BENCHMARKS.md, "Speed")."""
    total = positions * composed + (0 if reused else composing)
    return 4 * total < 3 * positions * plain


def reusable(params: Sequence[torch.Tensor]) -> bool:
    """Whether a composition of ``params`` may be kept: no gradient will be taken through it."""
    return not (torch.is_grad_enabled() and any(p.requires_grad for p in params))


class KeptComposition:
    """The last composition made without gradients, with the key it is valid for."""

    def __init__(self) -> None:
        self._entry: tuple[tuple, Any] | None = None  # (key, value), replaced as one

    def get(self, params: Sequence[torch.Tensor], extra: tuple, compose: Callable[[], Any], reused: bool) -> Any:
        """``compose()`` under no autocast; where ``reused`` (``reusable(params)``), kept and returned again while
        ``params`` and ``extra`` stay."""
        if not reused:  # composed for this graph alone (and no tensor identity read under a tracer)
            with torch.autocast(params[0].device.type, enabled=False):
                return compose()
        return self._kept(params, extra, compose)

    @torch.compiler.disable
    def _kept(self, params: Sequence[torch.Tensor], extra: tuple, compose: Callable[[], Any]) -> Any:
        # Outside any compiled graph: a graph traced through the first call would compose again at every call.
        key = (extra, *((id(p), p.data_ptr(), p._version, p.dtype, p.device) for p in params))
        entry = self._entry
        if entry is not None and entry[0] == key:
            return entry[1]
        # Made as normal tensors without a graph, even under inference mode: a kept inference tensor could not
        # enter a later graph (frozen parameters, an input that wants its gradient).
        with torch.inference_mode(False), torch.no_grad(), torch.autocast(params[0].device.type, enabled=False):
            value = compose()
        self._entry = (key, value)
        return value

    def clear(self) -> None:
        self._entry = None


def forget_compositions(module: torch.nn.Module) -> None:
    """Drops every kept composition under ``module``: needed only after writing parameters through ``.data``,
    which bypasses the version counters."""
    for m in module.modules():
        for value in vars(m).values():
            if isinstance(value, KeptComposition):
                value.clear()
