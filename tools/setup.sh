#!/usr/bin/env bash
# Creates .venv in the repository root and installs everything the project needs.
# Idempotent: a second run with an unchanged pyproject.toml does nothing.
#   tools/setup.sh           the CPU torch 2.13.0 (the wheel on disk here, else PyPI's)
#   tools/setup.sh --cuda    a CUDA torch from PyPI (a GPU machine; bench/gpu.sh)
set -euo pipefail
cd "$(dirname "$0")/.."
CUDA=0
[ "${1:-}" = "--cuda" ] && CUDA=1

PY=${PYTHON:-python3}
VENV=.venv
STAMP=$VENV/.setup-stamp
TORCH_PIN="torch==2.13.0"   # the CPU wheel that lies on disk here; never an unpinned torch (multi-GB CUDA build)
[ "$CUDA" = 1 ] && TORCH_PIN="torch>=2.1,<=2.14.1"  # PyPI's Linux wheels are CUDA builds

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

# 3. torch first, pinned, so that nothing later resolves to a CUDA build.
if [ "$CUDA" = 1 ]; then
    "$VENV/bin/python" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)" 2>/dev/null \
        || $PIP install "$TORCH_PIN"
elif ! "$VENV/bin/python" -c "import torch" 2>/dev/null; then
    $PIP install $FIND "$TORCH_PIN"
fi
# 4. The project and its dev tools (editable, so the console scripts run this checkout).
$PIP install $FIND -e ".[dev]"
# 5. pyrender 0.1.45 pins PyOpenGL 3.1.0, which cannot create an OSMesa context: end at >= 3.1.7.
$PIP install $FIND "PyOpenGL>=3.1.7" 2>&1 | grep -vE "pyrender 0.1.45 requires PyOpenGL|dependency resolver does not currently" || true
"$VENV/bin/python" -c "import OpenGL, sys; v=tuple(int(x) for x in OpenGL.__version__.split('.')[:3]); sys.exit(0 if v >= (3,1,7) else 'PyOpenGL is %s, need >= 3.1.7' % OpenGL.__version__)"

echo "$want" > "$STAMP"
echo "setup: done ($("$VENV/bin/python" -c 'import torch; print("torch", torch.__version__)'))"
