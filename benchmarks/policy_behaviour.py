"""What a trained tuner does with its cells: does it adapt to the events or hold a constant?

For each finished run folder (``mas-rukf train``) on an event task, run the policy on the
benchmark's train-condition episodes (seeds 20000 + k) and record, per decision period and
agent, the output filter's cell (q index i, r index j) and the true noise factors of the
period (the measurement-noise variance factor of sensor-degradation and outlier events, the
process-noise factor of bursts). Prints per run:

* the mean r index (and q index) in calm periods and in event periods (factor > 3): an adapting
  tuner raises r (sensor events) or q (process bursts) in the events;
* the mean log10(q/r) of the cells held, calm and in events: on the default grid cells of one
  q/r ratio are one estimator (``docs/benchmark.md``, "Presets"), so a tuner may adapt by
  raising r or by lowering q; the ratio shows both;
* the share of periods in its most used cell (1.0: a constant tuner);
* the episodes survived, and the mean penalised RMSE (m) on these episodes from the shipped
  reference, where it holds the run (``mas-rukf benchmark --update-reference``).

    python benchmarks/policy_behaviour.py runs/sweeps/benchmark-suite/* --seeds 20 --json out.json
"""

from __future__ import annotations

import argparse
import json
from collections import Counter

import numpy as np
from mas_rukf_env.train import benchmark as B
from mas_rukf_env.train.learn.train import load_run

from mas_rukf_env.envs.parallel import MasRukfParallelEnv

EVENT = 3.0  # a period is an event period when its true variance factor exceeds this


def behaviour(run_dir: str, seeds: list[int]) -> dict:
    run = load_run(run_dir)
    cfg = B.task_config(run.args.scenario, "train")
    T = cfg.tuning.period
    rows: list[tuple[int, int, bool, bool]] = []  # (i, j, sensor event, process event)
    survived = 0
    for seed in seeds:
        tuner = run.make_tuner()
        env = MasRukfParallelEnv(
            scenario=cfg,
            action_mode=str(getattr(tuner, "action_mode", "move")),
            obs_history=int(getattr(tuner, "obs_history", 1)),
        )
        obs, infos = env.reset(seed=seed)
        tuner.reset(env)
        last = {}
        while env.agents:
            k = int(env.core.state.k[0])
            v = np.asarray(env.core.state.vscale[0])[k : k + T]  # (T, A): measurement-noise std factor
            w = np.asarray(env.core.state.wscale[0])[k : k + T]  # process-noise std factor
            A = cfg.n_agents  # a factor shared by the agents is stored once
            fv = np.broadcast_to((v**2).mean(axis=0), (A,))
            fw = np.broadcast_to((w**2).mean(axis=0), (A,))
            obs, _, _, _, infos = env.step(tuner.act(obs, infos))
            for n, a in enumerate(infos):
                i, j = (int(c) for c in infos[a]["cell"])
                rows.append((i, j, bool(fv[n] > EVENT), bool(fw[n] > EVENT)))
            last = infos
        survived += not bool(next(iter(last.values()))["diverged"])
    a = np.array(rows, dtype=float)
    calm = (a[:, 2] == 0) & (a[:, 3] == 0)
    lq, lr = np.log10(np.asarray(cfg.grid.q_values)), np.log10(np.asarray(cfg.grid.r_values))
    ratio = lq[a[:, 0].astype(int)] - lr[a[:, 1].astype(int)]
    out = {
        "run": run_dir,
        "label": run.label,
        "task": run.args.scenario,
        "seed": run.args.seed,
        "survived": f"{survived}/{len(seeds)}",
        "calm_q": float(a[calm, 0].mean()),
        "calm_r": float(a[calm, 1].mean()),
        "calm_log_qr": float(ratio[calm].mean()),
        "top_cell_share": Counter(map(tuple, a[:, :2].astype(int).tolist())).most_common(1)[0][1] / len(a),
        "top_cell": Counter(map(tuple, a[:, :2].astype(int).tolist())).most_common(1)[0][0],
    }
    for name, col in (("sensor", 2), ("process", 3)):
        ev = a[:, col] == 1
        if ev.any():
            out[f"{name}_event_q"] = float(a[ev, 0].mean())
            out[f"{name}_event_r"] = float(a[ev, 1].mean())
            out[f"{name}_event_log_qr"] = float(ratio[ev].mean())
    ref = [
        r["rmse"]
        for r in B.load_reference()[0]
        if r["tuner"] == run.label and r["task"] == run.args.scenario and r["train_seed"] == run.args.seed
        and r["condition"] == "train" and r["seed"] in seeds
    ]  # fmt: skip
    out["rmse"] = float(np.nanmean(ref)) if len(ref) == len(seeds) else None
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+")
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--json")
    a = p.parse_args(argv)
    seeds = [B.EVAL_SEED0 + k for k in range(a.seeds)]
    res = []
    for d in a.runs:
        r = behaviour(d, seeds)
        res.append(r)
        print(json.dumps(r), flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
