"""`mas-rukf headroom`: best constant, hindsight-best constant, baselines, paired differences."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mas_rukf_env.train.cli import main
from mas_rukf_env.train.study.headroom import HeadroomArgs, run_headroom, summarise

SHORT = ("plant__horizon=2.0", "events__event_earliest=0.2", "events__burst_duration=[0.3, 0.6]")


def test_headroom_end_to_end(tmp_path: Path, capsys) -> None:
    out = tmp_path / "hr"
    code = main(
        ["headroom", "--scenarios", "default/process-bursts", "--seeds", "3", "--scan-seeds", "1",
         "--overrides", *SHORT, "--out", str(out)]
    )  # fmt: skip
    assert code == 0
    text = capsys.readouterr().out
    assert "### `default/process-bursts`" in text and "hindsight-best constant" in text
    saved = json.loads((out / "headroom.json").read_text())
    (res,) = saved["results"]
    eps = res["episodes"]
    best = next(k for k in eps if k.startswith("best constant "))
    hind = eps["hindsight-best constant (ceiling of constants)"]
    assert {"aukf", "heuristic (NIS band)", "rukf (untrained, safe)"} <= set(eps)
    assert all(len(v) == 3 for v in eps.values())
    # the hindsight-best cell of an episode is never worse than the best constant cell on it
    assert all(h["rmse_pen"] <= b["rmse_pen"] + 1e-12 for h, b in zip(hind, eps[best]))
    # events happened and their RMSE was measured
    assert res["event_frac"] > 0 and all(np.isfinite(r["rmse_event"]) for r in eps[best])
    summ = {s["tuner"]: s for s in res["summary"]}
    assert summ[best]["gain_vs_ref"] == 0.0 and summ[best]["diff_vs_ref"][0] == 0.0
    x = np.array([r["rmse_pen"] for r in eps["aukf"]])
    ref = np.array([r["rmse_pen"] for r in eps[best]])
    assert summ["aukf"]["gain_vs_ref"] == pytest.approx(1 - x.mean() / ref.mean())
    assert (out / "headroom.md").read_text().count("| best constant") == 1


def test_summarise_paired_difference() -> None:
    rows = lambda v: [{"rmse_pen": a, "rmse_event_pen": 2 * a, "survived": 1.0} for a in v]  # noqa: E731
    s = {r["tuner"]: r for r in summarise({"ref": rows([1.0, 2.0, 3.0]), "x": rows([0.5, 1.0, 1.5])}, "ref")}
    assert s["x"]["gain_vs_ref"] == pytest.approx(0.5) and s["x"]["event_gain_vs_ref"] == pytest.approx(0.5)
    assert s["x"]["diff_vs_ref"][0] == pytest.approx(-1.0)
    assert s["x"]["diff_vs_ref"][1] <= -1.0 <= s["x"]["diff_vs_ref"][2] < 0


def test_headroom_rejects_unknown_scenarios(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown scenario 'default/nope'"):
        run_headroom(HeadroomArgs(scenarios=("default/nope",), out=str(tmp_path)))


def test_docs_section_is_replaced_not_appended(tmp_path: Path) -> None:
    from mas_rukf_env.train.study.headroom import BEGIN, END, docs_block

    doc = tmp_path / "results.md"
    doc.write_text("# Results\n\nkept text\n")
    args = HeadroomArgs(
        scenarios=("default/uncertain-dynamics",), seeds=1, scan_seeds=1, overrides=("plant__horizon=1.0",),
        out=str(tmp_path / "o"), docs=True, docs_path=str(doc),
    )  # fmt: skip
    run_headroom(args)
    run_headroom(args)
    text = doc.read_text()
    assert text.startswith("# Results\n\nkept text\n") and text.count(BEGIN) == text.count(END) == 1
    block = docs_block(str(doc))
    assert "`mas-rukf headroom --scenarios default/uncertain-dynamics --seeds 1 --scan-seeds 1" in block
    assert "### `default/uncertain-dynamics`" in block
