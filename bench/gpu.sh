#!/usr/bin/env bash
# The GPU rows, from a bare machine, under 10 minutes on a 16-core host: set-up, meshes, priors, frames,
# the paper-size 6D-ViT trained for 5 minutes and evaluated on unseen instances; then rendering with every
# core (EGL where NVIDIA's driver is there: bench/render.py), the paper-size training step and forward in
# fp32 and bf16 on the GPU (bench/model.py), and the pose stages of the trained run with its network on the
# GPU (bench/pose_stages.py). Each appends its row to BENCHMARKS.md. With a detector (GPU_BENCH_DET_MIN) also
# `pipeline predict` end to end on the val frames; GPU_BENCH_COMPILE=1 adds the network under torch.compile.
#
#   bash bench/gpu.sh                      # results in runs/gpu/, a summary in runs/gpu/gpu_bench.md
#   GPU_BENCH_TRAIN_MIN=5 GPU_BENCH_FRAMES=3000 GPU_BENCH_OUT=/tmp/out bash bench/gpu.sh
#   GPU_BENCH_TRAIN_MIN=5 GPU_BENCH_DET_MIN=3 bash bench/gpu.sh    # + the paper-size detector, poses on detections,
#                                                                   #   pipeline predict end to end
#   GPU_BENCH_COMPILE=1 bash bench/gpu.sh                           # + the network under torch.compile on CUDA
#   GPU_BENCH_ALLOW_CPU=1 GPU_BENCH_NO_RECORD=1 GPU_BENCH_SET="..." bash bench/gpu.sh   # a CPU dry run
#
# Model: configs/paper.yaml as it is (46,695,764 parameters, 256 x 256 crops, 1024 points and
# prior points, batch 32). What changes for a 5-minute training run, each with --set: a 50 / 10 instance
# library per category instead of CAMERA's 1085 / 184 models (meshes take time on the CPU), as
# many frames as the budget can use, 200-step epochs so that the time budget stops the run close
# to its mark, and lr 1e-3 halved every 3 epochs (the paper's 1e-4 suits 100 epochs, not 5 min).
#
# Python, in this order: .venv if it holds a CUDA torch; else python3 if it imports everything
# (wheels from $GPU_BENCH_WHEELS, default .whl/, are installed offline into /tmp/gpu-site first);
# else `make setup` with a CUDA torch from PyPI (needs the internet). Rendering: EGL on the GPU
# when NVIDIA's libEGL is there, else OSMesa on the CPU cores.
set -euo pipefail
cd "$(dirname "$0")/.."
T0=$(date +%s)
OUT=${GPU_BENCH_OUT:-runs/gpu}
TRAIN_MIN=${GPU_BENCH_TRAIN_MIN:-5}
FRAMES=${GPU_BENCH_FRAMES:-3000}
EVAL_FRAMES=${GPU_BENCH_EVAL_FRAMES:-300}
WHEELS=${GPU_BENCH_WHEELS:-.whl}
DATA=${GPU_BENCH_DATA:-data/gpu}
EXTRA=${GPU_BENCH_SET:-}          # more --set overrides, space-separated (the CPU dry run uses it)
NPROC=$(nproc)
log() { echo "[gpu.sh $(( $(date +%s) - T0 ))s] $*"; }

imports='import torch, numpy, scipy, cv2, yaml, trimesh, pyrender, matplotlib, tqdm, PIL'
if [ -x .venv/bin/python ] && .venv/bin/python -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)" 2>/dev/null; then
    PY=.venv/bin/python
