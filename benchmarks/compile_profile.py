"""Where the first compilation's time goes: per function and signature, inclusive and self.

Runs ``mas_rukf_env.warmup()`` against an empty, private compile cache and times every signature
from its cache miss (numba starts compiling it) to its save into the cache (done). A function
compiles its callees while it is typed, so a caller's inclusive time holds theirs; the self time
subtracts the callees that ran inside it.

    python benchmarks/compile_profile.py --json benchmarks/data/compile_profile.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", help="also write the table here")
    p.add_argument("--top", type=int, default=25)
    a = p.parse_args(argv)
    tmp = tempfile.mkdtemp(prefix="mas-rukf-compile-")
    os.environ["MAS_RUKF_CACHE_DIR"] = tmp  # before the package is imported
    from mas_rukf_env.core import _jit

    events: list[tuple[str, str, float, float | None]] = []
    open_: dict[tuple[str, str], int] = {}

    def on_miss(name: str, sig: object) -> None:
        key = (name, str(tuple(sig)))  # type: ignore[arg-type]
        open_[key] = len(events)
        events.append((name, key[1], time.perf_counter(), None))

    save = _jit._FunctionCache.save_overload

    def timed_save(self: object, sig: object, data: object) -> None:
        key = (self._py_func.__name__, str(tuple(sig)))  # type: ignore[attr-defined, arg-type]
        if key in open_:
            n, s, t0, _ = events[open_[key]]
            events[open_.pop(key)] = (n, s, t0, time.perf_counter())
        save(self, sig, data)  # type: ignore[arg-type]

    _jit.COMPILE_LISTENERS.append(on_miss)
    _jit._FunctionCache.save_overload = timed_save  # type: ignore[method-assign]
    from mas_rukf_env.warmup import warmup

    t0 = time.perf_counter()
    out = warmup(progress=lambda line: print(line, file=sys.stderr, flush=True) if line[0] == "[" else None)
    total = time.perf_counter() - t0
    rows = []
    for k, (name, sig, start, end) in enumerate(events):
        if end is None:
            continue
        inner = [e for e in events[k + 1 :] if e[3] is not None and e[2] >= start and e[3] <= end]
        # direct children only: those not inside another inner one
        direct = [e for e in inner if not any(o is not e and o[2] <= e[2] and e[3] <= o[3] for o in inner)]  # type: ignore[operator]
        incl = end - start
        rows.append({"function": name, "signature": sig, "inclusive_s": incl,
                     "self_s": incl - sum(e[3] - e[2] for e in direct)})  # type: ignore[operator]  # fmt: skip
    rows.sort(key=lambda r: -r["self_s"])
    print(f"warmup: {out['compiled']} signatures compiled in {total:.1f} s ({len(rows)} timed)")
    print("| function | self (s) | inclusive (s) | signature |\n|---|---|---|---|")
    for r in rows[: a.top]:
        sig = r["signature"] if len(r["signature"]) < 70 else r["signature"][:67] + "..."
        print(f"| {r['function']} | {r['self_s']:.1f} | {r['inclusive_s']:.1f} | `{sig}` |")
    by_fn: dict[str, float] = {}
    for r in rows:
        by_fn[r["function"]] = by_fn.get(r["function"], 0.0) + r["self_s"]
    print("\nself time per function (all signatures):")
    for fn, s in sorted(by_fn.items(), key=lambda kv: -kv[1])[: a.top]:
        print(f"  {fn}: {s:.1f} s")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(
                {"total_s": total, "compiled": out["compiled"], "stages": out["stages"], "rows": rows},
                f,
                indent=1,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
