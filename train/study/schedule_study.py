"""How strongly does a reward mode pay for the late low-gain schedule that the privileged PPO finds?

``python -m mas_rukf_env.train.study.schedule_study [--seeds N]``: on the randomised training distribution of
``default/uncertain-dynamics``, every agent holds cell (3, 3) (high q, high r) for the first 20 s
and then one "late" cell; over 20-50 s it prints each reward mode's mean reward per decision
next to the true RMSE, and the spread (standard deviation) of the per-period, per-agent reward,
so that the size of the signal can be compared with its noise (``docs/evaluation.md``).
"""

from __future__ import annotations

import argparse

import numpy as np

LATE_CELLS = ((3, 3), (2, 3), (1, 3), (0, 3), (0, 2), (0, 0))
MODES = ("energy", "nll", "error")


def late_switch(seed: int, early: tuple[int, int], late: tuple[int, int], t_switch: float = 20.0) -> dict:
    """One episode: ``early`` until ``t_switch``, then ``late``; rewards and RMSE after the switch."""
    from mas_rukf_env.envs.base import make_config, period_reward

    from .alignment import held_periods

    cfg = make_config("default/uncertain-dynamics", True, "train")
    rewards: dict[str, list[np.ndarray]] = {m: [] for m in MODES}
    se, n, lost = 0.0, 0, False
    for t, out, adv, _ in held_periods(cfg, seed, lambda t: early if t < t_switch else late):
        lost = bool(out.diverged[0])  # a lost loop ends the episode
        if t >= t_switch and not out.diverged[0]:
            for m in MODES:
                rewards[m].append(period_reward(m, out, cfg, adv)[0])
            se += float((out.rmse[0] ** 2).mean()) * int(out.steps[0])
            n += int(out.steps[0])
    return {
        "rewards": {m: np.concatenate(v) for m, v in rewards.items()},
        "rmse": float(np.sqrt(se / max(n, 1))),
        "lost": lost,
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=10, help="episodes per late cell (seeds 20000...)")
    a = p.parse_args(argv)
    print(
        "| late cell (from 20 s) | "
        + " | ".join(f"`{m}` reward 20-50 s" for m in MODES)
        + " | true RMSE 20-50 s | lost |"
    )
    print("|---|" + "---|" * (len(MODES) + 2))
    spread = {}
    for late in LATE_CELLS:
        eps = [late_switch(20_000 + s, (3, 3), late) for s in range(a.seeds)]
        means = [np.mean(np.concatenate([e["rewards"][m] for e in eps])) for m in MODES]
        if late == (3, 3):
            spread = {m: float(np.concatenate([e["rewards"][m] for e in eps]).std()) for m in MODES}
        rm = np.mean([e["rmse"] for e in eps])
        lost = sum(e["lost"] for e in eps)
        print(
            f"| {late[0]},{late[1]} | "
            + " | ".join(f"{v:+.4f}" for v in means)
            + f" | {rm:.4f} | {lost}/{a.seeds} |"
        )
    print(
        "per-period, per-agent reward spread (std) with late cell 3,3: "
        + ", ".join(f"{m} {v:.3f}" for m, v in spread.items())
    )


if __name__ == "__main__":
    main()
