"""Where the first compilation's time goes: per function and signature, inclusive and self,
with the part numba spent holding LLVM's lock (optimisation and machine code).

Runs one first call against an empty, private compile cache and listens to numba's own events:
``numba:compile`` (one per signature compiled, nested when a function compiles its callees
while it is typed) and ``numba:llvm_lock`` (LLVM's work), each attributed to the innermost
compilation open at the time. A signature's self time is its inclusive time less its callees';
the rest of its self time is numba's Python front end (bytecode analysis, typing, lowering).

    python benchmarks/compile_profile.py --first env --json benchmarks/data/compile_profile.json
    python benchmarks/compile_profile.py --first simulate
    python benchmarks/compile_profile.py --first warmup

``env``: ``gym.make``, ``reset`` and one ``step`` (an RL user's first step); ``simulate``: one
short RUKF episode (the compiled episode); ``warmup``: ``mas_rukf_env.warmup()`` (every
signature).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from typing import Any


def _first_call(what: str) -> dict[str, Any]:
    if what == "env":
        import gymnasium as gym

        import mas_rukf_env

        env = gym.make(mas_rukf_env.ENV_ID)
        env.reset(seed=0)
        env.step(env.action_space.sample())
        return {}
    if what == "simulate":
        import mas_rukf_env as mre

        mre.simulate(mre.get_scenario("default/uncertain-dynamics", plant__horizon=0.2), "rukf", seed=0)
        return {}
    from mas_rukf_env.warmup import warmup

    out = warmup()
    return {"stages": out["stages"], "compiled": out["compiled"]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--first", choices=("env", "simulate", "warmup"), default="env")
    p.add_argument("--json", help="also write the table here")
    p.add_argument("--top", type=int, default=25)
    a = p.parse_args(argv)
    os.environ["MAS_RUKF_CACHE_DIR"] = tempfile.mkdtemp(prefix="mas-rukf-compile-")  # before the import
    from numba.core import event

    stack: list[list[Any]] = []  # [function, signature, start, callees' time, llvm time]
    rows: list[dict[str, Any]] = []
    llvm_start: list[float] = []

    class Compiles(event.Listener):
        def on_start(self, ev: event.Event) -> None:
            d = ev.data["dispatcher"]
            stack.append([d.py_func.__qualname__, str(ev.data["args"]), time.perf_counter(), 0.0, 0.0])

        def on_end(self, ev: event.Event) -> None:
            name, sig, t0, inner, llvm = stack.pop()
            incl = time.perf_counter() - t0
            rows.append(
                {
                    "function": name,
                    "signature": sig,
                    "inclusive_s": incl,
                    "self_s": incl - inner,
                    "llvm_s": llvm,
                }
            )
            if stack:
                stack[-1][3] += incl

    class Llvm(event.Listener):
        def on_start(self, ev: event.Event) -> None:
            llvm_start.append(time.perf_counter())

        def on_end(self, ev: event.Event) -> None:
            dt = time.perf_counter() - llvm_start.pop()
            if stack:
                stack[-1][4] += dt

    event.register("numba:compile", Compiles())
    event.register("numba:llvm_lock", Llvm())
    t0 = time.perf_counter()
    extra = _first_call(a.first)
    total = time.perf_counter() - t0
    rows.sort(key=lambda r: -r["self_s"])
    llvm = sum(r["llvm_s"] for r in rows)
    print(
        f"first {a.first}: {total:.1f} s, {len(rows)} signatures compiled (numba's own overloads "
        f"included); LLVM {llvm:.1f} s, numba's front end {sum(r['self_s'] for r in rows) - llvm:.1f} s"
    )
    print("| function | self s | of it LLVM s | inclusive s | signature |\n|---|---:|---:|---:|---|")
    for r in rows[: a.top]:
        sig = r["signature"] if len(r["signature"]) < 60 else r["signature"][:57] + "..."
        print(
            f"| {r['function']} | {r['self_s']:.2f} | {r['llvm_s']:.2f} | {r['inclusive_s']:.2f} | `{sig}` |"
        )
    by_fn: dict[str, float] = {}
    for r in rows:
        by_fn[r["function"]] = by_fn.get(r["function"], 0.0) + r["self_s"]
    print("\nself time per function (all its signatures):")
    for fn, s in sorted(by_fn.items(), key=lambda kv: -kv[1])[: a.top]:
        print(f"  {fn}: {s:.2f} s")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(
                {
                    "first": a.first,
                    "total_s": total,
                    "llvm_s": llvm,
                    "machine": {"cpu": platform.processor() or platform.machine(), "load": os.getloadavg()},
                    **extra,
                    "rows": rows,
                },
                f,
                indent=1,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
