#!/usr/bin/env bash
# Build .venv-torchrl (TorchRL pins its own tensordict; with the CPU torch 2.13.0 pip resolves
# torchrl 0.11.1) and run the TorchRL example. Not part of `make test`: it needs the network.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ ! -x .venv-torchrl/bin/python ]; then
    python3 -m venv .venv-torchrl
fi
.venv-torchrl/bin/python -m pip install -q "torch==2.13.0"
.venv-torchrl/bin/python -m pip install -q torchrl "torch==2.13.0" -e .
.venv-torchrl/bin/python examples/torchrl/torchrl_envs.py
