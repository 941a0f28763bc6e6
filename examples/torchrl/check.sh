#!/usr/bin/env bash
# Build .venv-torchrl (the package, the CPU torch 2.13.0 and torchrl; pip resolves torchrl 0.15.0)
# and run the TorchRL example. `make test` runs the example in .venv, where [dev] installs torchrl.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ ! -x .venv-torchrl/bin/python ]; then
    python3 -m venv .venv-torchrl
fi
source tools/torch_cpu.sh
read -r -a TORCH_INDEX <<<"$(torch_index_args .venv-torchrl/bin/python)"
.venv-torchrl/bin/python -m pip install -q "${TORCH_INDEX[@]}" "torch==$TORCH_VERSION"
.venv-torchrl/bin/python -m pip install -q "${TORCH_INDEX[@]}" torchrl "torch==$TORCH_VERSION" -e .
.venv-torchrl/bin/python examples/torchrl/torchrl_envs.py
