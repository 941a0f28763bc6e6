"""Figure files: --fig-format png|pdf|svg and --dpi; labels from the windows actually used."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from mas_rukf_env.train.study import selection
from mas_rukf_env.train.study.evaluate import markdown_table
from mas_rukf_env.train.study.figures import check_figure_args, figure_path, save_figure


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


# ---------------------------------------------------------------------------------------------
# what the figures show: every axis labelled, a panel with nothing to show says so, no warnings


@pytest.fixture
def captured(monkeypatch):
    """The figures that reproduce's and evaluate's figure functions would save, kept open."""
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt
    from mas_rukf_env.train.study import eval_figures, reproduce_figures

    figs: list = []
    for mod in (reproduce_figures, eval_figures):
        monkeypatch.setattr(mod, "save_figure", lambda fig, path, dpi=150: figs.append(fig))
    yield figs
    for f in figs:
        plt.close(f)


def _assert_labelled(fig) -> None:
    """Every y axis of the first column and every x axis of the last row has a label (shared axes
    show theirs there), and so does every colorbar (no subplot spec)."""
    for ax in fig.axes:
        spec = ax.get_subplotspec()
        if spec is None or spec.is_first_col():
            assert ax.get_ylabel().strip(), f"{ax.get_title()!r}: no y label"
        if spec is not None and spec.is_last_row():
            assert ax.get_xlabel().strip(), f"{ax.get_title()!r}: no x label"


def _panel_texts(ax) -> list[str]:
    return [t.get_text() for t in ax.texts]


def _series(n: int, rng, stop: int | None = None) -> dict:
    m = n if stop is None else stop
    t = (np.arange(n) * 0.05)[:m]
    return {
        "t": t.tolist(),
        **{k: (0.1 + rng.random(m)).tolist() for k in ("aem", "rem", "aem_true", "rem_true", "rmse")},
        **{k: rng.normal(size=(m, 6, 2)).tolist() for k in ("e_est", "e_true", "e_track")},
    }


def _drawn_lines(ax) -> list[str]:
    return [ln.get_label() for ln in ax.get_lines() if len(ln.get_xdata()) > 1]


def test_reproduce_figures_label_every_axis_and_draw_at_most_six_lines(captured):
    import warnings

    from mas_rukf_env.train.study import reproduce
    from mas_rukf_env.train.study.figures import MAX_LINES

    rng = np.random.default_rng(0)
    names = list(reproduce.ESTIMATORS)
    kept = {"rukf", "best-fixed", "heuristic"}
    many = {"nominal", "oracle", "best-fixed", "sage-husa", "vb-akf", "rukf", "heuristic", "tabular-q"}
    series = {e: _series(200, rng, None if e in kept else 150) for e in names}
    crowded = {e: _series(200, rng, None if e in many else 150) for e in names}
    cfg = __import__("mas_rukf_env").get_scenario("default/uncertain-dynamics")
    scan = {"rmse": rng.random(cfg.grid.shape) + 0.01, "survival": rng.random(cfg.grid.shape)}
    scan["rmse"][0, 0] = np.nan  # a cell where no seed survived
    highlight = ("aukf", "rukf", "best-fixed")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        reproduce.fig_errors(series["rukf"], "fig4", "x.png")
        reproduce.fig_metrics(series, "fig5", "x.png", highlight=highlight)
        reproduce.fig_scan(scan, cfg, "scan", "x.png")
        reproduce.fig_metrics({}, "fig5, nothing recorded", "x.png")
        reproduce.fig_metrics(crowded, "fig5, eight kept the plant", "x.png", highlight=highlight)
        reproduce.fig_errors({**series["rukf"], "e_est": rng.normal(size=(200, 9, 2)).tolist()}, "9", "x.png")
    fig4, fig5, fig_scan, empty, fig5_crowded, fig4_nine = captured
    for f in (fig4, fig5, fig_scan, fig5_crowded):
        _assert_labelled(f)
    assert [ax.get_ylabel() for ax in fig5.axes] == ["AEM_est (m)", "REM_est (m)", "AEM_true (m)", "RMSE (m)"]
    # the position's x and y, in metres, not "component 1/2"
    assert [ax.get_ylabel()[-7:] for ax in fig4.axes[:2]] == [", x (m)", ", y (m)"]
    assert all(ax.get_ylabel().endswith("(m)") and "component" not in ax.get_title() for ax in fig4.axes)
    assert [ax.get_ylabel() for ax in fig_scan.axes[2:]] == [
        "log10(RMSE / 1 m)",
        "fraction of the scan's seeds (0-1)",
    ]
    for ax in fig5.axes:
        # the three highlighted and the one other that kept the plant; the rest only as crosses
        assert _drawn_lines(ax) == ["aukf", "rukf", "best-fixed", "heuristic"]
        assert not ax.collections  # no band: nothing left over
    for ax in fig5_crowded.axes:
        # 3 highlighted + 3 of the other 6 that kept the plant as lines, the other 3 as one band
        assert _drawn_lines(ax) == ["aukf", "rukf", "best-fixed", "nominal", "oracle", "sage-husa"]
        assert len(ax.collections) == 1
    (legend,) = fig5_crowded.legends  # one legend, below the panels, none on the data
    labels = [t.get_text() for t in legend.get_texts()]
    assert "min-max of vb-akf, heuristic, tabular-q (kept the plant)" in labels
    assert all(ax.get_legend() is None for f in (fig4, fig5, fig5_crowded) for ax in f.axes)
    assert len(fig4.legends) == 1
    # 9 agents: 6 lines and one band for agents 7-9
    assert len(_drawn_lines(fig4_nine.axes[0])) == MAX_LINES and len(fig4_nine.axes[0].collections) == 1
    assert all("no estimator recorded a series" in _panel_texts(ax) for ax in empty.axes)
    # the scan's numbers read on their cells: dark text on viridis' yellow end, light on its purple
    ax = fig_scan.axes[1]
    im = ax.images[0]
    for text in ax.texts:
        x, y = text.get_position()
        value = im.get_array()[round(y), round(x)]
        want = "k" if value > 0.7 else "w" if value < 0.3 else text.get_color()
        assert text.get_color() == want, (value, text.get_color())
    assert "—" in _panel_texts(fig_scan.axes[0])


def test_evaluate_figures_say_when_a_panel_is_empty_without_warnings(captured, tmp_path):
    import warnings

    from mas_rukf_env.train.study import eval_figures

    run = tmp_path / "ppo@0"
    (run / "monitor").mkdir(parents=True)
    (run / "monitor" / "0.monitor.csv").write_text(
        '#{"t_start": 0}\nr,l,t\n' + "".join(f"{-k},{50},{k}\n" for k in range(1, 30))
    )
    bare = tmp_path / "bare@0"
    bare.mkdir()
    rows = [
        {"scenario": "g", "tuner": "rukf", "condition": "train", "rmse_0_50_pen": 0.05,
         "rmse_0_50": 0.05, "return": float("nan"), "survived": 1.0}
    ]  # fmt: skip
    agg = {"scenario": "g", "condition": "train", "tuner": "rukf", "survival": 1.0}
    agg.update(rmse_0_50_pen_iqm=0.05, rmse_0_50_pen_iqm_lo=0.04, rmse_0_50_pen_iqm_hi=0.06)
    agg.update(rmse_0_50_pen_mean=0.05)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        eval_figures.fig_learning_curves([str(run)], ["ppo@0"], "x.png")
        eval_figures.fig_learning_curves([str(bare)], ["bare@0"], "x.png")
        eval_figures.fig_return_vs_rmse(rows, "g", "x.png")
        eval_figures.fig_bars([agg], "g", ("train", "test"), 10.0, "x.png")
        eval_figures.fig_profiles(rows, "g", 10.0, "x.png")
    curves, bare_curves, ret, bars, _ = captured
    for f in captured:
        _assert_labelled(f)
    assert [ax.get_ylabel() for ax in curves.axes] == [
        "training reward per decision (no unit)",
        "true position RMSE (m), diverged = penalty",
    ]
    assert not _panel_texts(curves.axes[0])  # the training curve is drawn
    assert any("no evaluations during training" in t for t in _panel_texts(curves.axes[1]))
    assert any("no training episodes finished" in t for t in _panel_texts(bare_curves.axes[0]))
    assert any("no surviving episode with an env return" in t for t in _panel_texts(ret.axes[0]))
    assert ret.axes[0].get_legend() is None and curves.axes[1].get_legend() is None
    assert "no episodes in condition 'test'" in _panel_texts(bars.axes[1])
    assert "no episodes in condition 'all'" in _panel_texts(bars.axes[2])


def test_cell_text_reads_on_its_colour():
    import matplotlib
    from mas_rukf_env.train.study.figures import text_color

    viridis = matplotlib.colormaps["viridis"]
    assert text_color(viridis(1.0)) == "k" and text_color(viridis(0.0)) == "w"  # yellow, purple
    assert text_color((1, 1, 1, 1)) == "k" and text_color((0, 0, 0, 1)) == "w"


def test_a_crowded_panel_draws_six_lines_and_a_band(monkeypatch):
    from mas_rukf_env.train.study import eval_figures
    from mas_rukf_env.train.study.figures import MAX_LINES, split_lines

    assert split_lines(["c", "a", "b"], {"a": 0, "b": 1, "c": 2}.get) == (["c", "a", "b"], [])
    many = [f"t{k}" for k in range(9)]
    assert split_lines(many, lambda n: -int(n[1:])) == (many[3:], many[:3])  # lowest rank drawn, order kept
    figs = []
    monkeypatch.setattr(eval_figures, "save_figure", lambda fig, path, dpi=0: figs.append(fig))
    tuners = ["ppo-shared", "tabular-q (frozen)", "best-fixed 1,2", "hindsight-best fixed (ceiling)", "nominal",
              "oracle", "heuristic", "aukf", "sage-husa", "vb-akf"]  # fmt: skip
    rng = np.random.default_rng(0)
    rows = [
        {"scenario": "g", "tuner": t, "rmse_0_50_pen": float(v)}
        for t in tuners
        for v in rng.uniform(0.02, 0.2, 6)
    ]
    eval_figures.fig_profiles(rows, "g", 10.0, "unused.png")
    (fig,) = figs
    ax = fig.axes[0]
    assert [ln.get_label() for ln in ax.get_lines()] == tuners[:MAX_LINES]
    (band,) = ax.collections  # the other 4 baselines as one range
    assert band.get_label().replace("\n", " ").startswith("4 other baselines (range): heuristic, aukf")
    fig.canvas.draw()
    assert ax.get_legend().get_window_extent().x0 >= ax.get_window_extent().x1  # right of the data


def test_scan_numbers_are_black_on_light_cells(monkeypatch):
    from types import SimpleNamespace

    from mas_rukf_env.train.study import eval_figures
    from mas_rukf_env.train.study.figures import text_color

    figs = []
    monkeypatch.setattr(eval_figures, "save_figure", lambda fig, path, dpi=0: figs.append(fig))
    data = np.linspace(0.0, 1.0, 16).reshape(4, 4)
    scan = {"reward": data, "rmse_0_50": data, "survival": np.ones((4, 4))}
    cfg = SimpleNamespace(
        grid=SimpleNamespace(q_values=[1e-4, 1e-3, 1e-2, 1e-1], r_values=[1e-3, 3e-3, 1e-2, 3e-2]),
        plant=SimpleNamespace(horizon=2.0),
    )
    eval_figures.fig_scan(scan, cfg, (1, 2), {"ppo-shared": "1,3"}, "t", "unused.png")
    (fig,) = figs
    heatmaps, bars = fig.axes[:2], fig.axes[2:]
    assert [b.get_ylabel() for b in bars] == ["reward per decision (no unit)", "RMSE (m)"]  # labelled
    for ax in heatmaps:
        im = ax.images[0]
        texts = [t for t in ax.texts if t.get_text()]
        assert len(texts) == 16
        for t in texts:
            j, i = (round(c) for c in t.get_position())
            assert t.get_color() == text_color(im.cmap(im.norm(data[i, j])))
        assert {t.get_color() for t in texts} == {"k", "w"}
