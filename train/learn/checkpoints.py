"""Checkpoints of a training run: the files, their sha256 manifests and how they are read back.

A checkpoint is complete when its ``manifest_<t>.json`` lists every file with its sha256 and size
(``latest.json`` is written last); :func:`find_checkpoint` picks the newest one whose files verify
and falls back past damaged ones. The state files are ``.npz`` + JSON through
:func:`mas_rukf_env.atomic.save_state` / :func:`~mas_rukf_env.atomic.load_state` with an explicit list of
classes (:func:`state_classes`): the training env, the ``VecNormalize`` statistics, the replay buffer,
SB3's last observation and episode buffers and the generators' states.
"""

from __future__ import annotations

import copy
import inspect
import os
import random
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from mas_rukf_env.atomic import load_state, save_state, sha256_file

from .run_folder import CKPT_FILE_RE, MANIFEST_FILE_RE, Run
from .train_base import CHECKPOINT_FORMAT, is_number, read_json

if TYPE_CHECKING:
    from .train_base import TrainArgs


class EnvChainState(Protocol):
    """What a checkpoint saves of the training's env chain (``sb3_loop.EnvChain``)."""

    timer: Any
    norm: Any

    def state(self) -> dict[str, Any]: ...


# ---------------------------------------------------------------------------------------------
# checkpoints: manifests with checksums, verification, fallback


def _verify(folder: str, m: Any, src: str) -> str | None:
    """Why the checkpoint manifest ``m`` (read from ``src``) cannot be used, or ``None``."""
    if not isinstance(m, dict):
        return f"{src} is not a JSON object"
    if m.get("format") != CHECKPOINT_FORMAT or not isinstance(m.get("sha256"), dict):
        return f"{src} is a checkpoint of format {m.get('format', 1)!r} (pickled state, no checksums)"
    t, files, sha = m.get("timesteps"), m.get("files"), m["sha256"]
    if not isinstance(t, int) or isinstance(t, bool) or t < 0 or not isinstance(files, dict) or not files:
        return f"{src}: bad 'timesteps' or 'files'"
    for fname in files.values():
        if not isinstance(fname, str) or not CKPT_FILE_RE.match(fname) or fname.endswith(".pkl"):
            return f"{src}: bad file name {fname!r}"
        p = os.path.join(folder, fname)
        if not os.path.isfile(p):
            return f"{p} is missing"
        if m.get("bytes", {}).get(fname) not in (None, os.path.getsize(p)):
            return f"{p} has {os.path.getsize(p)} bytes, the manifest says {m['bytes'][fname]} (truncated?)"
        if sha.get(fname) != sha256_file(p):
            return f"{p} is damaged (its sha256 differs from the manifest's)"
    return None


def find_checkpoint(run_dir: str) -> tuple[dict[str, Any] | None, list[str]]:
    """The newest complete, verified checkpoint of ``run_dir`` (its manifest) and warnings about
    the newer ones that were skipped (each names the file). ``(None, [])`` when the folder holds
    no checkpoint files at all; ``ValueError`` when it holds some but none is usable (never a
    silent restart: the caller decides, e.g. ``--restart``)."""
    d = os.path.join(run_dir, "checkpoints")
    names = os.listdir(d) if os.path.isdir(d) else []
    cands: dict[int, tuple[dict[str, Any], str]] = {}
    notes: list[str] = []
    legacy: list[str] = []
    latest = os.path.join(d, "latest.json")
    for f in ["latest.json", *sorted(f for f in names if MANIFEST_FILE_RE.match(f))]:
        p = os.path.join(d, f)
        if not os.path.exists(p):
            continue
        try:
            m = read_json(p)
        except (OSError, ValueError) as e:
            notes.append(f"{p} is damaged ({type(e).__name__}: {e})")
            continue
        if isinstance(m, dict) and m.get("format") != CHECKPOINT_FORMAT:
            legacy.append(p)
            continue
        t = m.get("timesteps") if isinstance(m, dict) else None
        if isinstance(t, int) and not isinstance(t, bool) and t not in cands:
            cands[t] = (m, p)
        elif not isinstance(t, int):
            notes.append(f"{p}: no valid 'timesteps'")
    data_files = [f for f in names if CKPT_FILE_RE.match(f)]
    if not cands:
        if legacy or any(f.endswith(".pkl") for f in data_files):
            raise ValueError(
                f"{legacy[0] if legacy else d}: a checkpoint written by an older mas-rukf (pickled "
                "state, no checksums). It is not loaded, because unpickling a file can run code; "
                "start the run over with --restart (deletes its checkpoints)"
            )
        steps = {int(m.group(1)) for f in data_files if (m := CKPT_FILE_RE.match(f))}
        no_state = not any(f.startswith("state_") for f in data_files)
        if not notes and len(steps) == 1 and no_state and not os.path.exists(latest):
            # state_<t> is written last, the manifest after it: files of one timestep without a
            # state file are the first checkpoint, interrupted before it was complete; they hold
            # nothing a run could resume from
            return None, [
                f"{d}: {sorted(data_files)} are an interrupted first checkpoint (no state file, no "
                "manifest); starting the run over"
            ]
        if data_files or notes:
            raise ValueError(
                f"{d}: holds checkpoint files {sorted(data_files)[:4]} but no complete checkpoint "
                f"({'; '.join(notes) or 'no manifest'}). Not starting over: that would discard them; "
                "use --restart to start the run over"
            )
        return None, []
    if not os.path.exists(latest):
        notes.append(f"{latest} is missing")
    bad: list[str] = []
    for t in sorted(cands, reverse=True):
        m, src = cands[t]
        why = _verify(d, m, src)
        if why is None:
            if bad or notes:
                newest = max(cands)
                lost = f" ({newest - t} timesteps are redone)" if newest > t else ""
                notes = [*notes, *bad]
                notes.append(f"resuming from the checkpoint at timestep {t} ({src}){lost}")
            return m, notes
        bad.append(f"checkpoint at timestep {t}: {why}")
    raise ValueError(
        f"{d}: no intact checkpoint ({'; '.join(notes + bad)}). Not starting over: that would "
        "discard them; use --restart to start the run over"
    )


