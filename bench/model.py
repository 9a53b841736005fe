"""CPU benchmark of the networks: forward latency per instance (batch 1) and training throughput.

Run by hand from the repository root, e.g.

    .venv/bin/python bench/model.py                  # 6D-ViT and SPD, paper and lite
    .venv/bin/python bench/model.py --straightforward --variants paper
    .venv/bin/python bench/model.py --pairs pixelformer+pointformer --variants lite --train-steps 10

For each (pair, variant): the network in eval mode under ``torch.inference_mode`` runs one warm-up
forward at batch 1, then ``--repeats`` timed ones (median, ms per instance). Then in training
mode, one warm-up and ``--train-steps`` timed Adam steps (forward, the full loss, backward, step)
at ``--batch``; samples/s = batch / median step time. Inputs are random: the variant's crop size
(or ``--img-size``), ``--n-pts`` points, ``--nv-prior`` prior points.

``--precision bf16`` (or ``both``) runs the forwards under bfloat16 autocast, as ``train.precision: bf16``
does in training (the losses in fp32). ``--compile`` adds each row again under ``torch.compile`` (the first
forward in each of eval and train mode compiles; its seconds are printed apart, not timed). Each row also
gives the batch-1 forward's floating-point operations (torch's FlopCounterMode) and the rate it ran at.

``--straightforward`` adds, for each row, the same network evaluated the plain way (heads on the
broadcast-and-concatenated features with all n_cat outputs, Pixelformer/PVT decoder in the
paper's order on full-resolution maps then a gather, the FFNs' first two layers one after the
other, plain softmax in the channel attention):
same parameters, same outputs, the baseline that the optimised forward must not be slower than.

Timings on a shared machine are fragile: OpenMP threads slow down many times over when another
process takes a core. Each timed run therefore reads /proc/stat and counts the CPU time used by
other processes during it; a run during which they used more than 0.1 core is discarded and
repeated (up to ``--max-tries`` runs), and the number discarded is printed.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

# This file is bench/model.py: as a script, its folder would come first on sys.path and shadow the
# `model` package, so the repository root takes its place.
sys.path[0] = str(Path(__file__).resolve().parents[1])

import model.layers.channel_attention as channel_attention  # noqa: E402
from bench.record import append_row, load_note  # noqa: E402
from model.deformnet import DeformNet  # noqa: E402
from model.layers.cffn import ConvFFN  # noqa: E402
from model.layers.ffn import PointFFN  # noqa: E402
from model.losses import total_loss  # noqa: E402
from model.outputs import autocast_forward  # noqa: E402
from model.registry import ModelConfig, build_model, count_parameters  # noqa: E402

_FLUSHED_SOFTMAX = channel_attention.flushed_softmax


def _cpu_seconds() -> tuple[float, float]:
    """(busy CPU seconds of the whole machine, CPU seconds of this process); machine 0 if unknown."""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    own = ru.ru_utime + ru.ru_stime
    try:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:]]
    except OSError:
        return own, own
    return (v[0] + v[1] + v[2] + v[5] + v[6]) / os.sysconf("SC_CLK_TCK"), own


def _timed(fn: Callable[[], None], repeats: int, max_tries: int) -> tuple[float, int]:
    """Median wall time of ``repeats`` uncontended runs of ``fn`` after a warm-up; and the runs discarded."""
    fn()
    good: list[float] = []
    tries = 0
    while len(good) < repeats and tries < max_tries:
        tries += 1
        busy0, own0 = _cpu_seconds()
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
        busy1, own1 = _cpu_seconds()
        if ((busy1 - busy0) - (own1 - own0)) / dt < 0.1 or tries == max_tries and not good:
            good.append(dt)
    return statistics.median(good), tries - len(good)


def make_straightforward(net: DeformNet) -> None:
    """Switches ``net`` to the plain evaluation order of the same layers (see the module docstring)."""
    net.heads.forward = net.heads.forward_reference
    decoder = getattr(net.rgb_backbone, "decoder", None)
    if decoder is not None and hasattr(decoder, "forward_reference"):
        net.rgb_backbone.features_at = None  # DeformNet falls back to the full map + gather
        decoder.forward = decoder.forward_reference
    for m in net.modules():
        if isinstance(m, (ConvFFN, PointFFN)):
            m.forward = m.forward_reference
    channel_attention.flushed_softmax = lambda x, dim: torch.softmax(x, dim=dim)


def _inputs(cfg: ModelConfig, batch: int, g: torch.Generator) -> tuple[torch.Tensor, ...]:
    s, n, nv = cfg.img_size, cfg.n_pts, cfg.nv_prior
    return (torch.randn(batch, 3, s, s, generator=g),  # rgb
            torch.randn(batch, n, 3, generator=g) * 0.1,  # points
            torch.randint(0, s * s, (batch, n), generator=g),  # choose
            torch.randint(0, cfg.n_cat, (batch,), generator=g),  # category
            torch.rand(batch, nv, 3, generator=g) - 0.5)  # prior


def _mem_available() -> float:
    """Bytes the next allocation can still take: free GPU memory, or MemAvailable of /proc/meminfo."""
    if torch.cuda.is_available():
        return float(torch.cuda.mem_get_info()[0])
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return float(line.split()[1]) * 1024
    except OSError:
        pass
    return float("inf")


def _peak_bytes(device: torch.device) -> float:
    if device.type == "cuda":
        return float(torch.cuda.max_memory_allocated(device))
    return float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024  # kB on Linux


class _Compiled(torch.nn.Module):
    """``torch.compile`` of a network; the seconds of the first call in each of eval and train mode (the
    compilation) go to ``row["compile_s"]``, outside the timed runs."""

    def __init__(self, net: torch.nn.Module, row: dict) -> None:
        super().__init__()
        self.net, self.fn, self.row, self.seen = net, torch.compile(net), row, set()

    def forward(self, *args):
        if self.training not in self.seen:
            self.seen.add(self.training)
            t = time.perf_counter()
            out = self.fn(*args)
            self.row["compile_s"] += time.perf_counter() - t
            return out
        return self.fn(*args)


def _train_step_fn(net: DeformNet, cfg: ModelConfig, batch: int, g: torch.Generator, device: torch.device,
                   amp: torch.dtype | None = None):
    xb = tuple(x.to(device) for x in _inputs(cfg, batch, g))
    model_gt = (torch.rand(batch, cfg.nv_prior, 3, generator=g) - 0.5).to(device)
    nocs_gt = (torch.rand(batch, cfg.n_pts, 3, generator=g) - 0.5).to(device)
    opt = torch.optim.Adam(net.parameters(), lr=1e-4, weight_decay=1e-6)

    def step() -> None:  # as pipelines.training.loop._forward_losses: autocast forward, fp32 losses
        terms = total_loss(autocast_forward(net, xb, amp), xb[4], model_gt, nocs_gt)
        opt.zero_grad(set_to_none=True)
        terms.total.backward()
        opt.step()
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    return step


def largest_batch(net: DeformNet, cfg: ModelConfig, start: int, limit: int, train_steps: int, max_tries: int,
                  device: torch.device) -> tuple[int, float]:
    """Doubles the training batch from ``start`` while it fits; returns (largest batch, its samples/s).

    "Fits": on a GPU, no out-of-memory error; on the CPU, where running out of memory would take
    the machine down, the peak resident memory of the last batch, extrapolated linearly to the next
    one, stays below 90 % of what /proc/meminfo says is available. ``limit`` caps the search.
    """
    g = torch.Generator().manual_seed(1)
    best, best_sps, b = 0, 0.0, start
    base = _peak_bytes(device)
    while b <= limit:
        if device.type == "cuda":
            torch.cuda.empty_cache()
            torch.cuda.reset_peak_memory_stats(device)
        try:
            t, _ = _timed(_train_step_fn(net, cfg, b, g, device), train_steps, max_tries)
        except torch.OutOfMemoryError:
            break
        except RuntimeError as e:  # the CPU allocator's out-of-memory error
            if "memory" not in str(e).lower():
                raise
            break
        best, best_sps = b, b / t
        peak = _peak_bytes(device)
        grow = max(peak - (0.0 if device.type == "cuda" else base), 1.0)
        if device.type != "cuda" and grow * 2 > 0.9 * (_mem_available() + grow):
            break
        b *= 2
    return best, best_sps


def bench(cfg: ModelConfig, repeats: int, train_steps: int, batch: int, max_tries: int,
          straightforward: bool = False, max_batch: int = 0, device: torch.device | None = None,
          amp: torch.dtype | None = None, compiled: bool = False) -> dict:
    device = device or torch.device("cpu")
    g = torch.Generator().manual_seed(0)
    net = build_model(cfg, seed=0).to(device)
    if straightforward:
        make_straightforward(net)
    row = {"rgb": cfg.rgb, "point": cfg.point,
           "variant": cfg.variant + (" (plain)" if straightforward else "") + (", bf16" if amp is not None else "")
           + (", compiled" if compiled else ""),
           "img_size": cfg.img_size, "n_pts": cfg.n_pts, "params": count_parameters(net).total}
    if compiled:  # torch.compile (inductor); its first call of each mode compiles, timed apart
        row["compile_s"] = 0.0
        net = _Compiled(net, row)
    net.eval()
    x1 = tuple(x.to(device) for x in _inputs(cfg, 1, g))

    def forward() -> None:
        with torch.inference_mode():
            autocast_forward(net, x1, amp)
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    t, row["discarded_fwd"] = _timed(forward, repeats, max_tries)
    row["latency_ms"] = 1000 * t
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with counter:
        forward()
    row["gflop"] = counter.get_total_flops() / 1e9  # a batch-1 forward's multiply-adds x 2
    row["gflops"] = row["gflop"] / t
    if train_steps > 0:
        net.train()
        t, row["discarded_train"] = _timed(_train_step_fn(net, cfg, batch, g, device, amp), train_steps, max_tries)
        row["train_step_s"] = t
        row["train_samples_per_s"] = batch / t
        if max_batch > batch:
            row["max_batch"], row["max_batch_samples_per_s"] = largest_batch(
                net, cfg, 2 * batch, max_batch, train_steps, max_tries, device)
    channel_attention.flushed_softmax = _FLUSHED_SOFTMAX
    return row


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pairs", default="pixelformer+pointformer,psp+mlp", help="comma-separated rgb+point")
    p.add_argument("--variants", default="paper,lite")
    p.add_argument("--img-size", type=int, default=0, help="crop size (0: the variant's)")
    p.add_argument("--n-pts", type=int, default=1024)
    p.add_argument("--nv-prior", type=int, default=1024)
    p.add_argument("--repeats", type=int, default=5, help="timed batch-1 forwards")
    p.add_argument("--train-steps", type=int, default=3, help="timed training steps (0: skip training)")
    p.add_argument("--batch", type=int, default=8, help="training batch size")
    p.add_argument("--max-tries", type=int, default=20, help="timed runs at most, contended ones included")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    p.add_argument("--straightforward", action="store_true", help="also time the plain evaluation order")
    p.add_argument("--json", action="store_true", help="print one JSON object per row instead of a table")
    p.add_argument("--max-batch", type=int, default=64,
                   help="search the largest training batch that fits, doubling from 2 x --batch up to this (0: skip)")
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"], help="auto: CUDA when available")
    p.add_argument("--precision", default="fp32", choices=["fp32", "bf16", "both"],
                   help="bf16: forward (and the training step's forward) under bfloat16 autocast, as train.precision")
    p.add_argument("--compile", action="store_true",
                   help="also time each row under torch.compile (inductor); the compilation is timed apart")
    p.add_argument("--no-record", action="store_true", help="do not append the rows to BENCHMARKS.md")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device("cuda" if args.device == "cuda" or args.device == "auto" and torch.cuda.is_available()
                          else "cpu")
    rows = []
    for pair in args.pairs.split(","):
        rgb, point = pair.split("+")
        for variant in args.variants.split(","):
            cfg = ModelConfig(rgb=rgb, point=point, variant=variant, img_size=args.img_size,
                              n_pts=args.n_pts, nv_prior=args.nv_prior)
            amps = {"fp32": (None,), "bf16": (torch.bfloat16,), "both": (None, torch.bfloat16)}[args.precision]
            for plain in (False, True) if args.straightforward else (False,):
                for amp in amps:
                    for compiled in (False, True) if args.compile else (False,):
                        row = bench(cfg, args.repeats, args.train_steps, args.batch, args.max_tries, plain,
                                    max_batch=0 if plain else args.max_batch, device=device, amp=amp,
                                    compiled=compiled)
                        rows.append(row)
                        if args.json:
                            print(json.dumps(row), flush=True)
    if not args.json:
        print(f"torch {torch.__version__}, {device}, {torch.get_num_threads()} threads, {args.n_pts} points, "
              f"{args.nv_prior} prior points, training batch {args.batch}")
        print(f"{'network':<24} {'variant':<15} {'S':>4} {'params':>11} {'fwd ms/inst':>12} "
              f"{'train s/step':>13} {'samples/s':>10} {'max batch':>10} {'samples/s':>10} {'discarded':>10}")
        for r in rows:
            train = (f"{r['train_step_s']:>13.3f} {r['train_samples_per_s']:>10.2f}" if "train_step_s" in r
                     else f"{'-':>13} {'-':>10}")
            big = (f"{r['max_batch']:>10} {r['max_batch_samples_per_s']:>10.2f}" if "max_batch" in r
                   else f"{'-':>10} {'-':>10}")
            name = f"{r['rgb']}+{r['point']}"
            discarded = f"{r['discarded_fwd']}/{r.get('discarded_train', 0)}"
            print(f"{name:<24} {r['variant']:<15} {r['img_size']:>4} {r['params']:>11,} "
                  f"{r['latency_ms']:>12.1f} {train} {big} {discarded:>10}"
                  + f"  {r['gflop']:.1f} GFLOP a forward, {r['gflops']:.0f} GFLOP/s"
                  + (f"  (compiling: {r['compile_s']:.0f} s)" if "compile_s" in r else ""))
    if not args.no_record:
        for r in rows:
            append_row("network", ["network", "variant", "S", "points", "forward ms / instance",
                                   f"train samples/s (batch {args.batch})", "largest batch", "its samples/s",
                                   "threads", "load"],
                       [f"{r['rgb']} + {r['point']}", r["variant"], r["img_size"], r["n_pts"],
                        f"{r['latency_ms']:.1f}", f"{r.get('train_samples_per_s', 0):.2f}",
                        r.get("max_batch", "-"), f"{r.get('max_batch_samples_per_s', 0):.2f}",
                        torch.get_num_threads() if device.type == "cpu" else str(device), load_note()])
    return 0


if __name__ == "__main__":
    sys.exit(main())
