#!/usr/bin/env bash
# Build .venv-benchmarl (BenchMARL brings TorchRL, hydra and torchvision; with the CPU torch 2.13.0
# pip resolves benchmarl 1.5.2, torchrl 0.11.1) and run MAPPO and IPPO briefly. Not part of
# `make test`: it needs the network and ~1 min per algorithm.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ ! -x .venv-benchmarl/bin/python ]; then
    python3 -m venv .venv-benchmarl
fi
source tools/torch_cpu.sh
read -r -a TORCH_INDEX <<<"$(torch_index_args .venv-benchmarl/bin/python)"
.venv-benchmarl/bin/python -m pip install -q "${TORCH_INDEX[@]}" "torch==$TORCH_VERSION"
.venv-benchmarl/bin/python -m pip install -q "${TORCH_INDEX[@]}" benchmarl "torch==$TORCH_VERSION" -e .
.venv-benchmarl/bin/python examples/benchmarl/mappo_ippo.py --frames "${FRAMES:-2000}" --horizon 1.0
