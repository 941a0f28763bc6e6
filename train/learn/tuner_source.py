"""What a trained run folder and a shipped agent share: the tuners of one trained learner.

:class:`~mas_rukf_env.train.learn.train.TrainedRun` (a run folder) and
:class:`~mas_rukf_env.train.benchmark.agents.AgentRun` (an exported agent) are both a
:class:`TunerSource`: ``overrides`` and ``make_tuner()`` are written here once, over the two
builders :func:`tabular_tuner` and :func:`policy_tuner`; each says only where its Q tables and
its policy come from.
"""

from __future__ import annotations

from typing import Any

from .train_base import TrainArgs, effective_overrides

__all__ = ["TunerSource", "policy_tuner", "tabular_tuner"]


class TunerSource:
    """A trained learner's run arguments and a fresh tuner per episode (``make_tuner()``).

    Subclasses set ``args`` and the slots ``_model`` and ``_norm`` (``None`` until the policy is
    loaded, once, by :meth:`_load_policy`) and say where the tabular learner's tables are
    (:meth:`_q_tables`).
    """

    args: TrainArgs
    _model: Any
    _norm: Any

    @property
    def overrides(self) -> dict[str, Any]:
        """The scenario overrides the learner trained (and is evaluated) under."""
        return effective_overrides(self.args)

    def make_tuner(self) -> Any:
        """A fresh tuner: tabular-Q with the tables of :meth:`_q_tables`, or the deterministic
        SB3 policy (loaded on the first call)."""
        if self.args.algo == "tabular-q":
            return tabular_tuner(self.args, self._q_tables())
        if self._model is None:
            self._model, self._norm = self._load_policy()
        return policy_tuner(self.args, self._model, self._norm)

    def _q_tables(self) -> str:
        """The path of the tabular learner's Q tables."""
        raise NotImplementedError

    def _load_policy(self) -> tuple[Any, Any]:
        """The SB3 model (for prediction only) and its observation normaliser (or ``None``)."""
        raise NotImplementedError


def tabular_tuner(args: TrainArgs, path: str) -> Any:
    """A fresh tabular-Q tuner of run ``args`` with the Q tables of file ``path``."""
    from mas_rukf_env.agents.tabular_q import TabularQTuner, load_q_tables

    tuner = TabularQTuner(shared=args.sharing == "shared", learn=True, seed=args.seed)
    return load_q_tables(path, tuner)


def policy_tuner(args: TrainArgs, model: Any, norm: Any) -> Any:
    """A fresh deterministic tuner of run ``args``'s SB3 ``model`` (observations through ``norm``)."""
    from mas_rukf_env.agents.sb3_policy import SB3PolicyTuner

    sharing = "centralised" if args.sharing == "centralised" else "shared"
    return SB3PolicyTuner(model, True, sharing, args.action_mode, norm, args.obs_history)
