"""The arguments of a run of ``mas-rukf train``, resolved and checked against its scenario.

:func:`resolve_args` checks a :class:`~mas_rukf_env.train.learn.train_base.TrainArgs` and fills
the per-algorithm defaults (the observation history: :func:`default_obs_history`),
:func:`scenario_configs` builds the training and held-out configs, ``_check_run_memory``
estimates the run's memory against its limit, and :func:`args_from_config` reads a run
folder's arguments back from its ``config.json``, checked like command-line arguments and
against the scenario the run recorded. :mod:`mas_rukf_env.train.learn.train` trains and loads
runs with them.
"""

from __future__ import annotations

import dataclasses
import os
import typing
from typing import Any

from .train_base import RECURRENT_BATCH_SIZE, TrainArgs, as_json, check_args, effective_overrides, read_json

EVENT_OBS_HISTORY = 4  # the decision periods an SB3 learner sees on a scenario with noise events


def default_obs_history(algo: str, cfg: Any) -> int:
    """``obs_history`` when none is given: :data:`EVENT_OBS_HISTORY` for an SB3 algorithm on a
    scenario ``cfg`` with noise events (sensor degradation, outliers or process bursts), else 1.

    On ``default/sensor-degradation`` PPO-shared on the ``energy`` reward beat the best constant
    cell on 5 of 5 training seeds with the last 4 periods in its observation, where without history
    the same training is better or worse than that cell depending on its seed (the benchmark's
    ``ppo-shared-h4`` and ``ppo-shared`` rows, ``docs/benchmark.md``). On a stationary scenario
    history gained little (``docs/evaluation.md``), so the smaller observation stays.
    """
    if algo == "tabular-q":
        return 1
    ev = cfg.events
    events = ev.degradation_windows > 0 or ev.outliers != "none" or ev.burst_windows > 0
    return EVENT_OBS_HISTORY if events else 1


def resolve_args(args: TrainArgs, where: str = "") -> TrainArgs:
    """Validate ``args`` and fill the per-algorithm defaults (a new, frozen ``TrainArgs``); the
    env arguments are validated by the run's :func:`env_spec`."""
    check_args(args, where)
    cfg_train, _ = scenario_configs(args, where)
    if args.obs_history is None:
        args = dataclasses.replace(args, obs_history=default_obs_history(args.algo, cfg_train))
    central = args.sharing == "centralised"
    mode = args.action_mode
    if args.algo == "tabular-q":
        mode = mode or "move"
        if args.sharing == "centralised":
            raise ValueError(f"{where}sharing='centralised': tabular-q needs shared or per-agent")
        if mode != "move":
            raise ValueError(f"{where}action_mode={mode!r}: tabular-q moves on the grid (action_mode='move')")
        if args.obs_history != 1:
            raise ValueError(
                f"{where}obs_history={args.obs_history!r}: tabular-q's state is its grid cell (obs_history=1)"
            )
    else:
        if args.sharing == "per-agent":
            raise ValueError(
                f"{where}sharing='per-agent' is for tabular-q; {args.algo} takes shared or centralised"
            )
        if args.algo == "sac":
            mode = mode or "continuous"
        elif args.algo == "dqn":
            mode = mode or ("joint-cell" if central else "move")
        else:
            mode = mode or "move"
        allowed = {
            ("ppo", False): ("move", "cell", "continuous"),
            ("recurrent-ppo", False): ("move", "cell", "continuous"),
            ("a2c", False): ("move", "cell", "continuous"),
            ("ppo", True): ("move", "cell", "joint-cell", "continuous"),
            ("recurrent-ppo", True): ("move", "cell", "joint-cell", "continuous"),
            ("a2c", True): ("move", "cell", "joint-cell", "continuous"),
            ("dqn", False): ("move", "cell"),
            ("dqn", True): ("joint-cell",),
            ("sac", False): ("continuous",),
            ("sac", True): ("continuous",),
        }[(args.algo, central)]
        if mode not in allowed:
            raise ValueError(
                f"{where}action_mode={mode!r}: {args.algo} with sharing={args.sharing!r} takes {list(allowed)}"
            )
    defaults: dict[str, Any] = {
        "ppo": {"learning_rate": 3e-4, "n_steps": 512 if central else 256, "batch_size": 512, "n_epochs": 10},
        # batch_size: the whole rollout (it is clamped to n_steps * sub-envs). A minibatch of
        # RecurrentPPO is a set of padded sequences and costs one sequential LSTM pass, so one
        # minibatch per epoch trains ~6x faster on a CPU than PPO's 512 (measured: 1 M
        # agent-decisions ~14 min instead of ~54 min)
        "recurrent-ppo": {
            "learning_rate": 3e-4,
            "n_steps": 512 if central else 256,
            "batch_size": RECURRENT_BATCH_SIZE,
            "n_epochs": 10,
        },
        "a2c": {"learning_rate": 7e-4, "n_steps": 32 if central else 8},
        "dqn": {"learning_rate": 5e-4, "batch_size": 256, "learning_starts": 2000},
        "sac": {"learning_rate": 3e-4, "batch_size": 256, "learning_starts": 2000},
        "tabular-q": {},
    }[args.algo]
    fill = {k: v for k, v in defaults.items() if getattr(args, k) is None}
    if args.algo in ("ppo", "recurrent-ppo", "a2c") and args.ent_coef is None:
        fill["ent_coef"] = 0.0
    out = dataclasses.replace(args, action_mode=mode, resume=None, restart=False, **fill)
    env_spec(out, cfg_train, where)  # the env's arguments (obs_history included): their one check
    return out


