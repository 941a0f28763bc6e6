"""The jobs of the benchmark's sweep whose results are not in the shipped reference yet.

The trained run folders of ``benchmarks/suite-v2-sweep.json`` need not outlive the machine that
trained them: once ``mas-rukf benchmark --runs-dir DIR --update-reference`` has written a run's
episodes into ``mas_rukf_env/data/benchmark/rows.csv.gz``, the run is done for the benchmark. This
script lists, per (learner, task), the training seeds the reference has and lacks, and writes a
sweep config of only the missing jobs, so that training resumes where the reference stands, on
any machine:

    python benchmarks/suite_remaining.py                       # the table
    python benchmarks/suite_remaining.py --write runs/suite-remaining.json
    mas-rukf sweep runs/suite-remaining.json --out runs/sweeps --workers 2
"""

from __future__ import annotations

import argparse
import argparse as _ap
import itertools
import json
import os
from collections import defaultdict

from mas_rukf_env.train import benchmark as B
from mas_rukf_env.train import sweep
from mas_rukf_env.train.args import add_dataclass_args, from_namespace
from mas_rukf_env.train.learn.train import TrainArgs, resolve_args
from mas_rukf_env.train.learn.train_base import run_label

HERE = os.path.dirname(os.path.abspath(__file__))


def job_key(job: sweep.Job) -> tuple[list[str], str, int]:
    """The benchmark labels (tabular Q: frozen and online), task and training seed of a train job."""
    p = _ap.ArgumentParser()
    add_dataclass_args(p, TrainArgs)
    args = resolve_args(from_namespace(TrainArgs, p.parse_args(list(job.args))))
    label = run_label(args)
    labels = [f"{label} (frozen)", f"{label} (online)"] if args.algo == "tabular-q" else [label]
    return labels, args.scenario, args.seed


def remaining(config: dict, rows: list[dict]) -> tuple[list[sweep.Job], dict]:
    """The jobs whose every label lacks reference rows for its task and seed, and a summary
    ``{(label, task): {"have": [...], "missing": [...]}}``."""
    have = {(r["tuner"], r["task"], int(r["train_seed"])) for r in rows}
    todo, summary = [], defaultdict(lambda: {"have": [], "missing": []})
    for job in sweep.expand(config):
        labels, task, seed = job_key(job)
        done = all((lb, task, seed) in have for lb in labels)
        for lb in labels:
            summary[(lb, task)]["have" if done else "missing"].append(seed)
        if not done:
            todo.append(job)
    return todo, dict(summary)


def remaining_config(config: dict, todo: list[sweep.Job], source: str) -> dict:
    """A sweep config of the jobs ``todo`` of ``config``: each as a one-point group, so that its
    name (and run folder) is the one it has in ``config``."""
    names = {j.name for j in todo}
    groups = []
    for g in config["groups"]:
        keys = list(g.get("grid", {}))
        for combo in itertools.product(*(g["grid"][k] for k in keys)):
            one = {**g, "grid": {k: [v] for k, v in zip(keys, combo)}}
            if sweep.expand({**config, "groups": [one]})[0].name in names:
                groups.append(one)
    return {**config, "description": f"the jobs of {source} not yet in the reference", "groups": groups}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default=os.path.join(HERE, "suite-v2-sweep.json"))
    p.add_argument("--write", help="write a sweep config of the missing jobs here")
    a = p.parse_args(argv)
    config = sweep.load_config(a.config)
    rows, _ = B.load_reference()
    todo, summary = remaining(config, rows)
    print("| learner | task | seeds in the reference | missing |\n|---|---|---|---|")
    for (label, task), s in summary.items():
        print(f"| {label} | {task} | {s['have'] or '-'} | {s['missing'] or '-'} |")
    print(f"\n{len(todo)} of {len(sweep.expand(config))} jobs to run")
    if a.write and not todo:
        print(f"nothing to write: the reference holds every job of {a.config}")
    elif a.write:
        with open(a.write, "w") as f:
            json.dump(remaining_config(config, todo, os.path.basename(a.config)), f, indent=1)
        print(f"wrote {a.write}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
