"""Shared pieces of the benchmark scripts: scenario builders, the machine, timing, tables, JSON."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import statistics
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mas_rukf_env import get_scenario
from mas_rukf_env.config import GraphConfig, ScenarioConfig, as_array

ROOT = Path(__file__).resolve().parents[1]


def ring_scenario(n_agents: int, base: str = "default/uncertain-dynamics", **overrides) -> ScenarioConfig:  # type: ignore[no-untyped-def]
    """``base`` with n agents on a ring (weights 0.7) and one leader link (agent 0, gain 0.8).

    The base preset's initial states, plant parameters h1, h2 and fault rows are tiled.
    """
    cfg = get_scenario(base, **overrides)
    reps = -(-n_agents // cfg.n_agents)

    def tile_rows(m) -> tuple:  # type: ignore[no-untyped-def]
        return tuple(map(tuple, np.tile(as_array(m), (reps, 1))[:n_agents]))

    def tile(v) -> tuple:  # type: ignore[no-untyped-def]
        return tuple(float(a) for a in np.tile(as_array(v), reps)[:n_agents])

    adj = np.zeros((n_agents, n_agents))
    for i in range(n_agents):
        adj[i, (i + 1) % n_agents] = adj[(i + 1) % n_agents, i] = 0.7
    lead = np.zeros(n_agents)
    lead[0] = 0.8
    return dataclasses.replace(
        cfg,
        name=f"{base}/ring{n_agents}",
        plant=dataclasses.replace(
            cfg.plant, x_init=tile_rows(cfg.plant.x_init), h1=tile(cfg.plant.h1), h2=tile(cfg.plant.h2)
        ),
        graph=GraphConfig(adjacency=tuple(map(tuple, adj)), leader_gains=tuple(float(v) for v in lead)),
        fault=dataclasses.replace(
            cfg.fault, uncertainty=tile_rows(cfg.fault.uncertainty), delay=tile_rows(cfg.fault.delay)
        ),
    )


def machine() -> dict:
    """CPU model, core count and the versions that matter."""
    import numba

    model = platform.processor() or "?"
    try:
        with open("/proc/cpuinfo") as f:
            model = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), model)
    except OSError:
        pass
    try:
        import llvmlite.binding as ll

        cpu = ll.get_host_cpu_name()
    except Exception:  # pragma: no cover
        cpu = "?"
    return {
        "cpu": model,
        "llvm_cpu": cpu,
        "logical_cpus": os.cpu_count(),
        "load_average": os.getloadavg() if hasattr(os, "getloadavg") else None,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": numba.__version__,
        "platform": platform.platform(),
    }


def timed(fn: Callable[[], object], repeats: int, warmup: int = 1) -> dict:
    """Median, min and max wall (perf_counter) and CPU (thread_time) seconds of ``repeats`` calls."""
    for _ in range(warmup):
        fn()
    wall, cpu = [], []
    for _ in range(repeats):
        c0 = time.thread_time()
        t0 = time.perf_counter()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
    return {
        "median_s": statistics.median(wall),
        "min_s": min(wall),
        "max_s": max(wall),
        "cpu_median_s": statistics.median(cpu),
        "repeats": repeats,
    }


def table(rows: Sequence[dict], columns: Sequence[tuple[str, str, str]]) -> str:
    """A fixed-width text table; ``columns`` are (key, header, format); a missing key is "-"."""
    heads = [h for _, h, _ in columns]
    cells = [
        [format(r[k], f) if isinstance(r.get(k), int | float) else str(r.get(k, "-")) for k, _, f in columns]
        for r in rows
    ]
    widths = [max(len(h), *(len(c[j]) for c in cells)) if cells else len(h) for j, h in enumerate(heads)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(heads, widths)), "  ".join("-" * w for w in widths)]
    lines += ["  ".join(c.rjust(w) for c, w in zip(row, widths)) for row in cells]
    return "\n".join(lines)


def write_json(path: str | None, payload: dict) -> None:
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        with open(path, "w") as f:
            json.dump(payload, f, indent=2, default=float)
        print(f"wrote {path}")


def cli_main(
    argv: list[str] | None,
    doc: str | None,
    run: Callable[[argparse.Namespace], dict | None],
    show: Callable[[dict], Sequence[str]],
    options: Callable[[argparse.ArgumentParser], Any] | None = None,
    json_help: str | None = None,
) -> dict:
    """A benchmark script's ``main``: parse ``argv`` (the script's ``options``, then ``--json``),
    ``out = run(args)``, print each text of ``show(out)`` (its tables and lines), write ``out`` to
    ``--json`` when given; returns ``out``. ``run`` returning ``None`` (a worker process that
    printed its own line) ends it there, returning ``{}``."""
    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    if options is not None:
        options(ap)
    ap.add_argument("--json", default=None, help=json_help)
    a = ap.parse_args(argv)
    out = run(a)
    if out is None:
        return {}
    for text in show(out):
        print(text)
    write_json(a.json, out)
    return out


def one_thread() -> None:
    """Benchmarks run on one core: one numba thread (no prange in the core anyway)."""
    import numba

    numba.set_num_threads(1)
