"""The tabular-Q training loop of ``mas-rukf train --algo tabular-q``.

:func:`train_tabular` runs :class:`mas_rukf_env.agents.tabular_q.TabularQTuner` over whole training
episodes (its tables carry across episodes) through the same run-folder machinery as the SB3 loop
(:mod:`mas_rukf_env.train.learn.run_folder`): checkpoints, held-out evaluation, the monitor CSV and the stop flag.
It learns in whole episodes, so its progress bar counts to the timestep the last of them ends at
(:func:`planned_episodes`), and TensorBoard gets what the SB3 loop logs: ``eval/rmse`` (m),
``eval/survival`` and ``eval/return`` at each evaluation's timestep, and the run's
hyperparameters with those three as the HParams metrics.
"""

from __future__ import annotations

import copy
import math
import os
import sys
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from mas_rukf_env.atomic import load_state, save_state

from .run_folder import make_progress_bar, open_results_writer, writer_offset
from .sb3_loop import EVAL_METRICS
from .train_base import run_label, train_seed

if TYPE_CHECKING:
    from .run_folder import Run, StopFlag
    from .train_base import TrainArgs


def planned_episodes(total: int, per_episode: int) -> int:
    """The whole episodes of ``per_episode`` timesteps (decision periods x agents) that cover
    ``total`` timesteps asked. An episode that loses the plant ends early, and the run with it,
    by the periods it did not run."""
    return max(math.ceil(total / per_episode), 0)


def episode_note(args: TrainArgs, periods: int, agents: int, n_episodes: int) -> str | None:
    """The line that says why a run ends past ``--total-timesteps`` (None where it does not)."""
    planned = n_episodes * periods * agents
    if planned == args.total_timesteps:
        return None
    return (
        f"{run_label(args)}: {args.total_timesteps} timesteps asked; tabular Q learns in whole "
        f"episodes of {periods * agents} timesteps ({periods} decision periods x {agents} agents), "
        f"so the run ends after {n_episodes} episodes, at timestep {planned}"
    )


def tabular_hparams(args: TrainArgs, cfg: Any) -> dict[str, float | int | str | bool]:
    """The run's hyperparameters for TensorBoard's HParams tab: the options the tabular learner
    uses and its learning rate, discount and exploration (from the scenario's tuning config,
    which :class:`~mas_rukf_env.agents.tabular_q.TabularQTuner` reads)."""
    return {
        "algo": args.algo,
        "scenario": args.scenario,
        "sharing": args.sharing,
        "reward_mode": args.reward_mode,
        "seed": args.seed,
        "total_timesteps": args.total_timesteps,
        "overrides": " ".join(args.overrides),
        "alpha": float(cfg.tuning.alpha),
        "gamma": float(cfg.tuning.gamma),
        "epsilon": float(cfg.tuning.epsilon),
    }


# ---------------------------------------------------------------------------------------------
# tabular Q over training episodes