def latest_checkpoint(run_dir: str) -> dict[str, Any] | None:
    """The newest verified checkpoint's manifest (``timesteps``, ``files``, ``sha256``) or ``None``."""
    return find_checkpoint(run_dir)[0]


def _checkpoint_files(run_dir: str) -> list[str]:
    d = os.path.join(run_dir, "checkpoints")
    if not os.path.isdir(d):
        return []
    return [
        f for f in os.listdir(d) if CKPT_FILE_RE.match(f) or MANIFEST_FILE_RE.match(f) or f == "latest.json"
    ]


def state_classes() -> list[type]:
    """The classes a training env's state file may hold (everything else is refused on load)."""
    import gymnasium.spaces as gs
    from gymnasium.envs.registration import EnvSpec
    from gymnasium.vector import AutoresetMode
    from gymnasium.wrappers.common import OrderEnforcing, PassiveEnvChecker
    from stable_baselines3.common.vec_env import DummyVecEnv

    import mas_rukf_env.config as C
    from mas_rukf_env.core.drawahead import DrawAhead
    from mas_rukf_env.core.rng import NoiseStreams
    from mas_rukf_env.core.sim import PeriodOutput, SimState
    from mas_rukf_env.envs.base import TuningCore
    from mas_rukf_env.envs.gym_env import CovarianceTuningEnv
    from mas_rukf_env.envs.render import Renderer
    from mas_rukf_env.envs.sb3 import SB3ParameterSharingVecEnv
    from mas_rukf_env.envs.spec import TuningSpec
    from mas_rukf_env.envs.vector import CovarianceTuningVectorEnv

    configs = [c for _, c in inspect.getmembers(C, inspect.isclass) if c.__module__ == C.__name__]
    return [
        *configs,
        TuningCore,
        TuningSpec,
        SimState,
        PeriodOutput,
        NoiseStreams,
        DrawAhead,
        Renderer,
        CovarianceTuningVectorEnv,
        SB3ParameterSharingVecEnv,
        CovarianceTuningEnv,
        gs.Box,
        gs.Discrete,
        gs.MultiDiscrete,
        EnvSpec,
        AutoresetMode,
        OrderEnforcing,
        PassiveEnvChecker,
        DummyVecEnv,
    ]


def _norm_classes() -> list[type]:
    import gymnasium.spaces as gs
    from stable_baselines3.common.running_mean_std import RunningMeanStd

    return [RunningMeanStd, gs.Box, gs.Discrete, gs.MultiDiscrete]


def save_vecnormalize(path: str, norm: Any) -> None:
    """``VecNormalize`` statistics (what SB3 pickles, less the env) as a state file."""
    save_state(path, norm.__getstate__(), _norm_classes(), "vecnormalize")


