"""How much memory an environment will need, checked before anything is allocated.

:func:`estimate_memory` sizes ``num_envs`` scenario copies; :func:`check_env_memory` (called by
every env's constructor, through ``build_core``) raises a ``ValueError`` that names the arguments when the estimate
exceeds the limit (``max_memory_gb``, ``$MAS_RUKF_MAX_ENV_MEMORY_GB``, or min(4 GiB, half the
RAM)). Re-exported by :mod:`mas_rukf_env.envs.vector`, their home before.
"""

from __future__ import annotations

import os

from ..config import ScenarioConfig
from ..core.observe import OBS_DIM

__all__ = [
    "MEMORY_LIMIT_ENV",
    "OBS_COPIES",
    "check_env_memory",
    "check_memory",
    "default_memory_limit",
    "estimate_memory",
]

_GiB = 1024**3
MEMORY_LIMIT_ENV = "MAS_RUKF_MAX_ENV_MEMORY_GB"


#: obs-sized arrays an environment holds at its peak, per scenario copy: the core's observation
#: history, the step's shifted copy and the copy it returns, and the bounds of the observation
#: spaces (``low``/``high`` float32 and their bool masks, of the batch for a vector env).
#: Measured with ``tracemalloc`` (``tests/reliability/test_disk_trust_more.py``): 6.0 (the single
#: envs) to 6.5 (vector and SB3 envs) obs-sized arrays beyond the rest of the estimate.
OBS_COPIES = 7


def estimate_memory(cfg: ScenarioConfig, num_envs: int, obs_history: int = 1) -> int:
    """Estimated peak bytes of ``num_envs`` scenario copies of ``cfg`` while they step, with
    observations of ``obs_history`` periods.

    Per copy: the closed-loop state (true states, CNN weights, three filters, the delay history,
    received estimates, the adaptive filter's window and parameters, noise matrices) twice (a
    partial step works on a copy), the noise draws of the periods drawn ahead, the adapter's
    arrays, :data:`OBS_COPIES` observation-sized arrays (``A * obs_history * 14`` float32) and
    about 9 KiB of Python objects (eight noise generators). Measured against ``tracemalloc`` in
    ``tests/reliability/test_runs.py``: the default preset needs ~116 KiB per copy (~47 KiB of it
    the 16 periods of draws ahead) with ``obs_history=1``; each period of history adds 2.3 KiB.
    """
    from ..core import sim
    from ..core.drawahead import block_periods

    A = cfg.n_agents
    nb = cfg.controller.n_basis
    H = sim.core_params(cfg).n_hist
    T = cfg.tuning.period
    W = cfg.aukf.window
    state = 8 * (
        A * (4 + 2 * nb + 12 + 48 + 16 + 4 + 8 * W + 2 + 4 + 3) + H * A * 4 + A * A * 4 + 2 * (16 + 4) + 6
    )
    draws = 8 * T * A * (6 + (1 if cfg.measurement.dropout_prob > 0 else 0)) + 8 * A
    if cfg.fault.link_dropout_prob > 0:
        draws += 8 * T * A * A
    # the blocks drawn ahead (core.drawahead), and one period's gathered copy
    draws *= block_periods(cfg) + 1
    obs = 4 * A * int(obs_history) * OBS_DIM
    adapter = OBS_COPIES * obs + 8 * A * 40
    per_copy = 2 * state + draws + adapter + 9 * 1024 + 4 * 1024
    return int(num_envs) * per_copy


def default_memory_limit() -> float:
    """Bytes: ``$MAS_RUKF_MAX_ENV_MEMORY_GB`` GiB if set, else min(4 GiB, half the RAM)."""
    env = os.environ.get(MEMORY_LIMIT_ENV)
    if env:
        try:
            v = float(env)
        except ValueError:
            raise ValueError(f"${MEMORY_LIMIT_ENV}={env!r}: must be a number of GiB") from None
        if not v > 0:
            raise ValueError(f"${MEMORY_LIMIT_ENV}={env!r}: must be > 0")
        return v * _GiB
    try:
        ram = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # pragma: no cover - no sysconf
        ram = 8 * _GiB
    return float(min(4 * _GiB, ram / 2))


def check_memory(
    what: str,
    need: int,
    limit_gb: float | None = None,
    how: str | None = "max_memory_gb",
    fewer: str = "fewer copies",
) -> None:
    """``ValueError`` when ``need`` bytes exceed the limit (``limit_gb`` GiB, or the default).

    The message names ``what`` (the arguments that set the size), the estimate and the limit,
    and how to get under it: use ``fewer`` (say "fewer copies"), or raise the limit through the
    argument ``how`` (None: only through ``$MAS_RUKF_MAX_ENV_MEMORY_GB``)."""
    if limit_gb is not None and (
        isinstance(limit_gb, bool) or not isinstance(limit_gb, int | float) or not limit_gb > 0
    ):
        raise ValueError(f"{how or 'max_memory_gb'}={limit_gb!r}: must be a number > 0 (GiB) or None")
    limit = default_memory_limit() if limit_gb is None else float(limit_gb) * _GiB
    if need > limit:
        raise ValueError(
            f"{what}: needs an estimated {need / _GiB:.2f} GiB, above the limit of {limit / _GiB:.2f} GiB "
            f"(default: min(4 GiB, half the RAM)); use {fewer}, or raise the limit with "
            + (f"{how}=... or " if how else "")
            + f"${MEMORY_LIMIT_ENV}"
        )


def check_env_memory(
    cfg: ScenarioConfig, num_envs: int, obs_history: int, limit_gb: float | None, how: str | None
) -> None:
    """:func:`check_memory` of :func:`estimate_memory` for an environment's
    :class:`~mas_rukf_env.envs.spec.TuningSpec` (which validated ``num_envs`` and
    ``obs_history``), before anything is allocated; ``what`` names ``num_envs`` (when above 1)
    and ``obs_history`` (when above 1)."""
    k = obs_history
    parts = ([f"num_envs={num_envs}"] if num_envs > 1 or k == 1 else []) + (
        [f"obs_history={k}"] if k > 1 else []
    )
    fewer = (
        "fewer copies"
        if k == 1
        else "fewer copies or a shorter obs_history"
        if num_envs > 1
        else "a shorter obs_history"
    )
    check_memory(", ".join(parts), estimate_memory(cfg, num_envs, k), limit_gb, how, fewer)
