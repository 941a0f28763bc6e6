"""The shared fixed-cell scan (selection.scan_jobs / scan_table) and the shared process map."""

from __future__ import annotations

import math

import numpy as np
from mas_rukf_env.train.parallel import pmap
from mas_rukf_env.train.study import evaluate, reproduce, selection


def test_scan_jobs_cover_every_cell_and_seed_in_order() -> None:
    jobs = selection.scan_jobs((2, 3), [7, 9], scenario="s", penalty=1.0)
    assert len(jobs) == 12
    assert [(j["cell"], j["seed"]) for j in jobs[:4]] == [((0, 0), 7), ((0, 0), 9), ((0, 1), 7), ((0, 1), 9)]
    assert jobs[-1] == {"scenario": "s", "penalty": 1.0, "cell": (1, 2), "seed": 9}


def _row(cell, survived, rmse, late=0.1, ret=2.0):
    return {"cell": cell, "survived": float(survived), "rmse_0_50": rmse, "rmse_15_50": late,
            "return": ret, "decisions": 4}  # fmt: skip


ROWS = [
    _row((0, 0), 1, 0.2),
    _row((0, 0), 1, 0.4, ret=6.0),
    _row([0, 1], 1, 0.3),  # a cell as a list (a JSON round trip) counts the same
    _row((0, 1), 0, 9.0, late=float("nan")),  # lost the plant: not in the RMSE means
    _row((1, 0), 0, float("nan")),
    _row((1, 1), 1, float("inf")),  # a survivor without a finite RMSE is left out of the mean
    _row((1, 1), 1, 0.5),
]


def test_scan_table_is_survival_and_the_survivors_mean() -> None:
    t = selection.scan_table(ROWS, (2, 2))
    assert list(t) == ["survival", "rmse_0_50", "rmse_15_50"]
    np.testing.assert_array_equal(t["survival"], [[1.0, 0.5], [0.0, 1.0]])
    np.testing.assert_allclose(t["rmse_0_50"], [[0.3, 0.3], [np.nan, 0.5]])
    np.testing.assert_allclose(t["rmse_15_50"], [[0.1, 0.1], [np.nan, 0.1]])


def test_evaluate_and_reproduce_tabulate_the_scan_alike() -> None:
    """Both commands' scan tables are the shared one (evaluate adds the env's reward)."""
    shape = (2, 2)
    ev = evaluate.scan_table(ROWS, shape)
    ref = selection.scan_table(ROWS, shape)
    for k in ref:
        np.testing.assert_array_equal(ev[k], ref[k])
    np.testing.assert_allclose(ev["reward"][0, 0], (2.0 / 4 + 6.0 / 4) / 2)
    # reproduce lays out, tabulates and ranks its scan with the same functions
    assert reproduce.best_fixed_cell is selection.best_fixed_cell
    assert reproduce.scan_table is selection.scan_table and reproduce.scan_jobs is selection.scan_jobs


def test_pmap_keeps_the_jobs_order_serial_and_in_workers() -> None:
    jobs = [float(k) for k in range(9)]
    want = [math.sqrt(k) for k in jobs]
    assert pmap(math.sqrt, jobs, 1, "serial", bar=False) == want
    assert pmap(math.sqrt, jobs, 2, "pool", bar=False) == want
