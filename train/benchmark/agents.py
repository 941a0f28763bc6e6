"""The reference learners as small, pickle-free artifacts that ship with the package.

A trained run folder holds checkpoints, logs, an SB3 zip with its optimizer state: megabytes,
and a format that ties the file to SB3's own loader. What the benchmark needs to rescore a
learner is far less, so :func:`export_agent` writes a folder of

* ``config.json``: the run's own (its arguments and its scenario: loading it checks the scenario
  against the preset of today's code, so a changed task refuses the agent instead of scoring it);
* ``policy.npz``: the policy network's tensors (``state_dict``, float32), or ``q_tables.npz``
  (the tabular learner's tables, as :func:`~mas_rukf_env.agents.tabular_q.save_q_tables` wrote);
* ``obs_norm.npz``: the observation normaliser's mean, variance, clip and epsilon (if any);
* ``agent.json``: the label, task, training seed and the SHA-256 of each file.

Every array is read with ``allow_pickle=False``. :func:`load_agent` rebuilds the policy from
the run's arguments (the same constructor as training) and loads the tensors into it;
:func:`is_agent` tells an artifact folder from a run folder, and the benchmark accepts either
wherever it takes a run (``mas-rukf benchmark --shipped-agents`` rescoring every shipped one).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
from typing import Any

import numpy as np

from ..learn.tuner_source import TunerSource

__all__ = ["AGENTS", "AgentRun", "export_agent", "is_agent", "load_agent", "shipped_agents"]

AGENTS_DIR = "shipped-agents"  # (not an identifier: setuptools would take it for a package)


def _agents_root() -> str:
    from .reference import REFERENCE

    return os.path.join(REFERENCE, AGENTS_DIR)


AGENTS = _agents_root()
"""The shipped agents' folder (inside the package's reference)."""


def is_agent(folder: str) -> bool:
    return os.path.isfile(os.path.join(folder, "agent.json"))


def shipped_agents(root: str | None = None) -> list[str]:
    """Every agent folder under ``root`` (default: the shipped ones), sorted."""
    root = root or AGENTS
    if not os.path.isdir(root):
        return []
    return sorted(os.path.join(root, d) for d in os.listdir(root) if is_agent(os.path.join(root, d)))


def _sha(path: str) -> str:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def export_agent(run_dir: str, root: str) -> str:
    """Write the artifact of the finished run ``run_dir`` under ``root``; returns its folder."""
    from ..learn.checkpoints import load_vecnormalize
    from ..learn.train import load_run

    run = load_run(run_dir)
    task = run.args.scenario.split("/")[-1]
    folder = os.path.join(root, f"{run.label}__{task}__s{run.args.seed}")
    os.makedirs(folder, exist_ok=True)
    shutil.copyfile(os.path.join(run_dir, "config.json"), os.path.join(folder, "config.json"))
    files = ["config.json"]
    if run.args.algo == "tabular-q":
        shutil.copyfile(run.model_path, os.path.join(folder, "q_tables.npz"))
        files.append("q_tables.npz")
    else:
        tuner = run.make_tuner()
        sd = {k: v.detach().cpu().numpy() for k, v in tuner.model.policy.state_dict().items()}
        np.savez_compressed(os.path.join(folder, "policy.npz"), **sd)
        files.append("policy.npz")
        if run.norm_path is not None:
            n = load_vecnormalize(run.norm_path)
            np.savez_compressed(
                os.path.join(folder, "obs_norm.npz"),
                mean=np.asarray(n.obs_rms.mean, dtype=np.float64),
                var=np.asarray(n.obs_rms.var, dtype=np.float64),
                clip_obs=np.float64(n.clip_obs),
                epsilon=np.float64(n.epsilon),
                norm_obs=np.bool_(n.norm_obs),
            )
            files.append("obs_norm.npz")
    meta = {
        "format": 1,
        "label": run.label,
        "task": run.args.scenario,
        "train_seed": run.args.seed,
        "algo": run.args.algo,
        "sha256": {f: _sha(os.path.join(folder, f)) for f in files},
    }
    with open(os.path.join(folder, "agent.json"), "w") as f:
        json.dump(meta, f, indent=1, sort_keys=True)
    return folder


class _ObsNorm:
    """``VecNormalize.normalize_obs`` from its saved statistics (never updated)."""

    def __init__(self, z: Any) -> None:
        self.mean, self.var = np.asarray(z["mean"]), np.asarray(z["var"])
        self.clip, self.eps, self.on = float(z["clip_obs"]), float(z["epsilon"]), bool(z["norm_obs"])

    def normalize_obs(self, obs: np.ndarray) -> np.ndarray:
        if not self.on:
            return obs
        return np.clip((obs - self.mean) / np.sqrt(self.var + self.eps), -self.clip, self.clip)


@dataclasses.dataclass
class AgentRun(TunerSource):
    """A shipped agent, with the part of :class:`~mas_rukf_env.train.learn.train.TrainedRun` the
    benchmark reads (``args``, ``label``, ``overrides``, ``make_tuner()``: both are a
    :class:`~mas_rukf_env.train.learn.tuner_source.TunerSource`)."""

    folder: str
    args: Any
    label: str
    _model: Any = None
    _norm: Any = None

    def _q_tables(self) -> str:
        return os.path.join(self.folder, "q_tables.npz")

    def _load_policy(self) -> tuple[Any, Any]:
        import torch

        from ..learn.sb3_loop import make_base_env, make_model
        from ..learn.train import scenario_configs

        cfg, _ = scenario_configs(self.args, f"{self.folder}: ")
        env = make_base_env(dataclasses.replace(self.args, num_envs=1), cfg)
        model = make_model(dataclasses.replace(self.args, num_envs=1, verbose=0), env, None)
        with np.load(os.path.join(self.folder, "policy.npz"), allow_pickle=False) as z:
            sd = {k: torch.as_tensor(z[k]) for k in z.files}
        try:
            model.policy.load_state_dict(sd, strict=True)
        except RuntimeError as e:
            raise ValueError(f"{self.folder}: policy.npz does not fit the run's network ({e})") from None
        model.env = None
        norm = None
        p = os.path.join(self.folder, "obs_norm.npz")
        if os.path.exists(p):
            with np.load(p, allow_pickle=False) as z:
                norm = _ObsNorm(z)
        return model, norm


def load_agent(folder: str) -> AgentRun:
    """The agent of an artifact folder; a file whose checksum differs from ``agent.json``'s, or a
    config that no longer fits the code, is a ``ValueError`` naming it."""
    from ..learn.train import args_from_config
    from ..learn.train_base import run_label

    with open(os.path.join(folder, "agent.json")) as f:
        meta = json.load(f)
    for name, want in meta.get("sha256", {}).items():
        p = os.path.join(folder, name)
        if not os.path.isfile(p) or _sha(p) != want:
            raise ValueError(f"{p}: missing, or its SHA-256 differs from agent.json's")
    args = args_from_config(folder)
    return AgentRun(folder, args, run_label(args))
