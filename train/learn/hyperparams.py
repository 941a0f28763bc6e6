"""The SB3 hyperparameters of ``mas-rukf train --hyperparams``: every key an argument of the
algorithm's constructor, every value of the kind that argument takes, checked before anything
is built."""

from __future__ import annotations

import inspect
import math
from typing import Any

__all__ = ["algo_cls", "check_hyperparams", "is_number"]


def is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def algo_cls(algo: str) -> Any:
    if algo == "recurrent-ppo":
        try:
            from sb3_contrib import RecurrentPPO
        except ImportError:  # pragma: no cover  (sb3-contrib is a dependency of the [rl] extra)
            raise ValueError("algo='recurrent-ppo' needs sb3-contrib (pip install sb3-contrib)") from None
        return RecurrentPPO
    from stable_baselines3 import A2C, DQN, PPO, SAC

    return {"ppo": PPO, "a2c": A2C, "dqn": DQN, "sac": SAC}[algo]


# SB3 constructor arguments mas-rukf sets itself (refused in --hyperparams)
_RESERVED_HP = {"policy", "env", "seed", "device", "verbose", "tensorboard_log", "_init_setup_model"}
# value rules of the SB3 hyperparameters: (kind, bound)
_HP_RULES: dict[str, tuple[str, float]] = {
    **dict.fromkeys(
        ("n_steps", "batch_size", "n_epochs", "buffer_size", "target_update_interval"), ("int", 1)
    ),
    **dict.fromkeys(("stats_window_size",), ("int", 1)),
    **dict.fromkeys(("learning_starts",), ("int", 0)),
    **dict.fromkeys(("gradient_steps", "sde_sample_freq"), ("int", -1)),
    **dict.fromkeys(
        (
            "gamma",
            "gae_lambda",
            "tau",
            "exploration_fraction",
            "exploration_initial_eps",
            "exploration_final_eps",
        ),
        ("unit", 0),
    ),
    **dict.fromkeys(("learning_rate", "clip_range", "max_grad_norm", "rms_prop_eps"), ("pos", 0)),
    **dict.fromkeys(("vf_coef",), ("nonneg", 0)),
    **dict.fromkeys(("target_kl", "clip_range_vf"), ("pos-or-none", 0)),
    **dict.fromkeys(
        (
            "normalize_advantage",
            "use_rms_prop",
            "use_sde",
            "use_sde_at_warmup",
            "optimize_memory_usage",
            "sde_sample_freq_bool",
        ),
        ("bool", 0),
    ),
    **dict.fromkeys(("policy_kwargs", "replay_buffer_kwargs", "rollout_buffer_kwargs"), ("dict", 0)),
}


def check_hyperparams(algo: str, hp: dict[str, Any], where: str) -> None:
    """Every key an argument of the algorithm's constructor, with a value of the right kind."""
    import difflib

    cls = algo_cls(algo)
    params = set(inspect.signature(cls.__init__).parameters) - {"self", "args", "kwargs"}
    for k, v in hp.items():
        if k in _RESERVED_HP:
            raise ValueError(f"{where}hyperparams: {k!r} is set by mas-rukf train (use its own option)")
        if k not in params:
            close = difflib.get_close_matches(k, sorted(params - _RESERVED_HP), n=3)
            hint = f"; did you mean {close}" if close else f"; {algo} takes {sorted(params - _RESERVED_HP)}"
            raise ValueError(f"{where}hyperparams: {k!r} is not an argument of SB3 {cls.__name__}{hint}")
        kind, bound = _HP_RULES.get(k, ("any", 0))
        bad = False
        if kind == "int":
            bad = not (isinstance(v, int) and not isinstance(v, bool) and v >= bound)
            if k == "gradient_steps" and v == 0:
                bad = True
        elif kind == "unit":
            bad = not (is_number(v) and 0.0 <= v <= 1.0)
        elif kind == "pos":
            bad = not (is_number(v) and v > 0)
        elif kind == "nonneg":
            bad = not (is_number(v) and v >= 0)
        elif kind == "pos-or-none":
            bad = v is not None and not (is_number(v) and v > 0)
        elif kind == "bool":
            bad = not isinstance(v, bool)
        elif kind == "dict":
            bad = not isinstance(v, dict)
        elif k == "ent_coef":
            bad = not (
                (is_number(v) and v >= 0) or (algo == "sac" and isinstance(v, str) and v.startswith("auto"))
            )
        elif k == "train_freq":
            ok_int = isinstance(v, int) and not isinstance(v, bool) and v >= 1
            ok_pair = (
                isinstance(v, list)
                and len(v) == 2
                and isinstance(v[0], int)
                and not isinstance(v[0], bool)
                and v[0] >= 1
                and v[1] in ("step", "episode")
            )
            bad = not (ok_int or ok_pair)
        if bad:
            rule = {
                "int": f"an integer >= {bound:g}" + (" (not 0)" if k == "gradient_steps" else ""),
                "unit": "a number in [0, 1]",
                "pos": "a number > 0",
                "nonneg": "a number >= 0",
                "pos-or-none": "null or a number > 0",
                "bool": "true or false",
                "dict": "a JSON object",
            }.get(kind, "a valid value (see the SB3 documentation)")
            raise ValueError(f"{where}hyperparams: {k}={v!r}: must be {rule}")
