"""Where a 6D-ViT training step spends its time: torch.profiler by module and by operator.

    .venv/bin/python bench/model_profile.py                       # paper size, batch 8, fp32
    .venv/bin/python bench/model_profile.py --variant lite --img-size 64 --n-pts 256 --nv-prior 256 --batch 32

One warm-up step, then ``--steps`` profiled steps (forward, the full loss, backward, Adam) on random inputs
(bench/model.py's). Every module down to ``--depth`` levels below the network runs inside a
``record_function`` range of its path, so the forward's time is split by layer; the backward of those
layers shows as autograd operators, listed by self time. Prints two markdown tables: the forward by module
(CPU ms a step, inclusive) and the top operators (self CPU ms a step, forward and backward).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch
from torch.profiler import ProfilerActivity, profile, record_function

sys.path[0] = str(Path(__file__).resolve().parents[1])  # bench/model.py would shadow the `model` package

from bench.model import _inputs  # noqa: E402
from model.config import ModelConfig  # noqa: E402
from model.losses import total_loss  # noqa: E402
from model.outputs import autocast_forward  # noqa: E402
from model.registry import build_model  # noqa: E402


def _label(net: torch.nn.Module, depth: int) -> None:
    """Wraps the forward of every module down to ``depth`` levels in a record_function of its path."""
    for name, module in net.named_modules():
        if not name or name.count(".") >= depth:
            continue
        inner = module.forward

        def forward(*args, _inner=inner, _name=name, **kwargs):
            with record_function(f"module::{_name}"):
                return _inner(*args, **kwargs)

        module.forward = forward


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rgb", default="pixelformer")
    ap.add_argument("--point", default="pointformer")
    ap.add_argument("--variant", default="paper")
    ap.add_argument("--img-size", type=int, default=0)
    ap.add_argument("--n-pts", type=int, default=1024)
    ap.add_argument("--nv-prior", type=int, default=1024)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--steps", type=int, default=2)
    ap.add_argument("--depth", type=int, default=2, help="module levels split out")
    ap.add_argument("--top", type=int, default=20, help="operators listed")
    ap.add_argument("--precision", default="fp32", choices=["fp32", "bf16"])
    args = ap.parse_args()
    cfg = ModelConfig(rgb=args.rgb, point=args.point, variant=args.variant, img_size=args.img_size,
                      n_pts=args.n_pts, nv_prior=args.nv_prior)
    torch.set_flush_denormal(True)
    net = build_model(cfg, seed=0)
    _label(net, args.depth)
    net.train()
    g = torch.Generator().manual_seed(0)
    xb = _inputs(cfg, args.batch, g)
    model_gt = torch.rand(args.batch, cfg.nv_prior, 3, generator=g) - 0.5
    nocs_gt = torch.rand(args.batch, cfg.n_pts, 3, generator=g) - 0.5
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    amp = torch.bfloat16 if args.precision == "bf16" else None

    def step() -> None:
        with record_function("step::forward"):
            terms = total_loss(autocast_forward(net, xb, amp), xb[4], model_gt, nocs_gt)
        opt.zero_grad(set_to_none=True)
        with record_function("step::backward"):
            terms.total.backward()
        with record_function("step::optimizer"):
            opt.step()

    step()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(args.steps):
            step()
    events = prof.key_averages()
    per = 1e3 * args.steps  # profiler times are microseconds; ms a step
    total = sum(e.self_cpu_time_total for e in events) / per
    print(f"{cfg.rgb} + {cfg.point} ({cfg.variant}, crop {cfg.img_size}, {cfg.n_pts} points, {cfg.nv_prior} prior "
          f"points), batch {args.batch}, {args.precision}, torch {torch.__version__}, {torch.get_num_threads()} "
          f"threads: {total:.0f} ms a step (self CPU time, summed)\n")
    print("| range | CPU ms a step (inclusive) | share |\n|---|---|---|")
    rows = sorted((e for e in events if e.key.startswith(("module::", "step::"))), key=lambda e: e.key)
    for e in rows:
        print(f"| {e.key} | {e.cpu_time_total / per:.1f} | {100 * e.cpu_time_total / per / total:.1f} % |")
    print("\n| operator | self CPU ms a step | share | calls a step |\n|---|---|---|---|")
    ops = sorted((e for e in events if not e.key.startswith(("module::", "step::"))),
                 key=lambda e: -e.self_cpu_time_total)[: args.top]
    for e in ops:
        print(f"| {e.key} | {e.self_cpu_time_total / per:.1f} | {100 * e.self_cpu_time_total / per / total:.1f} % "
              f"| {e.count // args.steps} |")


if __name__ == "__main__":
    main()
