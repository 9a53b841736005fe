"""Parameter initialisation from an explicit ``torch.Generator`` (no global RNG involved).

``init_parameters(module, generator)`` gives every parameter of ``module`` its value, in module
order, so that the same generator state always yields the same network:

- Conv1d / Conv2d / Linear: PyTorch's own default (weight kaiming-uniform with a = sqrt(5), i.e.
  U(-1/sqrt(fan_in), 1/sqrt(fan_in)); bias U(-1/sqrt(fan_in), 1/sqrt(fan_in))).
- GroupNorm (our instance norm) / LayerNorm / BatchNorm: weight 1, bias 0 (BatchNorm also
  resets its running statistics); PReLU: 0.25.
- A module with an ``init_own_parameters(generator)`` method initialises its direct parameters
  itself (e.g. PVT's positional embeddings).
- Afterwards every module's ``post_init(generator)``, where defined, may override values (e.g.
  the deformation head's N(0, 1e-4) last layer).

A module with direct parameters that matches no rule raises ``TypeError``, so nothing built on
the meta device is left uninitialised.
"""

from __future__ import annotations

import math

import torch
from torch import nn

_NORMS = (nn.GroupNorm, nn.LayerNorm, nn.BatchNorm1d, nn.BatchNorm2d)


@torch.no_grad()
def _default_linear(m: nn.Conv1d | nn.Conv2d | nn.Linear, generator: torch.Generator) -> None:
    fan_in = m.weight.shape[1] * math.prod(m.weight.shape[2:])
    bound = 1.0 / math.sqrt(fan_in) if fan_in > 0 else 0.0
    nn.init.kaiming_uniform_(m.weight, a=math.sqrt(5), generator=generator)
    if m.bias is not None:
        nn.init.uniform_(m.bias, -bound, bound, generator=generator)


@torch.no_grad()
def init_parameters(module: nn.Module, generator: torch.Generator) -> None:
    """Initialises every parameter (and BatchNorm buffer) of ``module`` from ``generator``."""
    for m in module.modules():
        own = list(m.parameters(recurse=False))
        hook = getattr(m, "init_own_parameters", None)
        if callable(hook):
            hook(generator)
        elif isinstance(m, (nn.Conv1d, nn.Conv2d, nn.Linear)):
            _default_linear(m, generator)
        elif isinstance(m, _NORMS):
            if m.weight is not None:
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
            if isinstance(m, (nn.BatchNorm1d, nn.BatchNorm2d)):
                m.reset_running_stats()
        elif isinstance(m, nn.PReLU):
            nn.init.constant_(m.weight, 0.25)
        elif own:
            raise TypeError(f"init_parameters: no rule for the parameters of {type(m).__name__}")
        if list(m.buffers(recurse=False)) and not isinstance(m, (nn.BatchNorm1d, nn.BatchNorm2d)):
            raise TypeError(f"init_parameters: no rule for the buffers of {type(m).__name__}")
    for m in module.modules():
        hook = getattr(m, "post_init", None)
        if callable(hook):
            hook(generator)
