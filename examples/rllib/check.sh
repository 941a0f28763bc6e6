#!/usr/bin/env bash
# Build .venv-rllib (ray[rllib] pins gymnasium 1.2.2, so it gets its own environment) and run the
# RLlib example. CI can run this when it has the time and network for the extra.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ ! -x .venv-rllib/bin/python ]; then
    python3 -m venv .venv-rllib
fi
source tools/torch_cpu.sh
read -r -a TORCH_INDEX <<<"$(torch_index_args .venv-rllib/bin/python)"
.venv-rllib/bin/python -m pip install -q "${TORCH_INDEX[@]}" "torch==$TORCH_VERSION"
.venv-rllib/bin/python -m pip install -q "${TORCH_INDEX[@]}" "ray[rllib]>=2.40" -e .
.venv-rllib/bin/python examples/rllib/train_rllib_ppo.py --iterations "${ITERATIONS:-2}"