else
    PY=python3
    if [ -d "$WHEELS" ] && ls "$WHEELS"/*.whl >/dev/null 2>&1; then
        log "installing the wheels of $WHEELS offline into /tmp/gpu-site"
        $PY -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/gpu-site "$WHEELS"/*.whl
        export PYTHONPATH=/tmp/gpu-site${PYTHONPATH:+:$PYTHONPATH}
    fi
    if ! $PY -c "$imports" 2>/dev/null; then
        log "python3 lacks the project's packages: make setup with a CUDA torch"
        bash tools/setup.sh --cuda
        PY=.venv/bin/python
    fi
fi
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH}
if [ -z "${GPU_BENCH_ALLOW_CPU:-}" ]; then
    $PY -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 'bench/gpu.sh: torch sees no CUDA GPU')"
fi
# EGL only with NVIDIA's EGL driver: Mesa's EGL has no GPU to use here and OSMesa is the tested path.
if [ -z "${PYOPENGL_PLATFORM:-}" ] && ldconfig -p 2>/dev/null | grep -q libEGL_nvidia; then
    export PYOPENGL_PLATFORM=egl
fi
GPU=$($PY -c "import torch; print(torch.cuda.get_device_name(0) if torch.cuda.is_available() else 'no GPU (CPU dry run)')")
log "python $($PY -c 'import sys, torch; print(sys.version.split()[0], "torch", torch.__version__)'); $GPU; $NPROC CPUs; GL ${PYOPENGL_PLATFORM:-osmesa}"

SETS=(--set name=gpu --set dataset="$DATA" --set data.meshes="$DATA-meshes"
      --set meshes.train=50 --set meshes.val=10 --set priors.per_category=50
      --set data.splits.train.frames="$FRAMES" --set data.splits.val.frames="$EVAL_FRAMES"
      --set train.iters_per_epoch=200 --set train.lr=1.0e-3 --set train.lr_step_epochs=3
      --set train.time_budget_min="$TRAIN_MIN" --set train.workers=$(( NPROC > 12 ? 12 : NPROC ))
      --set train.val_frames=50)
# The paper's detector (ResNet-50-FPN Mask R-CNN, 640 x 480) for GPU_BENCH_DET_MIN minutes (default 0: none,
# the pose network alone on ground-truth masks, as the history rows below were measured).
DET_MIN=${GPU_BENCH_DET_MIN:-0}
if [ "$DET_MIN" = 0 ]; then
    SETS+=(--set detector=null)
else
    SETS+=(--set detector.time_budget_min="$DET_MIN" --set detector.iters_per_epoch=100
           --set detector.workers=$(( NPROC > 12 ? 12 : NPROC )))
fi
for s in $EXTRA; do SETS+=(--set "$s"); done

$PY -m pipelines.cli run train-eval --config configs/paper.yaml --out "$OUT" --workers "$NPROC" "${SETS[@]}"

mkdir -p "$OUT"
$PY - "$OUT" "$GPU" "$(( $(date +%s) - T0 ))" <<'EOF'
import json, os, sys
from pathlib import Path

out, gpu, seconds = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3])
m = json.loads((out / "metrics.json").read_text())
run = m["run"]
keys = ("3D50", "3D75", "5deg2cm", "5deg5cm", "10deg2cm", "10deg5cm", "10deg10cm")
lines = [f"# bench/gpu.sh on {gpu}", "",
         f"{run['model']}, {run['parameters']:,} parameters; {run['train_minutes']:.1f} min of training "
         f"({run['epochs']} epochs, {run['train_steps']} steps of batch {run['batch_size']}); "
         f"{run['eval_instances']} unseen instances; whole script {seconds / 60:.1f} min", "",
         "| IoU | 3D50 | 3D75 | 5°2cm | 5°5cm | 10°2cm | 10°5cm | 10°10cm |", "|---|---|---|---|---|---|---|---|"]
for f in ("published", "corrected"):
    lines.append(f"| {f} | " + " | ".join(f"{100 * m[f][k]:.1f}" for k in keys) + " |")
(out / "gpu_bench.md").write_text("\n".join(lines) + "\n")
print("\n".join(lines))
if os.environ.get("GPU_BENCH_NO_RECORD"):
    sys.exit(0)
from bench.record import append_row
append_row("gpu", ["GPU", "training", "published 3D50 / 5°5cm / 10°5cm", "corrected 3D50", "whole script"],
           [gpu, f"{run['train_minutes']:.1f} min, {run['train_steps']} x {run['batch_size']}",
            " / ".join(f"{100 * m['published'][k]:.1f}" for k in ("3D50", "5deg5cm", "10deg5cm")),
            f"{100 * m['corrected']['3D50']:.1f}", f"{seconds / 60:.1f} min"])
EOF
NOREC=()
[ -n "${GPU_BENCH_NO_RECORD:-}" ] && NOREC=(--no-record)
DEV=cuda
[ -n "${GPU_BENCH_ALLOW_CPU:-}" ] && ! $PY -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)" && DEV=cpu
log "rendering, ${PYOPENGL_PLATFORM:-osmesa}, $NPROC processes"
$PY bench/render.py --frames "${GPU_BENCH_RENDER_FRAMES:-600}" --workers "$NPROC" --meshes "$DATA-meshes" "${NOREC[@]}" \
    | grep -v "render shard"
log "the paper-size 6D-ViT: forward (batch 1) and training step (batch 8), fp32 and bf16, on $DEV"
$PY bench/model.py --pairs pixelformer+pointformer --variants paper --device "$DEV" --precision both \
    --train-steps "${GPU_BENCH_MODEL_STEPS:-10}" --repeats 20 --max-batch 0 "${NOREC[@]}"
log "pose stages of $OUT, its network on $DEV"
$PY bench/pose_stages.py --run "$OUT" --frames "${GPU_BENCH_POSE_FRAMES:-100}" --device "$DEV" "${NOREC[@]}"
if [ -n "${GPU_BENCH_COMPILE:-}" ]; then
    log "the paper-size 6D-ViT under torch.compile (inductor), fp32, on $DEV"
    $PY bench/model.py --pairs pixelformer+pointformer --variants paper --device "$DEV" --precision fp32 --compile \
        --train-steps "${GPU_BENCH_MODEL_STEPS:-10}" --repeats 20 --max-batch 0 "${NOREC[@]}"
fi
if [ "$DET_MIN" != 0 ]; then  # end to end needs the run's detector
    log "pipeline predict end to end on the val frames (read, detection, network, pose stages, write), on $DEV"
    START=$EPOCHREALTIME
    $PY -m pipelines.cli predict --run "$OUT" --input "$DATA/val" --intrinsics "$DATA/intrinsics.json" \
        --out "$OUT/predict" --device "$DEV" --pose-workers auto | tail -8 | tee -a "$OUT/gpu_bench.md"
    $PY -c 'import sys; n, s = int(sys.argv[1]), float(sys.argv[3]) - float(sys.argv[2]); print(
        f"\nend to end: {n} frames in {s:.1f} s, {n / s:.1f} frames/s (the whole process, start-up included)")' \
        "$(find "$OUT/predict" -name '*_poses.json' | wc -l)" "$START" "$EPOCHREALTIME" | tee -a "$OUT/gpu_bench.md"
fi
log "done: $OUT/gpu_bench.md"
