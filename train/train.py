"""``mas-rukf train``: deep-RL (SB3 PPO, A2C, DQN, SAC) and tabular-Q covariance tuners.

Reads top to bottom:

1. resolve the arguments (per-algorithm defaults), create the run folder
   ``runs/{scenario}__{algo}__{seed}__{YYYYmmdd-HHMMSS}`` and write ``config.json`` (the
   arguments and the resolved training scenario);
2. build the training environment on the randomised *training* distribution
   (``randomize=True, split="train"``): parameter sharing (``--sharing shared``,
   :func:`mas_rukf_env.envs.sb3.make_sb3_env`, every (scenario, agent) pair a sub-env) or the
   centralised Gymnasium view (``--sharing centralised``, SB3's ``DummyVecEnv``), wrapped in a
   timer (the env's share of the wall time), ``VecMonitor`` (``monitor/*.monitor.csv``) and
   optionally ``VecNormalize``;
3. create the model, or restore model, env, normaliser, replay buffer and every RNG from the
   last checkpoint (``--resume RUN_DIR``);
4. learn with callbacks: a tqdm progress bar, atomic checkpoints, held-out evaluation on the
   *test* split (``evaluations.npz``);
5. save the final model and ``timing.json``.

``--algo tabular-q`` runs :class:`mas_rukf_env.agents.tabular_q.TabularQTuner` over whole training episodes
(its tables carry across episodes) through the same run-folder machinery. ``--wiring safe`` (the
default) trains every learner under the safe RUKF wiring (:data:`SAFE_WIRING`, what the
``default/*`` presets use; for ``paper/*`` it becomes part of the run's scenario overrides).

Run folder::

    config.json               arguments + dataclasses.asdict(training scenario)
    tb/                       TensorBoard logs
    monitor/*.monitor.csv     episode returns and lengths (one row per agent with sharing)
    checkpoints/latest.json   the last complete checkpoint (written last, atomically)
    checkpoints/model_<t>.zip, vecnormalize_<t>.pkl, replay_buffer_<t>.pkl, state_<t>.pkl
                              (tabular-q: q_tables_<t>.npz, state_<t>.pkl)
    evaluations.npz           timesteps, results (returns), ep_lengths, rmse, survived
    final_model.zip, final_vecnormalize.pkl (tabular-q: final_q_tables.npz)
    timing.json               wall time, time inside the env, evaluation and checkpoint time

Seeds: training episodes use seeds ``TRAIN_SEED_BASE + 100000 * seed + k`` (the SB3 env's
scenario k, continued by each scenario's own seed sequence; tabular-q episode k); the held-out
evaluation during training uses ``EVAL_SEED_OFFSET + k``; ``mas-rukf evaluate`` uses its own
offset (20000). ``torch``, ``numpy`` and ``random`` are seeded by SB3 from ``--seed``.

Resuming (``--resume RUN_DIR``) continues from the last checkpoint in the same folder with
``reset_num_timesteps=False`` and the remaining timesteps. A checkpoint is taken at the start of
a rollout (after the previous update) and holds the model (with optimiser state and SB3's last
observation), the whole training env (pickled: every scenario's state and noise generators),
the ``VecNormalize`` statistics, the replay buffer, the ``VecMonitor`` episode accumulators,
the evaluation history and the states of the ``numpy``, ``random``, ``torch`` and action-space
generators. A resumed run therefore computes the same parameters as an uninterrupted one (tested
for every algorithm); what differs is listed in ``docs/evaluation.md``.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
import pickle
import random
import re
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, BinaryIO

import numpy as np

from mas_rukf_env.atomic import atomic_save, atomic_write

__all__ = [
    "ALGOS",
    "EVAL_SEED_OFFSET",
    "TRAIN_SEED_BASE",
    "TrainArgs",
    "TrainedRun",
    "atomic_save",
    "atomic_write",
    "effective_overrides",
    "latest_checkpoint",
    "load_run",
    "parse_overrides",
    "run_train",
]

ALGOS = ("ppo", "a2c", "dqn", "sac", "tabular-q")
SHARINGS = ("shared", "centralised", "per-agent")
ENV_ID = "mas_rukf_env/CovarianceTuning-v0"
TRAIN_SEED_BASE = 2**30
EVAL_SEED_OFFSET = 10_000
PENALTY_RMSE = 10.0  # m: the RMSE a diverged evaluation episode counts with


@dataclass(frozen=True)
class TrainArgs:
    algo: str = field(default="ppo", metadata={"help": "ppo | a2c | dqn | sac | tabular-q"})
    scenario: str = field(default="default/uncertain-dynamics", metadata={"help": "scenario preset"})
    action_mode: str | None = field(
        default=None,
        metadata={
            "help": "move | cell | continuous | joint-cell (centralised only); "
            "None: move (continuous for sac, joint-cell for centralised dqn)"
        },
    )
    sharing: str = field(
        default="shared",
        metadata={
            "help": "shared: one policy over every (scenario, agent) pair (make_sb3_env); centralised: "
            "one policy sets every agent's covariances (Gymnasium env in a DummyVecEnv); tabular-q: "
            "shared (one table for all agents) or per-agent"
        },
    )
    reward_mode: str = field(
        default="energy", metadata={"help": "energy (default) | nll | innovation | nis | error (privileged)"}
    )
    wiring: str = field(
        default="safe",
        metadata={
            "help": "safe: the safe RUKF wiring (tuning mode safe, log-ratio reward, random-move probe; "
            "what default/* presets use) for every learner; scenario: the preset's own wiring"
        },
    )
    total_timesteps: int = field(
        default=300_000,
        metadata={
            "help": "training budget in SB3 timesteps: agent-decisions with shared/per-agent, "
            "whole-system decisions with centralised"
        },
    )
    seed: int = field(
        default=0, metadata={"help": "seed of the model, the learner and the training episodes"}
    )
    num_envs: int = field(
        default=4, metadata={"help": "scenario copies stepped together (shared: num_envs * A sub-envs)"}
    )
    overrides: tuple[str, ...] = field(
        default=(),
        metadata={
            "help": "scenario overrides key=value (get_scenario keys, JSON values): plant__horizon=2.0"
        },
    )
    normalize: bool = field(default=True, metadata={"help": "VecNormalize the observations"})
    norm_reward: bool = field(default=False, metadata={"help": "VecNormalize the rewards too"})
    learning_rate: float | None = field(default=None, metadata={"help": "None: the algorithm's default"})
    gamma: float = field(default=0.9, metadata={"help": "discount factor (the tabular learner's is 0.9)"})
    n_steps: int | None = field(
        default=None, metadata={"help": "ppo/a2c rollout steps per sub-env (None: 256 ppo, 8 a2c)"}
    )
    batch_size: int | None = field(
        default=None, metadata={"help": "minibatch size (None: 512 ppo, 256 dqn/sac)"}
    )
    n_epochs: int | None = field(default=None, metadata={"help": "ppo epochs per update (None: 10)"})
    ent_coef: float | None = field(default=None, metadata={"help": "ppo/a2c entropy bonus (None: 0.0)"})
    net_arch: tuple[int, ...] = field(default=(64, 64), metadata={"help": "hidden layer sizes"})
    buffer_size: int = field(default=100_000, metadata={"help": "dqn/sac replay buffer size"})
    learning_starts: int | None = field(
        default=None, metadata={"help": "dqn/sac random steps before learning (None: 2000)"}
    )
    hyperparams: str = field(default="", metadata={"help": "extra SB3 constructor keyword arguments as JSON"})
    eval_freq: int = field(
        default=100_000, metadata={"help": "held-out evaluation every this many timesteps"}
    )
    eval_episodes: int = field(default=3, metadata={"help": "test-split episodes per evaluation (0: none)"})
    checkpoint_freq: int = field(default=100_000, metadata={"help": "checkpoint every this many timesteps"})
    keep_checkpoints: int = field(default=2, metadata={"help": "complete checkpoints kept on disk"})
    runs_dir: str = field(default="runs", metadata={"help": "parent folder of the run folders"})
    run_name: str | None = field(
        default=None, metadata={"help": "run folder name (None: scenario__algo__seed__time)"}
    )
    resume: str | None = field(
        default=None,
        metadata={"help": "continue this run folder from its last checkpoint (other options ignored)"},
    )
    tensorboard: bool = field(default=True, metadata={"help": "write TensorBoard logs"})
    progress_bar: bool = field(default=True, metadata={"help": "show a tqdm progress bar"})
    torch_threads: int = field(
        default=1, metadata={"help": "torch.set_num_threads (1 is fastest on 2 cores)"}
    )
    device: str = field(default="cpu", metadata={"help": "torch device"})
    verbose: int = field(default=0, metadata={"help": "SB3 verbosity"})


# ---------------------------------------------------------------------------------------------
# 1. arguments


def parse_overrides(items: tuple[str, ...] | list[str]) -> dict[str, Any]:
    """``("plant__horizon=2.0", ...)`` -> ``{"plant__horizon": 2.0}`` (values parsed as JSON)."""
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"override {item!r}: expected key=value")
        k, v = item.split("=", 1)
        try:
            out[k.strip()] = json.loads(v)
        except json.JSONDecodeError:
            out[k.strip()] = v
    return out


SAFE_WIRING = {"tuning__mode": "safe", "tuning__reward": "log-ratio", "tuning__probe": "random-move"}


def effective_overrides(args: TrainArgs) -> dict[str, Any]:
    """The scenario overrides a run trains and is evaluated under: ``--overrides`` plus, with
    ``wiring="safe"``, the safe wiring where the preset differs from it (none for default/*)."""
    from mas_rukf_env.scenarios import get_scenario

    ov = parse_overrides(args.overrides)
    if args.wiring == "safe":
        tuning = get_scenario(args.scenario).tuning
        for k, v in SAFE_WIRING.items():
            if k not in ov and getattr(tuning, k.split("__", 1)[1]) != v:
                ov[k] = v
    return ov


def resolve_args(args: TrainArgs) -> TrainArgs:
    """Validate ``args`` and fill the per-algorithm defaults (a new, frozen ``TrainArgs``)."""
    if args.algo not in ALGOS:
        raise ValueError(f"algo={args.algo!r}: must be one of {list(ALGOS)}")
    if args.sharing not in SHARINGS:
        raise ValueError(f"sharing={args.sharing!r}: must be one of {list(SHARINGS)}")
    for name in ("total_timesteps", "num_envs", "eval_freq", "checkpoint_freq", "keep_checkpoints"):
        if getattr(args, name) < 1:
            raise ValueError(f"{name}={getattr(args, name)!r}: must be >= 1")
    if args.eval_episodes < 0:
        raise ValueError(f"eval_episodes={args.eval_episodes!r}: must be >= 0")
    if not 0.0 <= args.gamma <= 1.0:
        raise ValueError(f"gamma={args.gamma!r}: must lie in [0, 1]")
    central = args.sharing == "centralised"
    mode = args.action_mode
    if args.algo == "tabular-q":
        mode = mode or "move"
        if args.sharing == "centralised":
            raise ValueError("sharing='centralised': tabular-q needs shared or per-agent")
        if mode != "move":
            raise ValueError(f"action_mode={mode!r}: tabular-q moves on the grid (action_mode='move')")
    else:
        if args.sharing == "per-agent":
            raise ValueError(f"sharing='per-agent' is for tabular-q; {args.algo} takes shared or centralised")
        if args.algo == "sac":
            mode = mode or "continuous"
        elif args.algo == "dqn":
            mode = mode or ("joint-cell" if central else "move")
        else:
            mode = mode or "move"
        allowed = {
            ("ppo", False): ("move", "cell", "continuous"),
            ("a2c", False): ("move", "cell", "continuous"),
            ("ppo", True): ("move", "cell", "joint-cell", "continuous"),
            ("a2c", True): ("move", "cell", "joint-cell", "continuous"),
            ("dqn", False): ("move", "cell"),
            ("dqn", True): ("joint-cell",),
            ("sac", False): ("continuous",),
            ("sac", True): ("continuous",),
        }[(args.algo, central)]
        if mode not in allowed:
            raise ValueError(
                f"action_mode={mode!r}: {args.algo} with sharing={args.sharing!r} takes {list(allowed)}"
            )
    if args.wiring not in ("safe", "scenario"):
        raise ValueError(f"wiring={args.wiring!r}: must be 'safe' or 'scenario'")
    parse_overrides(args.overrides)
    if args.hyperparams:
        try:
            hp = json.loads(args.hyperparams)
        except json.JSONDecodeError as e:
            raise ValueError(f"hyperparams={args.hyperparams!r}: not JSON ({e})") from None
        if not isinstance(hp, dict):
            raise ValueError(f"hyperparams={args.hyperparams!r}: must be a JSON object")
    defaults: dict[str, Any] = {
        "ppo": {"learning_rate": 3e-4, "n_steps": 512 if central else 256, "batch_size": 512, "n_epochs": 10},
        "a2c": {"learning_rate": 7e-4, "n_steps": 32 if central else 8},
        "dqn": {"learning_rate": 5e-4, "batch_size": 256, "learning_starts": 2000},
        "sac": {"learning_rate": 3e-4, "batch_size": 256, "learning_starts": 2000},
        "tabular-q": {},
    }[args.algo]
    fill = {k: v for k, v in defaults.items() if getattr(args, k) is None}
    if args.algo in ("ppo", "a2c") and args.ent_coef is None:
        fill["ent_coef"] = 0.0
    return dataclasses.replace(args, action_mode=mode, resume=None, **fill)


def run_label(args: TrainArgs) -> str:
    """The tuner's name in evaluations: ``ppo-shared``, ``ppo-centralised``, ``tabular-q``, ..."""
    if args.algo == "tabular-q":
        name = "tabular-q" if args.sharing == "shared" else "tabular-q-per-agent"
    else:
        name = f"{args.algo}-{args.sharing}"
    return name if args.reward_mode == "energy" else f"{name} (reward={args.reward_mode})"


def train_seed(seed: int) -> int:
    return TRAIN_SEED_BASE + 100_000 * int(seed)


def _new_run_dir(args: TrainArgs) -> str:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    name = args.run_name or f"{args.scenario.replace('/', '_')}__{args.algo}__{args.seed}__{stamp}"
    name = re.sub(r"[^A-Za-z0-9_.+=-]", "_", name)
    path = os.path.join(args.runs_dir, name)
    k = 1
    while os.path.exists(path):
        k += 1
        path = os.path.join(args.runs_dir, f"{name}-{k}")
    os.makedirs(path)
    return path


# ---------------------------------------------------------------------------------------------
# atomic files


def _write_json(path: str, obj: Any) -> None:
    data = json.dumps(obj, indent=1, default=_json_default).encode()

    def write(f: BinaryIO) -> None:
        f.write(data)

    atomic_write(path, write)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def latest_checkpoint(run_dir: str) -> dict[str, Any] | None:
    """The run's ``checkpoints/latest.json`` (``timesteps``, ``files``) or ``None``."""
    p = os.path.join(run_dir, "checkpoints", "latest.json")
    if not os.path.exists(p):
        return None
    with open(p) as f:
        return json.load(f)


# ---------------------------------------------------------------------------------------------
# the run: folder, evaluation history, checkpoints, timing


def _has_tensorboard() -> bool:
    """TensorBoard logs need the [tensorboard] extra; without it a run logs the rest and says so."""
    from mas_rukf_env._extras import missing

    if missing(["tensorboard"]):
        print("TensorBoard logs off: tensorboard is not installed (pip install 'mas-rukf-env[tensorboard]')")
        return False
    return True


class _Run:
    """Everything a training session writes into its run folder."""

    def __init__(self, run_dir: str, args: TrainArgs) -> None:
        from mas_rukf_env.envs.base import make_config

        self.dir = run_dir
        self.args = args
        self.overrides = effective_overrides(args)
        self.cfg_train = make_config(args.scenario, True, "train", **self.overrides)
        self.cfg_eval = make_config(args.scenario, True, "test", **self.overrides)
        self.ckpt_dir = os.path.join(run_dir, "checkpoints")
        self.monitor_path = os.path.join(run_dir, "monitor", "train.monitor.csv")
        self.tb_dir = os.path.join(run_dir, "tb") if args.tensorboard and _has_tensorboard() else None
        os.makedirs(self.ckpt_dir, exist_ok=True)
        os.makedirs(os.path.dirname(self.monitor_path), exist_ok=True)
        self.evals: dict[str, list] = {
            k: [] for k in ("timesteps", "results", "ep_lengths", "rmse", "survived")
        }
        self.next_eval = args.eval_freq
        self.last_ckpt = 0
        self.eval_s = 0.0
        self.ckpt_s = 0.0
        self.session_start = time.perf_counter()

    def write_config(self) -> None:
        import mas_rukf_env

        _write_json(
            os.path.join(self.dir, "config.json"),
            {
                "args": dataclasses.asdict(self.args),
                "label": run_label(self.args),
                "env_kwargs": {"randomize": True, "split": "train", **self.overrides},
                "scenario_config": dataclasses.asdict(self.cfg_train),
                "created": time.strftime("%Y-%m-%d %H:%M:%S"),
                "versions": _versions(mas_rukf_env.__version__),
                "command": sys.argv,
            },
        )

    # evaluation on held-out test-split episodes ---------------------------------------------
    def evaluate(self, make_tuner: Callable[[], Any], timesteps: int) -> dict[str, float]:
        from mas_rukf_env.policy_runner import run_policy

        t0 = time.perf_counter()
        rets, lens, rmses, surv = [], [], [], []
        H = self.cfg_eval.plant.horizon
        for k in range(self.args.eval_episodes):
            tuner = make_tuner()
            res = run_policy(
                self.cfg_eval,
                tuner,
                EVAL_SEED_OFFSET + k,
                action_mode=None,
                reward_mode=self.args.reward_mode,
            )
            rets.append(float(res.rewards.mean(axis=1).sum()) if res.rewards.size else 0.0)
            lens.append(int(res.cells.shape[0]))
            r = res.window_rms("rmse", 0.0, H)
            rmses.append(PENALTY_RMSE if res.diverged or not np.isfinite(r) else r)
            surv.append(float(not res.diverged))
        for key, v in (
            ("timesteps", timesteps),
            ("results", rets),
            ("ep_lengths", lens),
            ("rmse", rmses),
            ("survived", surv),
        ):
            self.evals[key].append(v)
        self.write_evaluations()
        self.eval_s += time.perf_counter() - t0
        return {
            "return": float(np.mean(rets)),
            "rmse": float(np.mean(rmses)),
            "survival": float(np.mean(surv)),
        }

    def write_evaluations(self) -> None:
        arrays = {k: np.asarray(v) for k, v in self.evals.items()}

        def write(f: BinaryIO) -> None:
            np.savez(f, **arrays)  # type: ignore[arg-type]

        atomic_write(os.path.join(self.dir, "evaluations.npz"), write)

    def eval_due(self, timesteps: int) -> bool:
        return self.args.eval_episodes > 0 and timesteps >= self.next_eval

    def advance_eval(self, timesteps: int) -> None:
        while self.next_eval <= timesteps:
            self.next_eval += self.args.eval_freq

    # checkpoints -----------------------------------------------------------------------------
    def ckpt_due(self, timesteps: int) -> bool:
        return timesteps > self.last_ckpt and timesteps - self.last_ckpt >= self.args.checkpoint_freq

    def save_checkpoint(self, timesteps: int, writers: dict[str, tuple[str, Callable[[str], None]]]) -> None:
        """Write each ``name -> (file name, saver(path))`` atomically, then ``latest.json``, then
        drop checkpoints beyond ``keep_checkpoints``."""
        t0 = time.perf_counter()
        files = {}
        for name, (fname, saver) in writers.items():
            atomic_save(os.path.join(self.ckpt_dir, fname), saver)
            files[name] = fname
        _write_json(
            os.path.join(self.ckpt_dir, "latest.json"),
            {"timesteps": int(timesteps), "files": files, "time": time.time()},
        )
        self.last_ckpt = timesteps
        self._prune()
        self.ckpt_s += time.perf_counter() - t0

    def _prune(self) -> None:
        steps = sorted(
            {
                int(m.group(1))
                for f in os.listdir(self.ckpt_dir)
                if (m := re.match(r"^[a-z_]+_(\d+)\.(zip|pkl|npz)$", f))
            }
        )
        for f in os.listdir(self.ckpt_dir):
            stale = f.startswith(".") and f.endswith(".tmp")  # left by a process killed mid-write
            m = re.match(r"^[a-z_]+_(\d+)\.(zip|pkl|npz)$", f)
            if stale or (m and int(m.group(1)) in steps[: -self.args.keep_checkpoints]):
                os.unlink(os.path.join(self.ckpt_dir, f))

    def eval_state(self) -> dict[str, Any]:
        return {"evals": copy.deepcopy(self.evals), "next_eval": self.next_eval}

    def restore_eval_state(self, st: dict[str, Any]) -> None:
        self.evals = copy.deepcopy(st["evals"])
        self.next_eval = st["next_eval"]
        self.write_evaluations()

    # timing ----------------------------------------------------------------------------------
    def write_timing(self, session: dict[str, Any]) -> dict[str, Any]:
        p = os.path.join(self.dir, "timing.json")
        sessions = []
        if os.path.exists(p):
            with open(p) as f:
                sessions = json.load(f).get("sessions", [])
        sessions.append(session)
        tot = {
            k: float(sum(s[k] for s in sessions)) for k in ("wall_s", "learn_s", "env_s", "eval_s", "ckpt_s")
        }
        train_s = tot["learn_s"] - tot["eval_s"] - tot["ckpt_s"]
        summary = {
            "sessions": sessions,
            **tot,
            "env_share_of_learn": tot["env_s"] / tot["learn_s"] if tot["learn_s"] > 0 else float("nan"),
            "env_share_of_training": tot["env_s"] / train_s if train_s > 0 else float("nan"),
            "timesteps": session["timesteps"],
        }
        _write_json(p, summary)
        return summary


def _versions(pkg_version: str) -> dict[str, str]:
    import gymnasium
    import stable_baselines3
    import torch

    return {
        "mas_rukf_env": pkg_version,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "gymnasium": gymnasium.__version__,
        "numpy": np.__version__,
        "python": sys.version.split()[0],
    }


def _truncate(path: str, size: int) -> None:
    if os.path.exists(path) and os.path.getsize(path) > size:
        with open(path, "r+b") as f:
            f.truncate(size)


def _results_writer(path: str, append_at: int | None, env_id: str) -> Any:
    """SB3's monitor CSV writer: fresh (with header) or appending after ``append_at`` bytes
    (what a resumed run keeps of the file: the rows up to its checkpoint)."""
    from stable_baselines3.common.monitor import ResultsWriter

    if append_at is None or not os.path.exists(path):
        return ResultsWriter(path, header={"t_start": time.time(), "env_id": env_id})
    _truncate(path, append_at)
    return ResultsWriter(path, override_existing=False)


def _writer_offset(writer: Any) -> int:
    writer.file_handler.flush()
    return int(os.fstat(writer.file_handler.fileno()).st_size)


def _progress(total: int, initial: int, desc: str, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(
        total=total,
        initial=initial,
        desc=desc,
        unit="step",
        unit_scale=True,
        mininterval=1.0,
        smoothing=0.05,
        disable=not enabled,
        dynamic_ncols=True,
    )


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
        )
        return DummyVecEnv([make for _ in range(args.num_envs)])
    from mas_rukf_env.envs.sb3 import make_sb3_env

    mode = str(args.action_mode)
    return make_sb3_env(  # _EnvChain adds its own VecMonitor
        cfg, num_envs=args.num_envs, action_mode=mode, reward_mode=args.reward_mode, monitor=False
    )


class _EnvChain:
    """base VecEnv -> EnvTimer -> VecMonitor -> (VecNormalize): built fresh or from a checkpoint."""

    def __init__(self, run: _Run, base: Any, state: dict[str, Any] | None, norm: Any = None) -> None:
        from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

        args = run.args
        self.base = base
        self.timer = _env_timer_cls()(base)
        self.monitor = VecMonitor(self.timer)
        append_at = None if state is None else state["monitor"]["offset"]
        self.monitor.results_writer = _results_writer(run.monitor_path, append_at, run_label(args))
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

    def state(self) -> dict[str, Any]:
        mon = self.monitor
        return {
            "env": pickle.dumps(self.base),
            "monitor": {
                "returns": mon.episode_returns.copy(),
                "lengths": mon.episode_lengths.copy(),
                "count": mon.episode_count,
                "t_start": mon.t_start,
                "offset": _writer_offset(mon.results_writer),
            },
            "norm_returns": None if self.norm is None else np.array(self.norm.returns, copy=True),
        }


# ---------------------------------------------------------------------------------------------
# 3. models


def _algo_cls(algo: str) -> Any:
    from stable_baselines3 import A2C, DQN, PPO, SAC

    return {"ppo": PPO, "a2c": A2C, "dqn": DQN, "sac": SAC}[algo]


def _make_model(args: TrainArgs, env: Any, tb_dir: str | None) -> Any:
    kw: dict[str, Any] = {
        "policy": "MlpPolicy",
        "env": env,
        "seed": args.seed,
        "device": args.device,
        "verbose": args.verbose,
        "tensorboard_log": tb_dir,
        "gamma": args.gamma,
        "learning_rate": args.learning_rate,
        "policy_kwargs": {"net_arch": list(args.net_arch)},
    }
    n = env.num_envs
    if args.algo == "ppo":
        assert args.n_steps is not None and args.batch_size is not None
        kw.update(
            n_steps=args.n_steps,
            batch_size=max(2, min(args.batch_size, args.n_steps * n)),
            n_epochs=args.n_epochs,
            ent_coef=args.ent_coef,
        )
    elif args.algo == "a2c":
        kw.update(n_steps=args.n_steps, ent_coef=args.ent_coef)
    elif args.algo == "dqn":
        kw.update(
            buffer_size=args.buffer_size,
            learning_starts=args.learning_starts,
            batch_size=args.batch_size,
            train_freq=1,
            gradient_steps=max(1, n // 12),
            target_update_interval=2000,
            exploration_fraction=0.2,
            exploration_final_eps=0.05,
        )
    else:  # sac
        kw.update(
            buffer_size=args.buffer_size,
            learning_starts=args.learning_starts,
            batch_size=args.batch_size,
            train_freq=1,
            gradient_steps=max(1, n // 12),
        )
    if args.hyperparams:
        kw.update(json.loads(args.hyperparams))
    return _algo_cls(args.algo)(**kw)


def _rng_state(model: Any) -> dict[str, Any]:
    import torch

    return {
        "numpy": np.random.get_state(),  # noqa: NPY002  (SB3 draws from the legacy global state)
        "random": random.getstate(),
        "torch": torch.get_rng_state(),
        "action_space": copy.deepcopy(model.action_space.np_random.bit_generator.state),
    }


def _restore_rng(model: Any, st: dict[str, Any]) -> None:
    import torch

    np.random.set_state(st["numpy"])  # noqa: NPY002
    random.setstate(st["random"])
    torch.set_rng_state(st["torch"])
    model.action_space.np_random.bit_generator.state = st["action_space"]


# ---------------------------------------------------------------------------------------------
# 4. learning: callbacks


def _callbacks(run: _Run, chain: _EnvChain, total: int) -> Any:
    from mas_rukf_env.agents.sb3_policy import SB3PolicyTuner
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList

    args = run.args

    class ProgressBar(BaseCallback):
        """tqdm over timesteps (SB3's own bar needs ``rich``)."""

        def _on_training_start(self) -> None:
            self.bar = _progress(total, self.model.num_timesteps, run_label(args), args.progress_bar)

        def _on_step(self) -> bool:
            self.bar.update(self.model.num_timesteps - self.bar.n)
            return True

        def _on_training_end(self) -> None:
            self.bar.update(self.model.num_timesteps - self.bar.n)
            self.bar.close()

    class Checkpoint(BaseCallback):
        """Atomic checkpoints at the start of a rollout (right after the previous update)."""

        def _on_rollout_start(self) -> None:
            if run.ckpt_due(self.model.num_timesteps):
                save_sb3_checkpoint(run, self.model, chain)

        def _on_step(self) -> bool:
            return True

    class HeldOutEval(BaseCallback):
        """Deterministic episodes of the test split every ``eval_freq`` timesteps."""

        def make_tuner(self) -> Any:
            return SB3PolicyTuner(
                self.model,
                True,
                "centralised" if args.sharing == "centralised" else "shared",
                args.action_mode,
                chain.norm if args.normalize else None,
            )

        def _on_step(self) -> bool:
            t = self.model.num_timesteps
            if run.eval_due(t):
                r = run.evaluate(self.make_tuner, t)
                run.advance_eval(t)
                self.logger.record("eval/rmse", r["rmse"])
                self.logger.record("eval/return", r["return"])
                self.logger.record("eval/survival", r["survival"])
            return True

        def _on_training_end(self) -> None:
            t = self.model.num_timesteps
            if args.eval_episodes > 0 and (not run.evals["timesteps"] or run.evals["timesteps"][-1] < t):
                run.evaluate(self.make_tuner, t)

    return CallbackList([ProgressBar(), Checkpoint(), HeldOutEval()])


def save_sb3_checkpoint(run: _Run, model: Any, chain: _EnvChain) -> None:
    t = int(model.num_timesteps)
    state = {
        "timesteps": t,
        "rng": _rng_state(model),
        "eval": run.eval_state(),
        "timer": {"env_s": chain.timer.env_s, "calls": chain.timer.calls},
        **chain.state(),
    }
    writers: dict[str, tuple[str, Callable[[str], None]]] = {"model": (f"model_{t}.zip", model.save)}
    if chain.norm is not None:
        norm = chain.norm

        def save_norm(p: str) -> None:
            with open(p, "wb") as f:
                pickle.dump(norm, f)

        writers["vecnormalize"] = (f"vecnormalize_{t}.pkl", save_norm)
    if hasattr(model, "replay_buffer") and model.replay_buffer is not None:
        writers["replay_buffer"] = (f"replay_buffer_{t}.pkl", model.save_replay_buffer)

    def save_state(p: str) -> None:
        with open(p, "wb") as f:
            pickle.dump(state, f)

    writers["state"] = (f"state_{t}.pkl", save_state)
    run.save_checkpoint(t, writers)


def _train_sb3(run: _Run, ckpt: dict[str, Any] | None) -> dict[str, Any]:
    args = run.args
    cls = _algo_cls(args.algo)
    if ckpt is None:
        base = make_base_env(args, run.cfg_train)
        chain = _EnvChain(run, base, None)
        model = _make_model(args, chain.top, run.tb_dir)
        # training episodes get their own seeds (SB3 seeded the env with the model seed)
        chain.top.seed(train_seed(args.seed))
    else:
        files = ckpt["files"]
        with open(os.path.join(run.ckpt_dir, files["state"]), "rb") as f:
            state = pickle.load(f)
        norm = None
        if "vecnormalize" in files:
            with open(os.path.join(run.ckpt_dir, files["vecnormalize"]), "rb") as f:
                norm = pickle.load(f)
        chain = _EnvChain(run, pickle.loads(state["env"]), state, norm)
        model = cls.load(
            os.path.join(run.ckpt_dir, files["model"]), env=chain.top, device=args.device, force_reset=False
        )
        model.tensorboard_log = run.tb_dir
        if "replay_buffer" in files:
            model.load_replay_buffer(os.path.join(run.ckpt_dir, files["replay_buffer"]))
        # load() re-seeded every generator and the env's next-reset seeds: put the checkpoint's
        # env (a second, pristine copy) and generator states back
        chain.base = pickle.loads(state["env"])
        chain.timer.venv = chain.base
        chain.timer.env_s = state["timer"]["env_s"]
        chain.timer.calls = state["timer"]["calls"]
        _restore_rng(model, state["rng"])
        run.restore_eval_state(state["eval"])
        run.last_ckpt = state["timesteps"]
    env_s0 = chain.timer.env_s
    remaining = args.total_timesteps - int(model.num_timesteps)
    t0 = time.perf_counter()
    if remaining > 0:
        model.learn(
            total_timesteps=remaining,
            callback=_callbacks(run, chain, args.total_timesteps),
            reset_num_timesteps=ckpt is None,
            tb_log_name=args.algo,
            progress_bar=False,
        )
    learn_s = time.perf_counter() - t0
    # 5. final model
    atomic_save(os.path.join(run.dir, "final_model.zip"), model.save)
    if chain.norm is not None:
        norm = chain.norm

        def save_norm(p: str) -> None:
            with open(p, "wb") as f:
                pickle.dump(norm, f)

        atomic_save(os.path.join(run.dir, "final_vecnormalize.pkl"), save_norm)
    if run.last_ckpt < model.num_timesteps:
        save_sb3_checkpoint(run, model, chain)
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
        }
    )
    chain.top.close()
    return {
        "run_dir": run.dir,
        "timesteps": int(model.num_timesteps),
        "timing": timing,
        "label": run_label(args),
    }


# ---------------------------------------------------------------------------------------------
# tabular Q over training episodes


def _train_tabular(run: _Run, ckpt: dict[str, Any] | None) -> dict[str, Any]:
    from mas_rukf_env.agents.tabular_q import TabularQTuner, load_q_tables, save_q_tables
    from stable_baselines3.common.logger import configure

    from mas_rukf_env.envs.parallel import MasRukfParallelEnv

    args = run.args
    cfg = run.cfg_train
    env = MasRukfParallelEnv(scenario=cfg, action_mode="move", reward_mode=args.reward_mode)
    A = cfg.n_agents
    per_episode = env.core.episode_length * A
    n_episodes = math.ceil(args.total_timesteps / per_episode)
    tuner = TabularQTuner(shared=args.sharing == "shared", seed=args.seed)
    episode, timesteps, env_s = 0, 0, 0.0
    state: dict[str, Any] | None = None
    if ckpt is not None:
        with open(os.path.join(run.ckpt_dir, ckpt["files"]["state"]), "rb") as f:
            state = pickle.load(f)
        load_q_tables(os.path.join(run.ckpt_dir, ckpt["files"]["q_tables"]), tuner)
        tuner.rng.bit_generator.state = state["rng"]
        episode, timesteps, env_s = state["episode"], state["timesteps"], state["env_s"]
        run.restore_eval_state(state["eval"])
        run.last_ckpt = timesteps
    writer = _results_writer(
        run.monitor_path, None if state is None else state["monitor_offset"], "tabular-q"
    )
    logger = configure(run.tb_dir, ["tensorboard"]) if run.tb_dir else None
    env_s0 = env_s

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
            "monitor_offset": _writer_offset(writer),
        }

        def save_state(p: str) -> None:
            with open(p, "wb") as f:
                pickle.dump(st, f)

        run.save_checkpoint(
            timesteps,
            {
                "q_tables": (f"q_tables_{timesteps}.npz", lambda p: save_q_tables(p, tuner)),
                "state": (f"state_{timesteps}.pkl", save_state),
            },
        )

    bar = _progress(args.total_timesteps, timesteps, run_label(args), args.progress_bar)
    t_start = time.perf_counter()
    t_mon = time.time()
    while episode < n_episodes:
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
        episode += 1
        timesteps += n * A
        for a in range(A):
            writer.write_row({"r": round(float(ret[a]), 6), "l": n, "t": round(time.time() - t_mon, 6)})
        if logger is not None:
            logger.record("rollout/ep_rew_mean", float(ret.mean()))
        if run.eval_due(timesteps):
            r = run.evaluate(make_eval_tuner, timesteps)
            run.advance_eval(timesteps)
            if logger is not None:
                logger.record("eval/rmse", r["rmse"])
                logger.record("eval/return", r["return"])
        if logger is not None:
            logger.dump(timesteps)
        if run.ckpt_due(timesteps) or episode == n_episodes:
            checkpoint()
        bar.update(timesteps - bar.n)
    bar.close()
    learn_s = time.perf_counter() - t_start
    if args.eval_episodes > 0 and (not run.evals["timesteps"] or run.evals["timesteps"][-1] < timesteps):
        run.evaluate(make_eval_tuner, timesteps)
    if tuner.tables is not None:
        save_q_tables(os.path.join(run.dir, "final_q_tables.npz"), tuner, {"timesteps": timesteps})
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
    return {"run_dir": run.dir, "timesteps": timesteps, "timing": timing, "label": run_label(args)}


# ---------------------------------------------------------------------------------------------
# entry point


def _args_from_config(run_dir: str) -> TrainArgs:
    p = os.path.join(run_dir, "config.json")
    if not os.path.exists(p):
        raise ValueError(f"{run_dir}: not a run folder (no config.json)")
    with open(p) as f:
        saved = json.load(f)["args"]
    names = {f.name for f in dataclasses.fields(TrainArgs)}
    kw: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in saved.items() if k in names}
    return TrainArgs(**kw)


def _warm_up(cfg: Any) -> None:
    """One step of a throw-away env, so that the kernel's first-call compilation (or cache load)
    is not counted as time inside the env."""
    import dataclasses as dc

    from mas_rukf_env.envs.parallel import MasRukfParallelEnv

    short = dc.replace(cfg, plant=dc.replace(cfg.plant, horizon=cfg.plant.dt * cfg.tuning.period))
    env = MasRukfParallelEnv(scenario=short)
    env.reset(seed=0)
    env.step(dict.fromkeys(env.possible_agents, 4))


def run_train(args: TrainArgs) -> dict[str, Any]:
    """Train (or resume) one run; returns ``run_dir``, ``timesteps``, ``timing``, ``label``."""
    import torch

    if args.resume:
        run_dir = args.resume
        saved = _args_from_config(run_dir)
        args = dataclasses.replace(
            saved, progress_bar=args.progress_bar, torch_threads=args.torch_threads, verbose=args.verbose
        )
        ckpt = latest_checkpoint(run_dir)
        print(
            f"resuming {run_dir} from "
            + ("scratch (no checkpoint)" if ckpt is None else f"timestep {ckpt['timesteps']}"),
            file=sys.stderr,
        )
        run = _Run(run_dir, args)
    else:
        args = resolve_args(args)
        ckpt = None
        run = _Run(_new_run_dir(args), args)
        run.write_config()
    torch.set_num_threads(max(1, args.torch_threads))
    _warm_up(run.cfg_train)
    if ckpt is None and os.path.exists(run.monitor_path):
        os.unlink(run.monitor_path)  # a resumed run without a checkpoint starts over
    out = _train_tabular(run, ckpt) if args.algo == "tabular-q" else _train_sb3(run, ckpt)
    t = out["timing"]
    print(
        f"{out['label']}: {out['timesteps']} timesteps in {t['learn_s']:.1f} s "
        f"(env {100 * t['env_share_of_learn']:.0f}% of the learning time, "
        f"{100 * t['env_share_of_training']:.0f}% without evaluation and checkpoints); run folder {run.dir}"
    )
    return out


# ---------------------------------------------------------------------------------------------
# loading trained runs (used by mas-rukf evaluate)


@dataclass
class TrainedRun:
    """A run folder, ready to evaluate: ``make_tuner()`` gives a fresh tuner per episode."""

    run_dir: str
    args: TrainArgs
    label: str
    complete: bool
    model_path: str
    norm_path: str | None = None
    _model: Any = None
    _norm: Any = None

    @property
    def overrides(self) -> dict[str, Any]:
        return effective_overrides(self.args)

    def make_tuner(self) -> Any:
        if self.args.algo == "tabular-q":
            from mas_rukf_env.agents.tabular_q import TabularQTuner, load_q_tables

            tuner = TabularQTuner(shared=self.args.sharing == "shared", learn=True, seed=self.args.seed)
            return load_q_tables(self.model_path, tuner)
        from mas_rukf_env.agents.sb3_policy import SB3PolicyTuner

        if self._model is None:
            self._model = _algo_cls(self.args.algo).load(self.model_path, device="cpu")
            if self.norm_path is not None:
                with open(self.norm_path, "rb") as f:
                    self._norm = pickle.load(f)
                self._norm.training = False
        sharing = "centralised" if self.args.sharing == "centralised" else "shared"
        return SB3PolicyTuner(self._model, True, sharing, self.args.action_mode, self._norm)


def load_run(run_dir: str) -> TrainedRun:
    """The final model of a run folder (or, for an unfinished run, its last checkpoint)."""
    args = _args_from_config(run_dir)
    tab = args.algo == "tabular-q"
    final = os.path.join(run_dir, "final_q_tables.npz" if tab else "final_model.zip")
    norm = os.path.join(run_dir, "final_vecnormalize.pkl")
    if os.path.exists(final):
        return TrainedRun(
            run_dir, args, run_label(args), True, final, norm if os.path.exists(norm) and not tab else None
        )
    ckpt = latest_checkpoint(run_dir)
    if ckpt is None:
        raise ValueError(f"{run_dir}: no final model and no checkpoint")
    files = ckpt["files"]
    d = os.path.join(run_dir, "checkpoints")
    model = os.path.join(d, files["q_tables" if tab else "model"])
    npath = os.path.join(d, files["vecnormalize"]) if "vecnormalize" in files else None
    return TrainedRun(run_dir, args, run_label(args), False, model, npath)