def env_spec(args: TrainArgs, cfg: Any, where: str = "") -> Any:
    """The :class:`~mas_rukf_env.envs.spec.TuningSpec` of a run's training env on ``cfg``
    (``args.obs_history`` resolved): the one validation of the env's arguments, a
    ``ValueError`` prefixed by ``where``."""
    from mas_rukf_env.envs.spec import TuningSpec

    try:
        return TuningSpec(
            scenario=cfg,
            action_mode=args.action_mode or "move",
            reward_mode=args.reward_mode,
            obs_history=args.obs_history,  # type: ignore[arg-type]
            num_envs=args.num_envs,
        )
    except ValueError as e:
        raise ValueError(f"{where}{e}") from None


def scenario_configs(args: TrainArgs, where: str = "") -> tuple[Any, Any]:
    """The training and held-out configs; ``ValueError`` naming the scenario or override."""
    from mas_rukf_env.envs.base import make_config

    try:
        ov = effective_overrides(args)
        return make_config(args.scenario, True, "train", **ov), make_config(args.scenario, True, "test", **ov)
    except KeyError as e:
        raise ValueError(f"{where}scenario={args.scenario!r}: {e.args[0] if e.args else e}") from None
    except ValueError as e:
        raise ValueError(
            f"{where}scenario={args.scenario!r} with overrides {list(args.overrides)}: {e}"
        ) from None


def _check_run_memory(args: TrainArgs, cfg: Any, where: str = "") -> None:
    """The environments' and SB3 buffers' estimated memory against the limit (resolved ``args``)."""
    assert args.obs_history is not None, "resolve_args fills obs_history"
    hist = args.obs_history
    from mas_rukf_env.envs.base import OBS_DIM
    from mas_rukf_env.envs.vector import check_memory, estimate_memory

    A = cfg.n_agents
    need = estimate_memory(cfg, args.num_envs, hist)
    if args.sharing == "centralised":
        need = int(need * 1.5)  # num_envs separate Gymnasium envs, each with its own objects
    n_sub = args.num_envs * (1 if args.sharing == "centralised" else A)
    obs = hist * OBS_DIM * (A if args.sharing == "centralised" else 1)
    act = 2 * A if args.sharing == "centralised" else 2
    if args.algo in ("dqn", "sac"):
        need += args.buffer_size * (2 * 4 * obs + 8 * act + 3 * 4)
    elif args.algo in ("ppo", "a2c") and args.n_steps is not None:
        need += args.n_steps * n_sub * 4 * (obs + act + 6)
    elif args.algo == "recurrent-ppo" and args.n_steps is not None:
        from .sb3_loop import LSTM_HIDDEN_SIZE

        # and the actor's and critic's LSTM states (h, c) of every step
        need += args.n_steps * n_sub * 4 * (obs + act + 6 + 4 * LSTM_HIDDEN_SIZE)
    if args.normalize:  # VecNormalize's float64 normalised copy of the observations
        need += 8 * n_sub * obs
    # the networks' first layers (obs x width float32 weights, their gradients and Adam's two
    # moments): actor and critic (DQN: the Q-network and its target; SAC: the actor, two
    # critics and their targets); recurrent-ppo's LSTMs take the observation (4 gates)
    if args.algo != "tabular-q":
        nets = 5 if args.algo == "sac" else 2
        if args.algo == "recurrent-ppo":
            from .sb3_loop import LSTM_HIDDEN_SIZE

            width = 4 * LSTM_HIDDEN_SIZE
        else:
            width = args.net_arch[0] if args.net_arch else 1
        need += nets * 4 * 4 * obs * width
    what = (
        f"num_envs={args.num_envs}"
        + (
            f", buffer_size={args.buffer_size}"
            if args.algo in ("dqn", "sac")
            else f", n_steps={args.n_steps}"
            if args.algo in ("ppo", "a2c", "recurrent-ppo")
            else ""
        )
        + (f", obs_history={hist}" if hist > 1 else "")
    )
    check_memory(
        f"{where}{what}",
        need,
        args.max_env_memory_gb,
        "--max-env-memory-gb",
        "fewer copies" + (" or a shorter obs_history" if hist > 1 else ""),
    )


