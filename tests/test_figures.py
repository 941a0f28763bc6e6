"""Figure files: --fig-format png|pdf|svg and --dpi; labels from the windows actually used."""

from __future__ import annotations

import struct

import pytest
from mas_rukf_env.train import selection
from mas_rukf_env.train.evaluate import markdown_table
from mas_rukf_env.train.figures import check_figure_args, figure_path, save_figure


def _png_size(path) -> tuple[int, int]:
    with open(path, "rb") as f:
        head = f.read(24)
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", head[16:24])


def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4, 3))
    ax.plot([0, 1], [1, 0])
    return fig


def test_formats_and_dpi(tmp_path):
    p50, p100 = tmp_path / "a.png", tmp_path / "b.png"
    save_figure(_figure(), str(p50), dpi=50)
    save_figure(_figure(), str(p100), dpi=100)
    assert _png_size(p50) == (200, 150) and _png_size(p100) == (400, 300)
    for fmt, magic in (("pdf", b"%PDF"), ("svg", b"<?xml")):
        a, b = figure_path(str(tmp_path), "x", fmt), figure_path(str(tmp_path), "y", fmt)
        save_figure(_figure(), a)
        save_figure(_figure(), b)
        data = open(a, "rb").read()
        assert data.startswith(magic)
        assert data == open(b, "rb").read(), "no creation date: the same figure gives the same file"
    with pytest.raises(ValueError, match=r"path='.*\.jpg'"):
        save_figure(_figure(), str(tmp_path / "c.jpg"))


def test_figure_args_are_checked():
    check_figure_args("svg", 300)
    with pytest.raises(ValueError, match=r"fig_format='jpg'"):
        check_figure_args("jpg", 100)
    with pytest.raises(ValueError, match=r"dpi=0"):
        check_figure_args("png", 0)


def test_window_labels_follow_the_horizon():
    assert selection.window_labels(50.0) == {
        "all": "0-50 s",
        "fault": "5-15 s",
        "settle": "15-50 s",
        "end": "50 s",
    }
    assert selection.window_labels(5.0) == {
        "all": "0-5 s",
        "fault": "0.5-1.5 s",
        "settle": "1.5-5 s",
        "end": "5 s",
    }


def _agg(scenario: str) -> dict:
    a = {
        "scenario": scenario,
        "condition": "all",
        "tuner": "nominal",
        "family": "baseline",
        "reward_mode": "",
    }
    a.update(train_seeds=0, n=3, survival=1.0, aem_true_peak_fault=0.1, aem_est_50=0.1, rem_est_50=0.1)
    a.update({"return": float("nan"), "cell_mode": "", "wall_s": 0.1})
    for m in ("rmse_0_50_pen", "rmse_5_15_pen", "rmse_15_50_pen"):
        for s in ("iqm", "mean"):
            a[f"{m}_{s}"], a[f"{m}_{s}_lo"], a[f"{m}_{s}_hi"] = 0.05, 0.04, 0.06
        a[f"{m}_seed_min"], a[f"{m}_seed_max"] = 0.05, 0.05
    return a


def test_evaluate_table_labels_its_columns_with_the_windows_used():
    short, full = "default/x [plant__horizon=5.0]", "default/y"
    table = markdown_table(
        [_agg(short), _agg(full)],
        [],
        10.0,
        windows={short: selection.window_labels(5.0), full: selection.window_labels(50.0)},
    )
    headers = [ln for ln in table.splitlines() if ln.startswith("| condition |")]
    assert len(headers) == 2
    by_group = dict(zip(sorted([short, full]), headers))
    h5, h50 = by_group[short], by_group[full]
    assert "RMSE 0-5 s IQM" in h5 and "RMSE 0.5-1.5 s IQM" in h5 and "RMSE 1.5-5 s IQM" in h5
    assert "AEM_est 5 s" in h5 and "15-50" not in h5 and "0-50" not in h5
    assert "RMSE 0-50 s IQM" in h50 and "RMSE 15-50 s IQM" in h50
