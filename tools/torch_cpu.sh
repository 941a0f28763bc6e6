# Sourced by setup.sh and examples/*/check.sh (and tests/test_packaging.py): how pip gets the CPU
# build of torch. PyTorch's CPU wheel index is added as an extra index where it answers within a
# few seconds: its torch==2.13.0 is 2.13.0+cpu, which pip prefers to the plain 2.13.0 of PyPI
# (the CUDA build on Linux: ~17 nvidia-* packages and triton, several GB). Where it does not
# answer (no network, a proxy that only lets the package registries through), the configured
# index is used alone: on such machines it must serve the CPU build itself.
# TORCH_CPU_INDEX=off skips the probe; TORCH_CPU_INDEX=<url> names another index.
TORCH_VERSION=2.13.0
TORCH_CPU_INDEX=${TORCH_CPU_INDEX:-https://download.pytorch.org/whl/cpu}

# Prints the pip options ("--extra-index-url URL", or nothing) for the python given as $1.
torch_index_args() {
    local py=${1:-python3}
    [ "$TORCH_CPU_INDEX" = "off" ] && return 0
    local limit=()
    command -v timeout >/dev/null 2>&1 && limit=(timeout 10)  # a hanging DNS lookup too
    if "${limit[@]}" "$py" - "$TORCH_CPU_INDEX" >/dev/null 2>&1 <<'PY'
import sys
import urllib.request

urllib.request.urlopen(sys.argv[1].rstrip("/") + "/torch/", timeout=5).close()
PY
    then
        echo "--extra-index-url $TORCH_CPU_INDEX"
    fi
}
