"""The SB3 training loop of ``mas-rukf train`` (PPO, A2C, DQN, SAC, sb3-contrib's RecurrentPPO).

The training env chain (base env, timer, ``VecMonitor``, optional ``VecNormalize``: :class:`EnvChain`),
the model and its hyperparameters (:func:`make_model`), loading an SB3 model zip without unpickling
(:func:`load_sb3_model`), the callbacks (progress bar, checkpoints, held-out evaluation, stop) and
:func:`train_sb3`, which creates or restores the model and learns for the remaining timesteps.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import sys
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from mas_rukf_env.atomic import atomic_save

from .checkpoints import (
    load_replay_buffer,
    load_sb3_state,
    load_vecnormalize,
    restore_rng,
    restore_sb3_extra,
    save_sb3_checkpoint,
    save_vecnormalize,
)
from .hyperparams import algo_cls
from .run_folder import StopRun, make_progress_bar, open_results_writer, writer_offset
from .train_base import ENV_ID, run_label, train_seed

if TYPE_CHECKING:
    from .run_folder import Run, StopFlag
    from .train_base import TrainArgs


# ---------------------------------------------------------------------------------------------
# 2. environments


def _env_timer_cls() -> type:
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class EnvTimer(VecEnvWrapper):
        """Accumulates the wall time spent inside the wrapped VecEnv (reset, step_async/wait)."""

        def __init__(self, venv: Any) -> None:
            super().__init__(venv)
            self.env_s = 0.0
            self.calls = 0

        def reset(self) -> Any:
            t0 = time.perf_counter()
            obs = self.venv.reset()
            self.env_s += time.perf_counter() - t0
            return obs

        def step_async(self, actions: np.ndarray) -> None:
            t0 = time.perf_counter()
            self.venv.step_async(actions)
            self.env_s += time.perf_counter() - t0

        def step_wait(self) -> Any:
            t0 = time.perf_counter()
            out = self.venv.step_wait()
            self.env_s += time.perf_counter() - t0
            self.calls += 1
            return out

    return EnvTimer


def make_base_env(args: TrainArgs, cfg: Any) -> Any:
    """The unwrapped training VecEnv: parameter sharing or the centralised view in DummyVecEnv."""
    if args.sharing == "centralised":
        import functools

        import gymnasium as gym
        from stable_baselines3.common.vec_env import DummyVecEnv

        import mas_rukf_env  # noqa: F401  (registers the env id)

        make = functools.partial(
            gym.make,
            ENV_ID,
            scenario=cfg,
            action_mode=args.action_mode,
            reward_mode=args.reward_mode,
            render_mode=None,
            obs_history=args.obs_history,
            max_memory_gb=1e9,  # checked for the whole run (_check_run_memory), with its limit
        )
        return DummyVecEnv([make for _ in range(args.num_envs)])
    from mas_rukf_env.envs.sb3 import make_sb3_env

    mode = str(args.action_mode)
    # the memory was checked for the whole run (_check_run_memory), with the run's limit
    return make_sb3_env(
        cfg,
        num_envs=args.num_envs,
        action_mode=mode,
        reward_mode=args.reward_mode,
        max_memory_gb=1e9,
        monitor=False,  # EnvChain adds its own VecMonitor
        obs_history=args.obs_history,
    )


class EnvChain:
    """base VecEnv -> EnvTimer -> VecMonitor -> (VecNormalize): built fresh or from a checkpoint.
    Writes nothing until :meth:`open_monitor`."""

    def __init__(self, args: TrainArgs, base: Any, state: dict[str, Any] | None, norm: Any = None) -> None:
        from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

        self.base = base
        self.timer = _env_timer_cls()(base)
        self.monitor = VecMonitor(self.timer)
        if state is not None:
            m = state["monitor"]
            self.monitor.episode_returns = m["returns"].copy()
            self.monitor.episode_lengths = m["lengths"].copy()
            self.monitor.episode_count = m["count"]
            self.monitor.t_start = m["t_start"]
        else:
            self.monitor.t_start = time.time()
        self.norm = None
        if norm is not None:
            norm.set_venv(self.monitor)
            norm.returns = state["norm_returns"].copy() if state is not None else norm.returns
            self.norm = norm
        elif state is None and (args.normalize or args.norm_reward):
            self.norm = VecNormalize(
                self.monitor, norm_obs=args.normalize, norm_reward=args.norm_reward, gamma=args.gamma
            )
        self.top = self.norm if self.norm is not None else self.monitor

    def open_monitor(self, path: str, append_at: int | None, label: str) -> None:
        self.monitor.results_writer = open_results_writer(path, append_at, label)

    def state(self) -> dict[str, Any]:
        mon = self.monitor
        return {
            "env": self.base,
            "monitor": {
                "returns": mon.episode_returns.copy(),
                "lengths": mon.episode_lengths.copy(),
                "count": mon.episode_count,
                "t_start": mon.t_start,
                "offset": writer_offset(mon.results_writer),
            },
            "norm_returns": None if self.norm is None else np.array(self.norm.returns, copy=True),
        }


# ---------------------------------------------------------------------------------------------
# 3. models


def _policy_name(algo: str) -> str:
    """The SB3 policy of an algorithm: an MLP, or for recurrent-ppo an LSTM before the MLP."""
    return "MlpLstmPolicy" if algo == "recurrent-ppo" else "MlpPolicy"


# the LSTM of recurrent-ppo (sb3-contrib's default is 256 units, about 4x slower on a CPU)
LSTM_HIDDEN_SIZE = 64


def _model_kwargs(args: TrainArgs, n: int) -> dict[str, Any]:
    """The SB3 constructor arguments (less policy, env) of ``args`` for ``n`` sub-envs."""
    kw: dict[str, Any] = {
        "seed": args.seed,
        "device": args.device,
        "verbose": args.verbose,
        "gamma": args.gamma,
        "learning_rate": args.learning_rate,
        "policy_kwargs": {"net_arch": list(args.net_arch)},
    }
    if args.algo == "recurrent-ppo":
        kw["policy_kwargs"]["lstm_hidden_size"] = LSTM_HIDDEN_SIZE
    if args.algo in ("ppo", "recurrent-ppo"):
        assert args.n_steps is not None and args.batch_size is not None
        kw.update(
            n_steps=args.n_steps,
            batch_size=max(2, min(args.batch_size, args.n_steps * n)),
            n_epochs=args.n_epochs,
            ent_coef=args.ent_coef,
        )
    elif args.algo == "a2c":
        kw.update(n_steps=args.n_steps, ent_coef=args.ent_coef)
    else:  # dqn, sac: off-policy, one replay buffer
        kw.update(
            buffer_size=args.buffer_size,
            learning_starts=args.learning_starts,
            batch_size=args.batch_size,
            train_freq=1,
            gradient_steps=max(1, n // 12),
        )
        if args.algo == "dqn":
            kw.update(target_update_interval=2000, exploration_fraction=0.2, exploration_final_eps=0.05)
    if args.hyperparams:
        hp = json.loads(args.hyperparams)
        if isinstance(hp.get("train_freq"), list):
            hp["train_freq"] = tuple(hp["train_freq"])
        kw.update(hp)
    return kw


def make_model(args: TrainArgs, env: Any, tb_dir: str | None) -> Any:
    """The SB3 model; an error of SB3 about the arguments becomes a ``ValueError`` naming them."""
    kw = _model_kwargs(args, env.num_envs)
    try:
        return algo_cls(args.algo)(policy=_policy_name(args.algo), env=env, tensorboard_log=tb_dir, **kw)
    except (AssertionError, TypeError, ValueError, RuntimeError) as e:
        msg = str(e) or type(e).__name__
        raise ValueError(
            f"SB3 {args.algo.upper()} rejected the arguments (hyperparams={args.hyperparams or '{}'}, "
            f"n_steps={args.n_steps}, batch_size={args.batch_size}, net_arch={list(args.net_arch)}): {msg}"
        ) from None


# entries of SB3's model data that SB3 cloudpickles and mas-rukf rebuilds instead of unpickling:
# the spaces, classes and schedules come from the run's own arguments (SB3's _setup_model
# rebuilds the schedules), the last observation and episode buffers from the checkpoint state
_SB3_REBUILT = {
    "observation_space",
    "action_space",
    "policy_class",
    "policy_kwargs",
    "lr_schedule",
    "clip_range",
    "clip_range_vf",
    "train_freq",
    "exploration_schedule",
    "rollout_buffer_class",
    "replay_buffer_class",
    "rollout_buffer_kwargs",
    "replay_buffer_kwargs",
    "action_noise",
    "_last_obs",
    "_last_episode_starts",
    "_last_original_obs",
    "ep_info_buffer",
    "ep_success_buffer",
}


def load_sb3_model(path: str, args: TrainArgs, env: Any, device: str = "cpu") -> Any:
    """An SB3 model zip, loaded the way SB3 offers for untrusted entries: every cloudpickled
    entry of its ``data`` is passed as ``custom_objects`` (rebuilt from ``args`` and ``env``, see
    :data:`_SB3_REBUILT`), so nothing is unpickled; the tensors are read by
    ``torch.load(weights_only=True)``. An entry this code cannot rebuild, or a data key the
    algorithm does not have, refuses the file."""
    import zipfile

    cls = algo_cls(args.algo)
    try:
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data"))
    except FileNotFoundError:
        raise ValueError(f"{path}: no such model file") from None
    except (zipfile.BadZipFile, KeyError, ValueError, OSError) as e:
        raise ValueError(f"{path}: not an SB3 model zip ({type(e).__name__}: {e})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: SB3 model data is not a JSON object")
    pickled = sorted(k for k, v in data.items() if isinstance(v, dict) and ":serialized:" in v)
    unknown = [k for k in pickled if k not in _SB3_REBUILT]
    if unknown:
        raise ValueError(
            f"{path}: SB3 model data holds pickled entries {unknown} that mas-rukf cannot rebuild; "
            "not loaded (unpickling them could run code)"
        )
    skel = cls(
        policy=_policy_name(args.algo), env=env, _init_setup_model=False, **_model_kwargs(args, env.num_envs)
    )
    # SB3 never saves these (the env, the policy object, buffers, logger): a file that sets them is crafted
    excluded = set(skel._excluded_save_params())
    strange = [k for k in data if k in excluded or k.startswith("__")]
    if strange:
        raise ValueError(f"{path}: SB3 model data sets {strange[:5]}, which SB3 never saves; not loaded")
    custom = {k: getattr(skel, k, None) for k in pickled}
    try:
        model = cls.load(path, env=env, device=device, force_reset=False, custom_objects=custom)
    except Exception as e:  # a damaged zip member, mismatching tensors, ...
        raise ValueError(f"{path}: SB3 could not load the model ({type(e).__name__}: {e})") from None
    return model


def planned_timesteps(model: Any, total: int) -> tuple[int, int | None]:
    """The timestep at which SB3's ``learn`` ends when asked for ``total`` (from the model's
    ``num_timesteps``), and the chunk it learns in (None where it cannot be known in advance).

    SB3 stops only between chunks: on-policy algorithms (PPO, A2C, RecurrentPPO) collect whole
    rollouts of ``n_steps * n_envs`` timesteps, off-policy ones (DQN, SAC) ``train_freq`` steps of
    every sub-env. Every count is in the same unit as ``--total-timesteps``: sub-env steps
    (agent-decisions with parameter sharing, whole-system decisions with ``centralised``)."""
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
    from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
    from stable_baselines3.common.type_aliases import TrainFreq, TrainFrequencyUnit

    start = int(model.num_timesteps)
    freq = getattr(model, "train_freq", None)  # a TrainFreq once the model is set up
    if isinstance(model, OnPolicyAlgorithm):
        chunk = int(model.n_steps) * int(model.n_envs)
    elif (
        isinstance(model, OffPolicyAlgorithm)
        and isinstance(freq, TrainFreq)
        and freq.unit == TrainFrequencyUnit.STEP
    ):
        chunk = int(freq.frequency) * int(model.n_envs)
    else:  # train_freq in episodes: the chunk depends on the episode ends
        return total, None
    if total <= start:
        return start, chunk
    return start + -(-(total - start) // chunk) * chunk, chunk


def chunk_note(args: TrainArgs, model: Any, planned: int, chunk: int | None) -> str | None:
    """The line that says why a run ends past ``--total-timesteps`` (None where it does not)."""
    if chunk is None or planned <= args.total_timesteps:
        return None
    how = (
        f"whole rollouts of {chunk} timesteps (n_steps {model.n_steps} x {model.n_envs} sub-envs)"
        if hasattr(model, "n_steps")
        else f"steps of all {model.n_envs} sub-envs ({chunk} timesteps each)"
    )
    return (
        f"{run_label(args)}: {args.total_timesteps} timesteps asked; {args.algo.upper()} learns in "
        f"{how}, so the run ends at timestep {planned}"
    )


# the TensorBoard HParams metrics: the held-out evaluation's means (logged under these tags)
EVAL_METRICS = {"eval/rmse": 0.0, "eval/survival": 0.0, "eval/return": 0.0}


def hparams_of(args: TrainArgs, model: Any) -> dict[str, float | int | str | bool]:
    """The run's hyperparameters for TensorBoard's HParams tab: the learning options of ``args``,
    with the model's resolved value where the argument was None (the algorithm's default)."""
    session = {
        "runs_dir", "run_name", "resume", "restart", "progress_bar", "torch_threads", "device",
        "verbose", "max_env_memory_gb", "tensorboard", "eval_freq", "eval_episodes",
        "checkpoint_freq", "keep_checkpoints",
    }  # fmt: skip
    out: dict[str, float | int | str | bool] = {}
    for f in dataclasses.fields(args):
        if f.name in session:
            continue
        v = getattr(args, f.name)
        if v is None:
            v = getattr(model, f.name, None)
        if f.name == "learning_rate" and not isinstance(v, int | float):
            v = model.lr_schedule(1.0)  # a schedule: its starting value
        if v is None:  # not an option of this algorithm (learning_starts of PPO, say)
            continue
        out[f.name] = v if isinstance(v, bool | int | float | str) else str(v)
    return out


def _callbacks(run: Run, chain: EnvChain, total: int, stop: StopFlag) -> Any:
    from mas_rukf_env.agents.sb3_policy import SB3PolicyTuner
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList
    from stable_baselines3.common.logger import HParam

    args = run.args

    class ProgressBar(BaseCallback):
        """tqdm over timesteps (SB3's own bar needs ``rich``), to the timestep the run ends at
        (:func:`planned_timesteps`), so that it ends at 100% with an ETA on the way."""

        def _on_training_start(self) -> None:
            self.bar = make_progress_bar(total, self.model.num_timesteps, run_label(args), args.progress_bar)

        def _advance(self) -> None:
            t = int(self.model.num_timesteps)
            if t > self.bar.total:  # a chunk that could not be known in advance
                self.bar.total = t
            self.bar.update(t - self.bar.n)

        def _on_step(self) -> bool:
            self._advance()
            return True

        def _on_training_end(self) -> None:
            self._advance()
            self.bar.close()

    class Checkpoint(BaseCallback):
        """Atomic checkpoints at the start of a rollout (right after the previous update); a
        stop that was asked for ends the run there, after a checkpoint."""

        def _on_rollout_start(self) -> None:
            t = self.model.num_timesteps
            if run.ckpt_due(t) or (stop.asked and t > run.last_ckpt):
                save_sb3_checkpoint(run, self.model, chain)
            if stop.asked:
                raise StopRun

        def _on_step(self) -> bool:
            return True

    class HeldOutEval(BaseCallback):
        """Deterministic episodes of the test split every ``eval_freq`` timesteps and at the
        end; their means go to TensorBoard (``eval/rmse`` in m, ``eval/survival``,
        ``eval/return``) beside ``evaluations.npz`` and ``evaluations.csv``, and the run's
        hyperparameters to TensorBoard's HParams tab with those three as its metrics."""

        def make_tuner(self) -> Any:
            return SB3PolicyTuner(
                self.model,
                True,
                "centralised" if args.sharing == "centralised" else "shared",
                args.action_mode,
                chain.norm if args.normalize else None,
                args.obs_history,
            )

        def _record(self, r: dict[str, float]) -> None:
            self.logger.record("eval/rmse", r["rmse"])
            self.logger.record("eval/return", r["return"])
            self.logger.record("eval/survival", r["survival"])

        def _on_training_start(self) -> None:
            hp = HParam(hparams_of(args, self.model), dict(EVAL_METRICS))
            self.logger.record("hparams", hp, exclude=("stdout", "log", "json", "csv"))

        def _on_step(self) -> bool:
            t = self.model.num_timesteps
            if run.eval_due(t):
                r = run.evaluate(self.make_tuner, t)
                run.advance_eval(t)
                self._record(r)
                self.logger.dump(t)  # at its own timestep (SB3 dumps only between rollouts)
            return True

        def _on_training_end(self) -> None:
            t = self.model.num_timesteps
            if args.eval_episodes > 0 and (not run.evals["timesteps"] or run.evals["timesteps"][-1] < t):
                self._record(run.evaluate(self.make_tuner, t))
            self.logger.dump(t)  # SB3 dumps before its last update: the final scalars go out here

    return CallbackList([ProgressBar(), Checkpoint(), HeldOutEval()])


def train_sb3(run: Run, ckpt: dict[str, Any] | None, prepared: Any, stop: StopFlag) -> dict[str, Any]:
    args = run.args
    if ckpt is None:
        chain, model = prepared
        chain.open_monitor(run.monitor_path, None, run_label(args))
        model.tensorboard_log = run.tb_dir
        # training episodes get their own seeds (SB3 seeded the env with the model seed)
        chain.top.seed(train_seed(args.seed))
    else:
        files = ckpt["files"]
        state = load_sb3_state(os.path.join(run.ckpt_dir, files["state"]), args, run.cfg_train)
        norm = None
        if "vecnormalize" in files:
            norm = load_vecnormalize(os.path.join(run.ckpt_dir, files["vecnormalize"]))
        # the model loads onto a fresh env of the same spaces; load() re-seeds the env and every
        # generator, so the checkpoint's env and generator states are put in afterwards
        chain = EnvChain(args, make_base_env(args, run.cfg_train), state, norm)
        model = load_sb3_model(os.path.join(run.ckpt_dir, files["model"]), args, chain.top, args.device)
        if model.num_timesteps != state["timesteps"]:
            raise ValueError(
                f"{files['model']}: the model is at timestep {model.num_timesteps}, its checkpoint at "
                f"{state['timesteps']}"
            )
        model.tensorboard_log = run.tb_dir
        if "replay_buffer" in files:
            load_replay_buffer(os.path.join(run.ckpt_dir, files["replay_buffer"]), model.replay_buffer)
        chain.base = state["env"]
        chain.timer.venv = chain.base
        chain.timer.env_s = state["timer"]["env_s"]
        chain.timer.calls = state["timer"]["calls"]
        restore_sb3_extra(model, state["sb3"])
        restore_rng(model, state["rng"])
        chain.open_monitor(run.monitor_path, state["monitor"]["offset"], run_label(args))
        run.restore_eval_state(state["eval"])
        run.last_ckpt = state["timesteps"]
    env_s0 = chain.timer.env_s
    remaining = args.total_timesteps - int(model.num_timesteps)
    t0 = time.perf_counter()
    stopped = False
    if remaining > 0:
        planned, chunk = planned_timesteps(model, args.total_timesteps)
        note = chunk_note(args, model, planned, chunk)
        if note:
            print(note, file=sys.stderr)
        try:
            model.learn(
                total_timesteps=remaining,
                callback=_callbacks(run, chain, planned, stop),
                reset_num_timesteps=ckpt is None,
                tb_log_name=args.algo,
                progress_bar=False,
            )
        except StopRun:
            stopped = True
    learn_s = time.perf_counter() - t0
    if not stopped:
        # 5. final model
        final = {"model": "final_model.zip"}
        atomic_save(os.path.join(run.dir, "final_model.zip"), model.save)
        if chain.norm is not None:
            norm = chain.norm
            atomic_save(os.path.join(run.dir, "final_vecnormalize.npz"), lambda p: save_vecnormalize(p, norm))
            final["vecnormalize"] = "final_vecnormalize.npz"
        if run.last_ckpt < model.num_timesteps:
            save_sb3_checkpoint(run, model, chain)
        run.write_final(int(model.num_timesteps), final)
    assert chain.monitor.results_writer is not None
    chain.monitor.results_writer.close()
    timing = run.write_timing(
        {
            "wall_s": time.perf_counter() - run.session_start,
            "learn_s": learn_s,
            "env_s": chain.timer.env_s - env_s0,
            "eval_s": run.eval_s,
            "ckpt_s": run.ckpt_s,
            "timesteps": int(model.num_timesteps),
            "resumed_from": None if ckpt is None else ckpt["timesteps"],
            **({"stopped_by": signal.Signals(stop.signum).name} if stopped and stop.signum else {}),
        }
    )
    chain.top.close()
    return {
        "run_dir": run.dir,
        "timesteps": int(model.num_timesteps),
        "timing": timing,
        "label": run_label(args),
        "stopped": stopped,
    }
