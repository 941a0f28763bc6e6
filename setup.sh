#!/usr/bin/env bash
# Create .venv with everything the package, its tests and its tools need.
# Torch comes as the CPU build 2.13.0 (installed first, so no other requirement pulls a CUDA build):
# from PyTorch's CPU index where it is reachable, else from the configured index (tools/torch_cpu.sh).
set -euo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-python3}
rm -f .venv/.setup-stamp  # see the end
if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
source tools/torch_cpu.sh
read -r -a TORCH_INDEX <<<"$(torch_index_args .venv/bin/python)"
echo "torch $TORCH_VERSION from: ${TORCH_INDEX[1]:-the configured index} (CPU build)"
if ! .venv/bin/python -c "import torch" >/dev/null 2>&1; then
    .venv/bin/python -m pip install -q "${TORCH_INDEX[@]}" "torch==$TORCH_VERSION"
fi
# torch pinned on this line too: a requirement that wanted another torch fails here instead of
# pulling a multi-GB CUDA build
# (PYTHONWARNINGS: setuptools' "Editable installation" notice, printed on every editable install
# that maps folders, is information only; its real warnings still print)
PYTHONWARNINGS="ignore:Editable installation" \
    .venv/bin/python -m pip install -q "${TORCH_INDEX[@]}" -e ".[dev,tensorboard]" "torch==$TORCH_VERSION"
if .venv/bin/python -c "import sys, torch; sys.exit(torch.version.cuda is None)" 2>/dev/null; then
    echo "setup.sh: warning: .venv has a CUDA build of torch (uninstall it and rerun for the CPU build)" >&2
fi
echo "environment ready: .venv ($(.venv/bin/python -c 'import torch, numba, gymnasium; print("torch", torch.__version__, "numba", numba.__version__, "gymnasium", gymnasium.__version__)'))"
# Compile the closed-loop kernels once now (~30-60 s on a fresh machine) into the user's numba cache
# (docs/install.md), so that the first episode of every later process starts in well under a second.
.venv/bin/mas-rukf warmup
# The stamp the Makefile's targets depend on (written last, so a failed setup leaves none): what
# this run installed, so that `make test` in a set-up clone goes straight to the tests.
.venv/bin/python -m pip freeze >.venv/.setup-stamp.tmp
mv .venv/.setup-stamp.tmp .venv/.setup-stamp