# ---------------------------------------------------------------------------------------------
# a run folder's arguments (its config.json)


def args_from_config(run_dir: str) -> TrainArgs:
    """The run's arguments from its ``config.json``, checked like command-line arguments (a
    ``ValueError`` names the file and the argument)."""
    p = os.path.join(run_dir, "config.json")
    if not os.path.isdir(run_dir):
        raise ValueError(f"{run_dir}: no such run folder")
    if not os.path.exists(p):
        raise ValueError(f"{run_dir}: not a run folder (no config.json)")
    try:
        doc = read_json(p)
    except (OSError, ValueError) as e:
        raise ValueError(f"{p}: not valid JSON ({type(e).__name__}: {e})") from None
    saved = doc.get("args") if isinstance(doc, dict) else None
    if not isinstance(saved, dict):
        raise ValueError(f"{p}: needs an object 'args' (the run's arguments)")
    names = {f.name for f in dataclasses.fields(TrainArgs)}
    unknown = sorted(set(saved) - names)
    if unknown:
        raise ValueError(f"{p}: args: unknown argument(s) {unknown}")
    seq = {
        f.name
        for f in dataclasses.fields(TrainArgs)
        if typing.get_origin(typing.get_type_hints(TrainArgs)[f.name]) is tuple
    }
    kw: dict[str, Any] = {k: tuple(v) if k in seq and isinstance(v, list) else v for k, v in saved.items()}
    args = TrainArgs(**kw)
    if "obs_history" not in saved:  # a run of a version before obs_history
        args = dataclasses.replace(args, obs_history=saved_obs_history(run_dir, args))
    args = resolve_args(dataclasses.replace(args, resume=None, restart=False), where=f"{p}: args.")
    _check_scenario_config(p, doc, args)
    return args


def saved_obs_history(run_dir: str, args: TrainArgs) -> int:
    """The ``obs_history`` of a run whose ``config.json`` predates the field: read from the
    observation shape its SB3 model saved (``final_model.zip``, else a checkpoint's zip; the
    plain JSON ``observation_space._shape`` of SB3's ``data``, nothing unpickled), else 1, the
    only history of those versions (tabular-q's always). Never from the run's name.

    Today's default (:func:`default_obs_history`: 4 on a scenario with noise events) would give
    such a run an env its model cannot read."""
    import glob
    import json
    import zipfile

    from mas_rukf_env.envs.base import OBS_DIM

    if args.algo == "tabular-q":
        return 1
    zips = [os.path.join(run_dir, "final_model.zip")]
    zips += sorted(glob.glob(os.path.join(run_dir, "**", "*.zip"), recursive=True), reverse=True)
    per_period = OBS_DIM * (scenario_configs(args)[0].n_agents if args.sharing == "centralised" else 1)
    for z in zips:
        try:
            with zipfile.ZipFile(z) as f:
                shape = json.loads(f.read("data"))["observation_space"]["_shape"]
            width = int(shape[-1])
        except (OSError, KeyError, TypeError, ValueError, IndexError, zipfile.BadZipFile):
            continue
        if width > 0 and width % per_period == 0:
            return width // per_period
    return 1


def _check_scenario_config(p: str, doc: dict[str, Any], args: TrainArgs) -> None:
    """``ValueError`` naming ``p`` when its ``args`` disagree with the ``scenario_config`` it
    recorded at the start of the run: the scenario's name and the value of every override.

    An edit of ``args.scenario`` or ``args.overrides`` would otherwise make ``evaluate`` report
    the policy as another scenario's result. Only what the args set is compared, not the whole
    config, so that a preset or a field added in a later version does not fail older runs.
    """
    stored = doc.get("scenario_config")
    if not isinstance(stored, dict):
        raise ValueError(f"{p}: needs an object 'scenario_config' (the config the run trained on)")
    cfg_train, _ = scenario_configs(args, f"{p}: args.")
    built = as_json(dataclasses.asdict(cfg_train))
    if stored.get("name") != built["name"]:
        raise ValueError(
            f"{p}: args.scenario={args.scenario!r}, but the run trained on scenario_config.name="
            f"{stored.get('name')!r} (the file was edited)"
        )
    for key in effective_overrides(args):
        mine: Any = built
        theirs: Any = stored
        for part in key.split("__"):
            mine = mine.get(part) if isinstance(mine, dict) else None
            theirs = theirs.get(part) if isinstance(theirs, dict) else None
        if mine != theirs:
            raise ValueError(
                f"{p}: args.overrides gives {key}={mine!r}, but the run trained with "
                f"scenario_config.{key.replace('__', '.')}={theirs!r} (the file was edited)"
            )