def load_vecnormalize(path: str) -> Any:
    """A ``VecNormalize`` without an env (``set_venv`` attaches one) from :func:`save_vecnormalize`."""
    from stable_baselines3.common.running_mean_std import RunningMeanStd
    from stable_baselines3.common.vec_env import VecNormalize

    if path.endswith(".pkl"):
        raise ValueError(
            f"{path}: a pickled VecNormalize of an older mas-rukf; not loaded, because unpickling "
            "a file can run code (retrain the run, or evaluate it with the version that wrote it)"
        )
    st = load_state(path, _norm_classes(), "vecnormalize")
    need = {"obs_rms": RunningMeanStd, "ret_rms": RunningMeanStd}
    if not isinstance(st, dict) or any(not isinstance(st.get(k), c) for k, c in need.items()):
        raise ValueError(f"{path}: not VecNormalize statistics (needs obs_rms and ret_rms)")
    for k in ("clip_obs", "clip_reward", "gamma", "epsilon"):
        if not is_number(st.get(k)):
            raise ValueError(f"{path}: VecNormalize {k}={st.get(k)!r} must be a finite number")
    for k in ("norm_obs", "norm_reward", "training"):
        if not isinstance(st.get(k), bool):
            raise ValueError(f"{path}: VecNormalize {k}={st.get(k)!r} must be a bool")
    for rms in (st["obs_rms"], st["ret_rms"]):
        mean, var = rms.mean, rms.var
        if not all(isinstance(a, np.ndarray | np.floating | float) for a in (mean, var)) or (
            np.shape(mean) != np.shape(var)
        ):
            raise ValueError(f"{path}: VecNormalize running statistics must be matching arrays")
        if not (np.isfinite(mean).all() and np.isfinite(var).all() and (np.asarray(var) >= 0).all()):
            raise ValueError(f"{path}: VecNormalize running statistics must be finite, with variances >= 0")
    norm = VecNormalize.__new__(VecNormalize)
    norm.__setstate__(st)  # what VecNormalize.load does after unpickling
    return norm


_SB3_EXTRA = (
    "_last_obs",
    "_last_episode_starts",
    "_last_original_obs",
    "ep_info_buffer",
    "ep_success_buffer",
)


def _sb3_extra(model: Any) -> dict[str, Any]:
    """What SB3 keeps between rollouts outside the weights (restored on resume); for
    RecurrentPPO also the LSTM states of the last step (``lstm``: actor and critic (h, c), each
    ``(layers, n_envs, hidden)``, as numpy arrays)."""
    out = {k: getattr(model, k, None) for k in _SB3_EXTRA}
    lstm = getattr(model, "_last_lstm_states", None)
    if lstm is not None:
        out["lstm"] = {
            "pi": [t.detach().cpu().numpy().copy() for t in lstm.pi],
            "vf": [t.detach().cpu().numpy().copy() for t in lstm.vf],
        }
    return out


def restore_sb3_extra(model: Any, extra: dict[str, Any]) -> None:
    from collections import deque

    for k in _SB3_EXTRA:
        v = extra.get(k)
        if k in ("ep_info_buffer", "ep_success_buffer") and v is not None:
            v = deque(v, maxlen=model._stats_window_size)
        setattr(model, k, v)
    have = getattr(model, "_last_lstm_states", None)
    if have is None:
        return
    lstm = extra.get("lstm")
    if not isinstance(lstm, dict) or set(lstm) != {"pi", "vf"}:
        raise ValueError("the checkpoint of a recurrent model holds no LSTM states")
    import torch
    from sb3_contrib.common.recurrent.type_aliases import RNNStates

    def tensors(name: str, cur: tuple[Any, ...]) -> tuple[Any, ...]:
        arrs = lstm[name]
        if not isinstance(arrs, list) or len(arrs) != len(cur):
            raise ValueError(f"the checkpoint's LSTM states {name!r} are not (h, c)")
        out = []
        for a, c in zip(arrs, cur):
            if not isinstance(a, np.ndarray) or a.shape != tuple(c.shape):
                raise ValueError(
                    f"the checkpoint's LSTM state {name!r} has shape {getattr(a, 'shape', a)}, "
                    f"the model's {tuple(c.shape)}"
                )
            out.append(torch.as_tensor(a, dtype=c.dtype, device=c.device))
        return tuple(out)

    model._last_lstm_states = RNNStates(tensors("pi", have.pi), tensors("vf", have.vf))


def save_replay_buffer(path: str, buffer: Any) -> None:
    """An SB3 ``ReplayBuffer``'s arrays and position (not its spaces or device) as a state file."""
    st = {k: v for k, v in vars(buffer).items() if k not in ("observation_space", "action_space", "device")}
    save_state(path, st, (), "replay-buffer")


