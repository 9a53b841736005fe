"""The paper-size Pixelformer's dense 3 x 3 convolutions, as the paper writes them, on other paths than oneDNN's.

    .venv/bin/python bench/conv_paths.py                 # the four C-FFN shapes at batch 1 and 8, fp32
    .venv/bin/python bench/conv_paths.py --whole         # + the whole paper network's forward, frozen / compiled

Per shape (hidden channels at S x S, the C-FFN's 3 x 3 hidden -> hidden conv with bias, padding 1): median ms of
the forward and of forward + backward (input and weight gradients), and the forward's GFLOP/s, for
  direct    F.conv2d (oneDNN on the CPU; the network now runs the C-FFN's 1 x 1 and 3 x 3 convs composed as one
            C -> hidden 3 x 3 conv instead, ``model.layers.cffn``);
  im2col    F.unfold then one matmul per sample (MKL's GEMM on the plain weight);
  winograd  F(4 x 4, 3 x 3) in PyTorch ops (Lavin and Gray): 6 x 6 input tiles by unfold, the 36 transformed
            positions as one batched GEMM (2.25 x fewer multiplications than direct), the transforms as GEMMs with
            the Kronecker products of the 1-D matrices; the relative error to direct is printed.
``--whole``: the paper 6D-ViT's eval forward at batch 1, eager, TorchScript (trace, freeze,
optimize_for_inference) and torch.compile (inductor with freezing), alternated with eager.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F

sys.path[0] = str(Path(__file__).resolve().parents[1])  # bench/model.py would shadow the `model` package

SHAPES = ((256, 64), (512, 32), (640, 16), (1024, 8))  # (hidden, map side): Table I's stages at a 256 crop

_BT = torch.tensor([[4, 0, -5, 0, 1, 0], [0, -4, -4, 1, 1, 0], [0, 4, -4, -1, 1, 0], [0, -2, -1, 2, 1, 0],
                    [0, 2, -1, -2, 1, 0], [0, 4, 0, -5, 0, 1]], dtype=torch.float64)
_G = torch.tensor([[1 / 4, 0, 0], [-1 / 6, -1 / 6, -1 / 6], [-1 / 6, 1 / 6, -1 / 6], [1 / 24, 1 / 12, 1 / 6],
                   [1 / 24, -1 / 12, 1 / 6], [0, 0, 1]], dtype=torch.float64)
_AT = torch.tensor([[1, 1, 1, 1, 1, 0], [0, 1, -1, 2, -2, 0], [0, 1, 1, 4, 4, 0], [0, 1, -1, 8, -8, 1]],
                   dtype=torch.float64)
KB, KG, KA = (torch.kron(m, m).float() for m in (_BT, _G, _AT))  # (36, 36), (36, 9), (16, 36)


def im2col(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    n, _, h, wd = x.shape
    co = w.shape[0]
    y = torch.matmul(w.view(co, -1), F.unfold(x, 3, padding=1))  # (B, Co, H*W)
    return (y + b.view(1, co, 1)).view(n, co, h, wd)


def winograd(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    n, c, h, wd = x.shape
    co = w.shape[0]
    th, tw = h // 4, wd // 4
    d = F.pad(x, (1, 1, 1, 1)).permute(0, 2, 3, 1).unfold(1, 6, 4).unfold(2, 6, 4)  # (B, th, tw, C, 6, 6)
    d = d.permute(4, 5, 0, 1, 2, 3).reshape(36, -1)  # (36, B*th*tw*C)
    v = (KB @ d).view(36, n * th * tw, c)  # transformed input tiles
    u = (KG @ w.reshape(co, c, 9).permute(2, 1, 0).reshape(9, c * co)).view(36, c, co)  # transformed filters
    m = torch.bmm(v, u)  # (36, tiles, Co)
    y = (KA @ m.view(36, -1)).view(4, 4, n, th, tw, co).permute(2, 5, 3, 0, 4, 1).reshape(n, co, h, wd)
    return y + b.view(1, co, 1, 1)


def _median_s(fn, reps: int) -> float:
    fn()
    fn()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return sorted(ts)[reps // 2]


def convs(batches: list[int], reps: int) -> None:
    print("| shape | path | forward ms | GFLOP/s | forward + backward ms | against direct (fwd / f+b) | rel. error |")
    print("|---|---|---|---|---|---|---|")
    g = torch.Generator().manual_seed(0)
    for n in batches:
        for c, s in SHAPES:
            conv = torch.nn.Conv2d(c, c, 3, padding=1)
            x = torch.randn(n, c, s, s, generator=g, requires_grad=True)
            gflop = 2 * 9 * c * c * s * s * n / 1e9
            with torch.no_grad():
                ref = conv(x)
            grad = torch.randn(ref.shape, generator=g)
            base = None
            for name, fn in (("direct", lambda x=x, conv=conv: conv(x)),
                             ("im2col", lambda x=x, conv=conv: im2col(x, conv.weight, conv.bias)),
                             ("winograd", lambda x=x, conv=conv: winograd(x, conv.weight, conv.bias))):
                with torch.no_grad():
                    err = float((fn() - ref).abs().max() / ref.abs().max())
                    fwd = _median_s(fn, reps)

                def step(fn=fn, x=x, conv=conv, grad=grad):
                    x.grad = conv.weight.grad = conv.bias.grad = None
                    fn().backward(grad)

                both = _median_s(step, reps)
                base = base or (fwd, both)
                print(f"| B{n} {c} @ {s}x{s} | {name} | {1e3 * fwd:.1f} | {gflop / fwd:.0f} | {1e3 * both:.1f} | "
                      f"{fwd / base[0]:.2f} / {both / base[1]:.2f} | {err:.1e} |", flush=True)


def whole(reps: int) -> None:
    from bench.model import _inputs
    from model.config import ModelConfig
    from model.registry import build_model

    cfg = ModelConfig(rgb="pixelformer", point="pointformer", variant="paper", n_pts=1024, nv_prior=1024)
    net = build_model(cfg, seed=0).eval()
    xb = _inputs(cfg, 1, torch.Generator().manual_seed(0))
    eager = lambda: net(*xb)  # noqa: E731
    with torch.no_grad():
        frozen = torch.jit.optimize_for_inference(torch.jit.freeze(torch.jit.trace(net, xb, check_trace=False)))
        import torch._inductor.config as inductor_config

        inductor_config.freezing = True
        compiled = torch.compile(net)
        t = time.perf_counter()
        compiled(*xb)
        compile_s = time.perf_counter() - t
        ref = net(*xb).deform
        print("\n| paper 6D-ViT forward, batch 1, fp32 | ms | against eager (same round) "
              "| max abs. diff of the deformation |")
        print("|---|---|---|---|")
        for name, fn in (("TorchScript, frozen", lambda: frozen(*xb)),
                         (f"inductor with freezing (compiled in {compile_s:.0f} s)", lambda: compiled(*xb))):
            diff = float((fn()[1] - ref).abs().max())  # NetOutput (assign, deform); TorchScript gives a tuple
            a, e = _median_s(fn, reps), _median_s(eager, reps)
            print(f"| {name} | {1e3 * a:.0f} (eager {1e3 * e:.0f}) | {a / e:.2f} | {diff:.1e} |", flush=True)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batches", type=int, nargs="+", default=[1, 8])
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--whole", action="store_true", help="also the whole network, frozen and compiled")
    args = p.parse_args()
    torch.set_flush_denormal(True)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, fp32\n")
    convs(args.batches, args.reps)
    if args.whole:
        whole(args.reps)
    return 0


if __name__ == "__main__":
    sys.exit(main())
