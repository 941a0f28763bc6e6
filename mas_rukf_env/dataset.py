"""Trajectory datasets for supervised (KalmanNet-style) estimators: export and load.

``export_dataset`` runs episodes of chosen scenarios and seeds with a tuner that keeps the loop
(a name of :data:`mas_rukf_env.agents.TUNER_NAMES`; default: the safe tabular learner,
``"rukf"``) through :func:`mas_rukf_env.policy_runner.run_policy` and writes one ``.npz`` file
(NumPy, no pickle) with the arrays of :data:`SCHEMA`. Episodes are stacked on a leading axis E and padded with NaN
after their length (an episode that loses the plant ends early); ``length`` says how many plant
steps are valid. ``load_dataset`` validates the file against the schema and returns the arrays.

Per plant step (N = steps per episode, A agents): true states, measurements and their dropout
mask, the control applied, the leader, the fault signals Delta_i(t) and tau_i(t), and the output
filter's estimate, and the noise events (:class:`~mas_rukf_env.config.EventsConfig`): the
multipliers of the measurement and process noise's standard deviation and a flag where either is
not 1. Per decision period (P periods): the output filter's covariance at the end of the period
and its grid cell.

Files of format version 2 (before the noise events) load with ``v_scale = w_scale = 1`` and no
``event`` flags: their scenarios had no events. The header of format 4 holds the grid size
``grid = [C, D]``, and every cell index must lie inside it; a file of format 2 or 3 (no grid size)
is checked against the grid of the scenario its header names (a preset, or one registered in the
process that loads it), and refused with that reason where the scenario is not known.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from .atomic import atomic_write, check_writable_folder, remove_temp_files
from .config import ScenarioConfig, as_array
from .scenarios import get_scenario

__all__ = ["FORMAT_VERSION", "SCHEMA", "check_output", "export_dataset", "fault_signals", "load_dataset"]

# 2: per-period innovation likelihood terms, dynamics scale; 3: noise events; 4: the grid size
FORMAT_VERSION = 4
_LEGACY_VERSIONS = (2, 3)
_EVENT_ARRAYS = ("v_scale", "w_scale", "event")

# name: (shape, dtype, meaning); E episodes, N plant steps, P periods, A agents
SCHEMA: dict[str, tuple[str, str, str]] = {
    "t": ("(N,)", "float64", "time at the end of each plant step (s)"),
    "x": ("(E, N, A, 4)", "float64", "true states [x1, x2, v1, v2]"),
    "y": ("(E, N, A, 2)", "float64", "measurements (position, or range and bearing from the origin)"),
    "y_mask": ("(E, N, A)", "bool", "False where the measurement dropped out (gamma_k = 0)"),
    "u": ("(E, N, A, 2)", "float64", "control input applied over the step"),
    "x0": ("(N, 2)", "float64", "leader position 0.5 [cos t, sin t]"),
    "delta": ("(E, N, A)", "float64", "multiplicative communication fault Delta_i(t) (0 if none)"),
    "tau": ("(E, N, A)", "float64", "communication delay tau_i(t) in s (0 if none)"),
    "x_hat": ("(E, N, A, 4)", "float64", "output filter's estimate (posterior) after the step"),
    "P_hat": ("(E, P, A, 4, 4)", "float64", "output filter's covariance at the end of each period"),
    "cells": ("(E, P, A, 2)", "int64", "output filter's grid cell (i, j) in each period"),
    "length": ("(E,)", "int64", "valid plant steps of each episode (the rest is NaN padding)"),
    "seed": ("(E,)", "int64", "episode seed"),
    "Q_true": ("(E, 4, 4)", "float64", "the episode's true process noise covariance per step"),
    "R_true": ("(E, 2, 2)", "float64", "the episode's true measurement noise covariance"),
    "nis": ("(E, P, A)", "float64", "output filter's mean NIS nu' S^-1 nu per measurement in each period"),
    "logdet_s": ("(E, P, A)", "float64", "output filter's mean log det S per measurement in each period"),
    "nll": ("(E, P, A)", "float64", "output filter's mean innovation NLL, log det S + nu' S^-1 nu"),
    "fault_scale": ("(E,)", "float64", "the episode's communication-fault scale"),
    "dynamics_scale": ("(E,)", "float64", "the episode's scale of the Table-1 fault and disturbance"),
    "v_scale": ("(E, N, A)", "float64", "event multiplier of the measurement noise's std (1: none)"),
    "w_scale": ("(E, N, A)", "float64", "event multiplier of the process noise's std (1: none)"),
    "event": ("(E, N, A)", "bool", "True where a noise event (degradation, outlier, burst) acted"),
}


def fault_signals(
    cfg: ScenarioConfig, t: np.ndarray, scale: float = 1.0, shift: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Delta_i(t) and tau_i(t), each ``(N, A)``, as the kernel evaluates them (at ``t + shift``:
    the episode's ``time_shift`` under ``randomization.random_times``)."""
    f = cfg.fault
    A = cfg.n_agents
    delta = np.zeros((t.size, A))
    tau = np.zeros((t.size, A))
    if f.mode == "none":
        return delta, tau
    prof = as_array(f.uncertainty if f.mode == "uncertainty" else f.delay)
    val = prof[:, 0] * f.scale * scale * np.sin(prof[:, 1] * (t[:, None] + shift) + prof[:, 2])
    if f.mode == "delay":
        tau = np.abs(val)
    else:
        delta = val
    return delta, tau


