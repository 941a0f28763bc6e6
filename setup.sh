#!/usr/bin/env bash
# Create .venv with everything the package, its tests and its tools need.
# Torch comes as the CPU build 2.13.0 (installed first, so no other requirement pulls a CUDA build).
set -euo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
if ! .venv/bin/python -c "import torch" >/dev/null 2>&1; then
    .venv/bin/python -m pip install -q "torch==2.13.0"
fi
# torch pinned on this line too: a requirement that wanted another torch fails here instead of
# pulling a multi-GB CUDA build
.venv/bin/python -m pip install -q -e ".[dev,tensorboard]" "torch==2.13.0"
echo "environment ready: .venv ($(.venv/bin/python -c 'import torch, numba, gymnasium; print("torch", torch.__version__, "numba", numba.__version__, "gymnasium", gymnasium.__version__)'))"
# Compile the closed-loop kernels once now (~30-60 s on a fresh machine) into the user's numba cache
# (docs/install.md), so that the first episode of every later process starts in well under a second.
.venv/bin/mas-rukf warmup
