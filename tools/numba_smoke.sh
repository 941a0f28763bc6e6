#!/usr/bin/env bash
# tools/numba_smoke.sh [NUMBA_VERSION ...]: the package on each numba (default: both ends of the
# range pyproject.toml pins, the one mas_rukf_env/core/_numba_compat.py was checked against).
#
# Per version, in a throwaway venv (numba and what pip picks beside it, numpy included; a copy
# of this checkout's package on PYTHONPATH) and an empty cache folder, two processes:
#   1. import (the compat module must know this numba: no fallback), a whole `simulate`
#      episode and one PettingZoo env step, compiling into the cache (saves);
#   2. the same again: everything loads from the cache (nothing compiles), the same numbers.
# Prints one JSON line per process; exits non-zero at the first failure. About 2-4 min per
# version on 2 cores (the cold compilation); CI runs it on a schedule (docs/install.md).
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
PY=${PYTHON:-python3}
if [ "$#" -eq 0 ]; then set -- 0.59.1 0.68.1; fi

SMOKE='
import json, sys, time
t0 = time.perf_counter()
import numba, numpy
import mas_rukf_env as mre
from mas_rukf_env.core import _jit, _numba_compat as compat
assert compat.ENABLED, compat.PROBLEM
r = mre.simulate("default/uncertain-dynamics", "rukf", seed=0)
env = mre.parallel_env()
env.reset(seed=0)
_, rew, *_ = env.step({a: 4 for a in env.agents})
stats = _jit.cache_stats()
print(json.dumps({"run": sys.argv[1], "numba": numba.__version__, "numpy": numpy.__version__,
                  "seconds": round(time.perf_counter() - t0, 1), "x_hat": float(numpy.sum(r.x_hat)),
                  "reward": float(sum(rew.values())), **stats, "cache": _jit.cache_info().path}))
if sys.argv[1] == "load":
    assert stats["compiled"] == 0 and stats["loaded"] > 0, stats
'

for v in "$@"; do
  work=$(mktemp -d "${TMPDIR:-/tmp}/numba-smoke-$v.XXXXXX")
  trap 'rm -rf "$work"' EXIT
  "$PY" -m venv "$work/venv"
  "$work/venv/bin/pip" install -q "numba==$v" gymnasium pettingzoo platformdirs
  # a snapshot of the package: the cache key hashes the core's sources, and an edit in the
  # checkout between the two runs would give the second an empty folder
  mkdir "$work/src" && cp -r "$ROOT/mas_rukf_env" "$work/src/"
  run() {
    (cd "$work" && PYTHONPATH="$work/src" MAS_RUKF_CACHE_DIR="$work/cache" \
      "$work/venv/bin/python" -c "$SMOKE" "$1")
  }
  first=$(run save | tail -n 1)
  echo "$first"
  second=$(run load | tail -n 1)
  echo "$second"
  "$PY" -c 'import json, sys; a, b = (json.loads(x) for x in sys.argv[1:]); assert (a["x_hat"], a["reward"]) == (b["x_hat"], b["reward"]), (a, b)' "$first" "$second"
  rm -rf "$work"
  trap - EXIT
done
echo "numba smoke passed: $*"