def _episode(cfg: ScenarioConfig, estimator: str, seed: int) -> dict[str, np.ndarray]:
    """One episode of the tuner ``estimator`` (:func:`mas_rukf_env.resolver.make_tuner`) through
    :func:`~mas_rukf_env.policy_runner.run_policy`: its steps ``(n, A, .)`` and periods
    ``(P', A, .)`` as far as the episode ran, and the episode's constants."""
    from .policy_runner import run_policy
    from .resolver import make_tuner

    tuner, mode = make_tuner(estimator, "estimator")
    res = run_policy(cfg, tuner, seed, action_mode=mode, filter_records=True)
    ex = res.extra
    return {
        "x": res.x,
        "y": ex["y"],
        "y_mask": ex["y_mask"],
        "u": res.u,
        "x_hat": res.x_hat,
        "P_hat": ex["P_hat"],
        "cells": np.asarray(res.cells, dtype=np.int64),
        "nis": res.nis,
        "logdet_s": ex["logdet"],
        "nll": res.nll,
        "Q_true": ex["Q_true"],
        "R_true": ex["R_true"],
        "fault_scale": np.array(ex["fault_scale"]),
        "dynamics_scale": np.array(ex["dynamics_scale"]),
        "time_shift": float(ex.get("time_shift", 0.0)),
        # the noise events' multipliers per step (1 where none is on)
        **{
            k: np.broadcast_to(ex[name], (cfg.plant.n_steps, cfg.n_agents))[: res.x.shape[0]].copy()
            for k, name in (("v_scale", "vscale"), ("w_scale", "wscale"))
        },
    }