def load_replay_buffer(path: str, buffer: Any) -> None:
    """Fill ``buffer`` (made by SB3 for this run) from :func:`save_replay_buffer`; every array
    must have the shape and dtype SB3 allocated."""
    st = load_state(path, (), "replay-buffer")
    if not isinstance(st, dict):
        raise ValueError(f"{path}: not a replay buffer")
    mine = {k: v for k, v in vars(buffer).items() if k not in ("observation_space", "action_space", "device")}
    if set(st) != set(mine):
        raise ValueError(f"{path}: replay buffer fields {sorted(st)} differ from SB3's {sorted(mine)}")
    for k, v in st.items():
        cur = mine[k]
        if isinstance(cur, np.ndarray):
            if not isinstance(v, np.ndarray) or v.shape != cur.shape or v.dtype != cur.dtype:
                raise ValueError(
                    f"{path}: replay buffer {k} is {getattr(v, 'shape', v)!r}, expected {cur.shape} {cur.dtype}"
                )
        elif type(v) is not type(cur) and not (cur is None or v is None):
            raise ValueError(f"{path}: replay buffer {k}={v!r} has the wrong type")
    if not 0 <= st["pos"] <= buffer.buffer_size:
        raise ValueError(f"{path}: replay buffer pos={st['pos']!r} outside [0, {buffer.buffer_size}]")
    for k, v in st.items():
        setattr(buffer, k, v)


def _rng_state(model: Any) -> dict[str, Any]:
    import torch

    return {
        "numpy": np.random.get_state(),  # noqa: NPY002  (SB3 draws from the legacy global state)
        "random": random.getstate(),
        "torch": torch.get_rng_state().numpy().copy(),
        "action_space": copy.deepcopy(model.action_space.np_random.bit_generator.state),
    }


def restore_rng(model: Any, st: dict[str, Any]) -> None:
    import torch

    np.random.set_state(st["numpy"])  # noqa: NPY002
    random.setstate(st["random"])
    torch.set_rng_state(torch.from_numpy(np.array(st["torch"], dtype=np.uint8)))
    model.action_space.np_random.bit_generator.state = st["action_space"]


def save_sb3_checkpoint(run: Run, model: Any, chain: EnvChainState) -> None:
    t = int(model.num_timesteps)
    state = {
        "timesteps": t,
        "rng": _rng_state(model),
        "eval": run.eval_state(),
        "timer": {"env_s": chain.timer.env_s, "calls": chain.timer.calls},
        "sb3": _sb3_extra(model),
        **chain.state(),
    }
    writers: dict[str, tuple[str, Callable[[str], None]]] = {"model": (f"model_{t}.zip", model.save)}
    if chain.norm is not None:
        norm = chain.norm
        writers["vecnormalize"] = (f"vecnormalize_{t}.npz", lambda p: save_vecnormalize(p, norm))
    if hasattr(model, "replay_buffer") and model.replay_buffer is not None:
        rb = model.replay_buffer
        writers["replay_buffer"] = (f"replay_buffer_{t}.npz", lambda p: save_replay_buffer(p, rb))
    writers["state"] = (f"state_{t}.npz", lambda p: save_state(p, state, state_classes(), "sb3-checkpoint"))
    run.save_checkpoint(t, writers)


def load_sb3_state(path: str, args: TrainArgs, cfg: Any) -> dict[str, Any]:
    """A checkpoint's state file, checked against the run (its env is the run's scenario)."""
    st = load_state(path, state_classes(), "sb3-checkpoint")
    keys = {"timesteps", "rng", "eval", "timer", "sb3", "env", "monitor", "norm_returns"}
    if not isinstance(st, dict) or set(st) != keys:
        raise ValueError(f"{path}: a checkpoint state needs the keys {sorted(keys)}")
    env = st["env"]
    from stable_baselines3.common.vec_env import DummyVecEnv

    from mas_rukf_env.envs.sb3 import SB3ParameterSharingVecEnv

    want = DummyVecEnv if args.sharing == "centralised" else SB3ParameterSharingVecEnv
    if not isinstance(env, want):
        raise ValueError(f"{path}: holds a {type(env).__name__}, the run trains on a {want.__name__}")
    e: Any = env
    env_cfg = e.envs[0].unwrapped.cfg if args.sharing == "centralised" else e.venv.cfg
    if env_cfg != cfg:
        raise ValueError(f"{path}: its environment's scenario differs from the run's config.json")
    n = args.num_envs if args.sharing == "centralised" else args.num_envs * cfg.n_agents
    if env.num_envs != n:
        raise ValueError(f"{path}: {env.num_envs} sub-envs, the run has {n}")
    return st
