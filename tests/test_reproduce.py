"""`mas-rukf reproduce` end to end on a tiny budget, and its statistics."""

from __future__ import annotations

import json
import os

import numpy as np
from mas_rukf_env.train.cli import main
from mas_rukf_env.train.study.reproduce import bootstrap_ci


def test_reproduce_tiny_budget_writes_every_figure_and_table(tmp_path):
    out = tmp_path / "rep"
    rc = main(
        [
            "reproduce",
            "--seeds",
            "2",
            "--scan-seeds",
            "1",
            "--train-episodes",
            "1",
            "--workers",
            "1",
            "--faults",
            "uncertain-dynamics",
            "comm-uncertainty",
            "comm-delay",
            "--families",
            "default",
            "--estimators",
            "nominal",
            "aukf",
            "best-fixed",
            "rukf-safe",  # the old name of rukf: still accepted
            "heuristic",
            "tabular-q",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    names = set(os.listdir(out))
    for f in (
        "fig3_default_aukf.png",
        "fig4_default_rukf.png",
        "fig5_default_uncertain-dynamics.png",
        "fig6_default_comm-uncertainty.png",
        "fig7_default_comm-delay.png",
        "table.md",
        "summary.csv",
        "runs.csv",
        "summary.json",
    ):
        assert f in names, f
    for fault in ("uncertain-dynamics", "comm-uncertainty", "comm-delay"):
        assert f"scan_default_{fault}.png" in names
    summary = json.loads((out / "summary.json").read_text())
    rows = {(a["scenario"], a["estimator"]): a for a in summary["aggregate"]}
    # the mis-specified nominal UKF loses the plant; the safe RUKF keeps it
    assert rows[("default/uncertain-dynamics", "nominal")]["survived"] == 0.0
    assert rows[("default/uncertain-dynamics", "rukf")]["survived"] == 1.0
    # the whole-episode RMSE first, then the fault window, then after settling; the peak true AEM
    header = (out / "table.md").read_text().splitlines()[0]
    assert header.index("RMSE 0-50") < header.index("RMSE 5-15") < header.index("RMSE 15-50")
    assert "peak AEM_true" in header
    r = rows[("default/uncertain-dynamics", "rukf")]
    assert 0.0 < r["rmse_0_50"] and 0.0 < r["rmse_5_15"] and r["aem_true_peak"] > 0.0


def test_reproduce_is_deterministic(tmp_path):
    args = [
        "reproduce",
        "--seeds",
        "1",
        "--scan-seeds",
        "1",
        "--train-episodes",
        "1",
        "--workers",
        "1",
        "--faults",
        "uncertain-dynamics",
        "--families",
        "default",
        "--estimators",
        "best-fixed",
        "rukf",
    ]
    outs = []
    for k in range(2):
        assert main([*args, "--out", str(tmp_path / f"r{k}")]) == 0
        rows = (tmp_path / f"r{k}" / "runs.csv").read_text().splitlines()
        # drop the wall-time columns, which vary
        head = rows[0].split(",")
        keep = [i for i, h in enumerate(head) if h not in ("wall_s", "ms_per_sim_s")]
        outs.append([[r.split(",")[i] for i in keep] for r in rows])
    assert outs[0] == outs[1]


def test_bootstrap_ci_covers_known_mean():
    rng = np.random.default_rng(0)
    hits = 0
    for k in range(200):
        x = rng.normal(1.0, 2.0, size=30)
        _, lo, hi = bootstrap_ci(x, n_boot=500, seed=k)
        hits += lo <= 1.0 <= hi
    assert 0.88 <= hits / 200 <= 0.99
    mean, lo, hi = bootstrap_ci(np.array([np.nan, 2.0, 4.0]))
    assert mean == 3.0 and lo >= 2.0 and hi <= 4.0