def export_dataset(
    path: str, scenarios: Sequence[str | ScenarioConfig], seeds: Sequence[int], estimator: str = "rukf"
) -> dict[str, Any]:
    """Run every (scenario, seed) episode and write them to ``path`` (one ``.npz`` per scenario
    when several are given: ``path`` is then a folder). Returns a summary."""
    cfgs = [get_scenario(s) for s in scenarios]
    if not seeds:
        raise ValueError("seeds: need at least one seed")
    single = len(cfgs) == 1
    outs = [path if single else os.path.join(path, _file_name(cfg)) for cfg in cfgs]
    check_output(path, len(cfgs))  # before the episodes are computed
    # the temporary files of an export that was killed (its process is gone)
    removed = [
        f
        for out in outs
        for f in remove_temp_files(os.path.dirname(os.path.abspath(out)), False, os.path.basename(out))
    ]
    written = []
    for cfg, out in zip(cfgs, outs, strict=True):
        N = cfg.plant.n_steps
        P = cfg.n_periods
        A = cfg.n_agents
        eps = [_episode(cfg, estimator, int(s)) for s in seeds]
        E = len(eps)
        t = (np.arange(N) + 1) * cfg.plant.dt
        data: dict[str, np.ndarray] = {
            "t": t,
            "x0": 0.5 * np.stack([np.cos(t), np.sin(t)], -1),
            "length": np.array([ep["x"].shape[0] for ep in eps], dtype=np.int64),
            "seed": np.array(seeds, dtype=np.int64),
            "Q_true": np.stack([ep["Q_true"] for ep in eps]),
            "R_true": np.stack([ep["R_true"] for ep in eps]),
        }
        for k, shape in (("x", (4,)), ("y", (2,)), ("u", (2,)), ("x_hat", (4,))):
            arr = np.full((E, N, A, *shape), np.nan)
            for e, ep in enumerate(eps):
                arr[e, : ep[k].shape[0]] = ep[k]
            data[k] = arr
        mask = np.zeros((E, N, A), dtype=bool)
        data["delta"] = np.zeros((E, N, A))
        data["tau"] = np.zeros((E, N, A))
        data["P_hat"] = np.full((E, P, A, 4, 4), np.nan)
        data["cells"] = np.full((E, P, A, 2), -1, dtype=np.int64)
        for k in ("nis", "logdet_s", "nll"):
            data[k] = np.full((E, P, A), np.nan)
        data["fault_scale"] = np.array([float(ep["fault_scale"]) for ep in eps])
        data["dynamics_scale"] = np.array([float(ep["dynamics_scale"]) for ep in eps])
        for e, ep in enumerate(eps):
            n = ep["y_mask"].shape[0]
            mask[e, :n] = ep["y_mask"]
            d, tau = fault_signals(cfg, t, float(ep["fault_scale"]), float(ep["time_shift"]))
            data["delta"][e], data["tau"][e] = d, tau
            data["P_hat"][e, : ep["P_hat"].shape[0]] = ep["P_hat"]
            data["cells"][e, : ep["cells"].shape[0]] = ep["cells"]
            for k in ("nis", "logdet_s", "nll"):
                data[k][e, : ep[k].shape[0]] = ep[k]
        data["y_mask"] = mask
        for k in ("v_scale", "w_scale"):
            data[k] = np.full((E, N, A), np.nan)
            for e, ep in enumerate(eps):
                data[k][e, : ep[k].shape[0]] = ep[k]
        data["event"] = (data["v_scale"] != 1.0) & np.isfinite(data["v_scale"])
        data["event"] |= (data["w_scale"] != 1.0) & np.isfinite(data["w_scale"])
        header = {
            "format_version": FORMAT_VERSION,
            "scenario": cfg.name,
            "estimator": estimator,
            "dt": cfg.plant.dt,
            "measurement": cfg.measurement.model,
            "fault": cfg.fault.mode,
            "grid": list(cfg.grid.shape),  # (C, D): q and r values; every cell index lies inside
            "events": dataclasses.asdict(cfg.events),
            "schema": {k: list(v) for k, v in SCHEMA.items()},
        }
        _write_npz(out, data, header)
        written.append(out)
    return {"files": written, "episodes": len(seeds) * len(cfgs), "removed_temp_files": removed}


def _file_name(cfg: ScenarioConfig) -> str:
    """The file of a scenario in an export of several: ``default_uncertain-dynamics.npz``."""
    return cfg.name.replace("/", "_").replace("+", "_") + ".npz"


def check_output(path: str, n_scenarios: int, what: str = "path") -> None:
    """``ValueError`` naming ``what`` unless an export of ``n_scenarios`` can be written to
    ``path``: a file (not a folder) in a folder this process can write (one scenario), or a
    folder it can create files in (several). Nothing is created; :func:`export_dataset` checks
    this before it computes any episode."""
    if n_scenarios == 1:
        if os.path.isdir(path):
            raise ValueError(f"{what} {path}: is a folder; one scenario is written to a .npz file")
        check_writable_folder(path, what, file=True)
    else:
        check_writable_folder(path, what)


def _write_npz(path: str, data: dict[str, np.ndarray], header: dict[str, Any]) -> None:
    atomic_write(path, lambda f: np.savez_compressed(f, header=np.array(json.dumps(header)), **data))  # type: ignore[arg-type]


