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
.venv/bin/python -m pip install -q -e ".[dev,tensorboard]"
echo "environment ready: .venv ($(.venv/bin/python -c 'import torch, numba, gymnasium; print("torch", torch.__version__, "numba", numba.__version__, "gymnasium", gymnasium.__version__)'))"
# Compile the closed-loop kernels once now (~30 s on a fresh machine); numba caches them next to
# the sources, so the first episode of every later process starts in well under a second.
.venv/bin/python -c "
import time; t0 = time.perf_counter()
import mas_rukf_env as mre
mre.simulate('default/uncertain-dynamics', 'rukf', seed=0, record=False)
env = mre.parallel_env(scenario='default/uncertain-dynamics'); env.reset(seed=0); env.step({a: 4 for a in env.agents})
print(f'kernels compiled and cached ({time.perf_counter() - t0:.1f} s)')
"
