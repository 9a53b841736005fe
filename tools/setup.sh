#!/usr/bin/env bash
# Creates .venv in the repository root and installs everything the project needs.
# Idempotent: a second run with an unchanged pyproject.toml does nothing.
#   tools/setup.sh           everything, torch 2.14.1 + torchvision 0.29.1 (PyPI's builds)
#   tools/setup.sh --cuda    the same, and EGL instead of OSMesa when NVIDIA's libEGL is there
# Why that pair: torchvision's compiled ops (NMS, RoIAlign: Mask R-CNN) link libtorch_cuda, so
# PyPI's torchvision loads only beside PyPI's torch, a CUDA build that runs on CPUs as well.
# The CPU-only torch wheel cannot load it. The wheels of the pair lie in the local wheel folders
# here; elsewhere pip fetches them from PyPI.
set -euo pipefail
cd "$(dirname "$0")/.."
CUDA=0
[ "${1:-}" = "--cuda" ] && CUDA=1

PY=${PYTHON:-python3}
VENV=.venv
STAMP=$VENV/.setup-stamp
TORCH_PIN="torch==2.14.1 torchvision==0.29.1"   # pinned together: torchvision's ops are built for one torch

want=$( (cat pyproject.toml tools/setup.sh; echo "cuda=$CUDA") | sha256sum | cut -d' ' -f1)

# 1. OSMesa, the headless GL that pyrender renders with on a machine without a GPU.
# On a GPU machine EGL does instead, when libEGL is there.
if [ "$CUDA" = 1 ] && ldconfig -p 2>/dev/null | grep 'libEGL\.so' >/dev/null; then
    :
elif ! ldconfig -p 2>/dev/null | grep 'libOSMesa\.so' >/dev/null; then
    if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null; then
        echo "setup: installing Debian's libosmesa6"
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libosmesa6 >/dev/null
    else
        echo "setup: the OSMesa library is missing; install it with: sudo apt-get update && sudo apt-get install -y libosmesa6" >&2
        exit 1
    fi
fi

if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$want" ]; then
    echo "setup: .venv is up to date"
    exit 0
fi

# 2. The virtual environment.
[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
PIP="$VENV/bin/python -m pip --disable-pip-version-check -q"
FIND=""
[ -d /opt/wheels ] && FIND="--find-links /opt/wheels"

# 3. torch and torchvision first, pinned as a pair, so that nothing later resolves another torch.
if ! "$VENV/bin/python" -c "
import sys, torch, torchvision, torchvision.ops
sys.exit(0 if (torch.__version__.split('+')[0], torchvision.__version__.split('+')[0]) == ('2.14.1', '0.29.1') else 1)" 2>/dev/null; then
    $PIP install $FIND $TORCH_PIN
fi
# 4. The project and its dev tools (editable, so the console scripts run this checkout).
$PIP install $FIND -e ".[dev]"
# 5. pyrender 0.1.45 pins PyOpenGL 3.1.0, which cannot create an OSMesa context: end at >= 3.1.7.
$PIP install $FIND "PyOpenGL>=3.1.7" 2>&1 | grep -vE "pyrender 0.1.45 requires PyOpenGL|dependency resolver does not currently" || true
"$VENV/bin/python" -c "import OpenGL, sys; v=tuple(int(x) for x in OpenGL.__version__.split('.')[:3]); sys.exit(0 if v >= (3,1,7) else 'PyOpenGL is %s, need >= 3.1.7' % OpenGL.__version__)"
"$VENV/bin/python" -c "import torchvision.ops, torch; torchvision.ops.nms(torch.zeros(1, 4), torch.ones(1), 0.5)" \
    || { echo "setup: torchvision's compiled ops do not load beside this torch" >&2; exit 1; }
echo "$want" > "$STAMP"
echo "setup: done ($("$VENV/bin/python" -c 'import torch, torchvision; print("torch", torch.__version__, "torchvision", torchvision.__version__)'))"