def _psd(M: np.ndarray) -> tuple[bool, bool]:
    """(symmetric, positive semi-definite) of a stack of square matrices (relative tolerances)."""
    if M.size == 0:
        return True, True
    scale = np.maximum(np.abs(M).max(axis=(-2, -1)), 1e-300)
    sym = bool(np.all(np.abs(M - np.swapaxes(M, -1, -2)).max(axis=(-2, -1)) <= 1e-9 * scale))
    if not sym:
        return False, False
    lam = np.linalg.eigvalsh(M)
    return True, bool(np.all(lam.min(axis=-1) >= -1e-9 * scale))


def _grid_shape(path: str, header: dict[str, Any], version: Any) -> tuple[tuple[int, int], str]:
    """The grid size ``(C, D)`` of the header (format 4), or for an older file the grid of the
    scenario it names (a preset, or one registered in this process); and where it came from."""
    grid = header.get("grid")
    if grid is None and version in _LEGACY_VERSIONS:
        name = header.get("scenario")
        try:
            return get_scenario(name).grid.shape, f"of scenario {name!r}"  # type: ignore[arg-type]
        except (KeyError, ValueError, TypeError):
            raise ValueError(
                f"{path}: a file of format version {version} has no grid size in its header, and its "
                f"scenario {name!r} is not known here: register it (mas_rukf_env.register_scenario) "
                "before loading, or export the dataset again"
            ) from None
    if not isinstance(grid, list) or len(grid) != 2 or not all(type(n) is int and n >= 1 for n in grid):
        raise ValueError(
            f"{path}: header 'grid' must be [C, D], two integers >= 1 (the grid size), got {grid!r}"
        )
    return (grid[0], grid[1]), "of the header"


def _check_contents(path: str, data: dict[str, np.ndarray], grid: tuple[tuple[int, int], str]) -> None:
    """What the schema's shapes cannot say: lengths, finiteness of the valid part, a monotone
    time axis, cells inside the grid (``grid``: its size and where it came from), symmetric PSD
    covariances, non-negative seeds and scales."""
    N = data["x"].shape[1]
    P = data["P_hat"].shape[1]
    t = data["t"]
    if not np.all(np.isfinite(t)) or (N > 1 and not np.all(np.diff(t) > 0)) or (N and t[0] <= 0):
        raise ValueError(f"{path}: array 't' must be finite, positive and strictly increasing")
    if P < 1 or N % P:
        raise ValueError(f"{path}: {N} plant steps are not a whole number of the {P} periods")
    T = N // P  # plant steps per period
    length = data["length"]
    bad = np.flatnonzero((length < 0) | (length > N))
    if bad.size:
        e = int(bad[0])
        raise ValueError(
            f"{path}: length[{e}]={int(length[e])} outside [0, {N}] (the plant steps per episode)"
        )
    steps = np.arange(N)
    valid = steps[None, :] < length[:, None]  # (E, N)
    for k in ("x", "y", "u", "x_hat", "x0", "delta", "tau", "v_scale", "w_scale"):
        a = data[k]
        v = a if k == "x0" else a[valid]
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{path}: array {k!r} has NaN or inf in the valid part of an episode")
    if np.any(data["tau"][valid] < 0):
        raise ValueError(f"{path}: array 'tau' (a delay) must be >= 0")
    for k in ("v_scale", "w_scale"):
        if np.any(data[k][valid] <= 0):
            raise ValueError(f"{path}: array {k!r} (a noise multiplier) must be > 0")
    flags = (data["v_scale"] != 1.0) | (data["w_scale"] != 1.0)
    if np.any(data["event"][valid] != flags[valid]):
        raise ValueError(f"{path}: array 'event' must be set exactly where v_scale or w_scale is not 1")
    periods = length // T  # periods that ended before the episode did
    pvalid = np.arange(P)[None, :] < periods[:, None]  # (E, P)
    for k in ("nis", "logdet_s", "nll"):
        if not np.all(np.isfinite(data[k][pvalid])):
            raise ValueError(f"{path}: array {k!r} has NaN or inf in a completed period")
    if np.any(data["cells"][pvalid] < 0):
        raise ValueError(f"{path}: array 'cells' has a negative cell index in a completed period")
    (C, D), source = grid
    outside = pvalid[:, :, None] & (data["cells"] >= np.array([C, D])).any(axis=-1)  # (E, P, A)
    if outside.any():
        e, per, ag = (int(n) for n in np.argwhere(outside)[0])
        i, j = (int(v) for v in data["cells"][e, per, ag])
        raise ValueError(
            f"{path}: array 'cells' has cell ({i}, {j}) at [{e}, {per}, {ag}], outside the "
            f"{C} x {D} grid {source}"
        )
    Ph = data["P_hat"][pvalid]
    if not np.all(np.isfinite(Ph)):
        raise ValueError(f"{path}: array 'P_hat' has NaN or inf in a completed period")
    for k, M in (("P_hat", Ph), ("Q_true", data["Q_true"]), ("R_true", data["R_true"])):
        if not np.all(np.isfinite(M)):
            raise ValueError(f"{path}: array {k!r} must be finite")
        sym, psd = _psd(M)
        if not sym:
            raise ValueError(f"{path}: array {k!r} holds a covariance that is not symmetric")
        if not psd:
            raise ValueError(f"{path}: array {k!r} holds a covariance that is not positive semi-definite")
    if np.any(data["seed"] < 0):
        raise ValueError(f"{path}: array 'seed' must be >= 0")
    for k in ("fault_scale", "dynamics_scale"):
        if not np.all(np.isfinite(data[k])) or np.any(data[k] < 0):
            raise ValueError(f"{path}: array {k!r} must be finite and >= 0")