def train_tabular(run: Run, ckpt: dict[str, Any] | None, stop: StopFlag) -> dict[str, Any]:
    from mas_rukf_env.agents.tabular_q import TabularQTuner, load_q_tables, save_q_tables
    from stable_baselines3.common.logger import HParam, configure

    from mas_rukf_env.envs.parallel import MasRukfParallelEnv

    args = run.args
    cfg = run.cfg_train
    env = MasRukfParallelEnv(scenario=cfg, action_mode="move", reward_mode=args.reward_mode)
    A = cfg.n_agents
    periods = env.core.episode_length
    per_episode = periods * A
    n_episodes = planned_episodes(args.total_timesteps, per_episode)
    tuner = TabularQTuner(shared=args.sharing == "shared", seed=args.seed)
    episode, timesteps, env_s = 0, 0, 0.0
    state: dict[str, Any] | None = None
    if ckpt is not None:
        p = os.path.join(run.ckpt_dir, ckpt["files"]["state"])
        state = load_state(p, (), "tabular-checkpoint")
        keys = {"episode", "timesteps", "env_s", "rng", "eval", "monitor_offset"}
        if not isinstance(state, dict) or set(state) != keys:
            raise ValueError(f"{p}: a tabular checkpoint state needs the keys {sorted(keys)}")
        load_q_tables(os.path.join(run.ckpt_dir, ckpt["files"]["q_tables"]), tuner)
        try:
            tuner.rng.bit_generator.state = state["rng"]
        except (TypeError, ValueError, KeyError) as e:
            raise ValueError(f"{p}: bad generator state ({e})") from None
        episode, timesteps, env_s = state["episode"], state["timesteps"], state["env_s"]
        run.restore_eval_state(state["eval"])
        run.last_ckpt = timesteps
    writer = open_results_writer(
        run.monitor_path, None if state is None else state["monitor_offset"], "tabular-q"
    )
    logger = configure(run.tb_dir, ["tensorboard"]) if run.tb_dir else None
    if logger is not None:
        logger.record("hparams", HParam(tabular_hparams(args, cfg), dict(EVAL_METRICS)))
    env_s0 = env_s

    def record_eval(r: dict[str, float]) -> None:
        if logger is not None:
            logger.record("eval/rmse", r["rmse"])
            logger.record("eval/survival", r["survival"])
            logger.record("eval/return", r["return"])

    def make_eval_tuner() -> Any:
        t = TabularQTuner(shared=tuner.shared, learn=True, seed=args.seed)
        t.tables = None if tuner.tables is None else tuner.tables.copy()
        return t

    def checkpoint() -> None:
        assert tuner.tables is not None
        st = {
            "episode": episode,
            "timesteps": timesteps,
            "env_s": env_s,
            "rng": copy.deepcopy(tuner.rng.bit_generator.state),
            "eval": run.eval_state(),
            "monitor_offset": writer_offset(writer),
        }
        run.save_checkpoint(
            timesteps,
            {
                "q_tables": (f"q_tables_{timesteps}.npz", lambda p: save_q_tables(p, tuner)),
                "state": (f"state_{timesteps}.npz", lambda p: save_state(p, st, (), "tabular-checkpoint")),
            },
        )

    note = episode_note(args, periods, A, n_episodes) if episode < n_episodes else None
    if note:
        print(note, file=sys.stderr)
    # to the end of the last episode: past episodes as they ran, the rest in full
    bar = make_progress_bar(
        timesteps + (n_episodes - episode) * per_episode, timesteps, run_label(args), args.progress_bar
    )
    t_start = time.perf_counter()
    t_mon = time.time()
    stopped = False
    while episode < n_episodes:
        if stop.asked:
            if timesteps > run.last_ckpt:
                checkpoint()
            stopped = True
            break
        t0 = time.perf_counter()
        obs, infos = env.reset(seed=train_seed(args.seed) + episode)
        env_s += time.perf_counter() - t0
        tuner.reset(env)
        ret = np.zeros(A)
        n = 0
        while env.agents:
            acts = tuner.act(obs, infos)
            t0 = time.perf_counter()
            obs, rew, _, _, infos = env.step(acts)
            env_s += time.perf_counter() - t0
            ret += [rew[a] for a in env.possible_agents]
            n += 1
        tuner.finish(infos)  # the Q update of the last period (its infos come after the last act)
        episode += 1
        timesteps += n * A
        bar.total -= per_episode - n * A  # an episode that lost the plant ended early
        for a in range(A):
            writer.write_row({"r": round(float(ret[a]), 6), "l": n, "t": round(time.time() - t_mon, 6)})
        if logger is not None:
            logger.record("rollout/ep_rew_mean", float(ret.mean()))
        if run.eval_due(timesteps):
            record_eval(run.evaluate(make_eval_tuner, timesteps))
            run.advance_eval(timesteps)
        if logger is not None:
            logger.dump(timesteps)
        if run.ckpt_due(timesteps) or episode == n_episodes:
            checkpoint()
        bar.update(timesteps - bar.n)
    bar.close()
    learn_s = time.perf_counter() - t_start
    if not stopped:
        if args.eval_episodes > 0 and (not run.evals["timesteps"] or run.evals["timesteps"][-1] < timesteps):
            record_eval(run.evaluate(make_eval_tuner, timesteps))
            if logger is not None:
                logger.dump(timesteps)
        if tuner.tables is not None:
            save_q_tables(os.path.join(run.dir, "final_q_tables.npz"), tuner, {"timesteps": timesteps})
            run.write_final(timesteps, {"q_tables": "final_q_tables.npz"})
    writer.close()
    if logger is not None:
        logger.close()
    timing = run.write_timing(
        {
            "wall_s": time.perf_counter() - run.session_start,
            "learn_s": learn_s,
            "env_s": env_s - env_s0,
            "eval_s": run.eval_s,
            "ckpt_s": run.ckpt_s,
            "timesteps": timesteps,
            "resumed_from": None if ckpt is None else ckpt["timesteps"],
        }
    )
    return {
        "run_dir": run.dir,
        "timesteps": timesteps,
        "timing": timing,
        "label": run_label(args),
        "stopped": stopped,
    }