def load_dataset(path: str) -> dict[str, Any]:
    """Arrays of a dataset file plus its ``header``; ``ValueError`` naming the file if it does not
    match the schema (names, shapes, dtypes) or its contents are not a valid dataset: lengths in
    [0, N], finite values in the valid part of every episode (NaN only in the padding), a finite,
    strictly increasing ``t``, symmetric positive semi-definite ``Q_true``, ``R_true`` and
    ``P_hat`` (completed periods)."""
    if not os.path.exists(path):
        raise ValueError(f"{path}: no such dataset file")
    try:
        with np.load(path, allow_pickle=False) as z:
            raw_header = z["header"]
            data = {k: z[k] for k in z.files if k != "header"}
        header = (
            json.loads(str(raw_header)) if raw_header.dtype.kind == "U" and raw_header.ndim == 0 else None
        )
    except Exception as e:
        raise ValueError(f"{path}: not a readable dataset ({type(e).__name__}: {e})") from None
    if not isinstance(header, dict):
        raise ValueError(f"{path}: the header must be a JSON object (a 0-d string array)")
    version = header.get("format_version")
    if version != FORMAT_VERSION and version not in _LEGACY_VERSIONS:
        raise ValueError(f"{path}: format version {version!r}, expected {FORMAT_VERSION}")
    if (
        version in _LEGACY_VERSIONS
        and "x" in data
        and data["x"].ndim == 4
        and not set(_EVENT_ARRAYS) & set(data)
    ):
        shape = data["x"].shape[:3]  # a file from before the noise events: none acted
        data.update(v_scale=np.ones(shape), w_scale=np.ones(shape), event=np.zeros(shape, dtype=bool))
    missing = set(SCHEMA) - set(data)
    if missing:
        raise ValueError(f"{path}: missing arrays {sorted(missing)}")
    for k, nd in (("x", 4), ("P_hat", 5)):
        if data[k].ndim != nd:
            raise ValueError(f"{path}: array {k!r} has {data[k].ndim} dimensions, expected {nd}")
    E, N, A = data["x"].shape[:3]
    for k, (shape, dtype, _) in SCHEMA.items():
        dims = {"E": E, "N": N, "A": A, "P": data["P_hat"].shape[1]}
        toks = [tok.strip() for tok in shape.strip("()").split(",") if tok.strip()]
        want = tuple(dims[tok] if tok in dims else int(tok) for tok in toks)
        if data[k].shape != want or str(data[k].dtype) != dtype:
            raise ValueError(
                f"{path}: array {k!r} has shape {data[k].shape} {data[k].dtype}, expected {want} {dtype}"
            )
    _check_contents(path, data, _grid_shape(path, header, version))
    return {**data, "header": header}
