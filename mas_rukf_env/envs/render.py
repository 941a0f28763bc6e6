"""Frames of one scenario of a :class:`~mas_rukf_env.envs.base.TuningCore` batch.

``"rgb_array"``: an ``(H, W, 3)`` uint8 image drawn with matplotlib's Agg canvas: true agent
positions, the leader x0 and its circle, each agent's output estimate with its 2-sigma position
covariance ellipse, the communication graph, and a panel with each agent's grid cell (filled) and
probe cell (hollow) on the C x D grid; with noise events (:class:`~mas_rukf_env.config.EventsConfig`)
a timeline below that shades, per agent, the steps in which an event scaled its measurement or
process noise (darker: a larger variance factor), marks the current time, and rings the agents
that are under an event now. ``"ansi"``: a text table (with an ``event`` column). ``"human"``: the rgb frame in a
matplotlib window when a display and an interactive backend exist, else a no-op with one warning.
"""

from __future__ import annotations

import math
import os
import sys
import warnings
from typing import TYPE_CHECKING, Any

import numpy as np

from ..config import as_array
from ..core import grid as G
from ..core import metrics as M
from ..core.layout import OUT

if TYPE_CHECKING:
    from .base import TuningCore

__all__ = ["RENDER_MODES", "Renderer", "check_render_mode", "render_ansi", "render_rgb"]

RENDER_MODES = ("human", "rgb_array", "ansi")
_HUMAN_WARNED = False
_NON_INTERACTIVE = {
    "agg",
    "pdf",
    "ps",
    "svg",
    "pgf",
    "cairo",
    "template",
    "module://matplotlib_inline.backend_inline",
}


def check_render_mode(render_mode: str | None) -> str | None:
    if render_mode is not None and (not isinstance(render_mode, str) or render_mode not in RENDER_MODES):
        raise ValueError(f"render_mode={render_mode!r}: must be None or one of {list(RENDER_MODES)}")
    return render_mode


def _finite(v: np.ndarray, bound: float) -> np.ndarray:
    return np.clip(np.nan_to_num(v, nan=0.0, posinf=bound, neginf=-bound), -bound, bound)


def _tick(v: float) -> str:
    return f"{v:.0e}".replace("e-0", "e-").replace("e+0", "e")


def event_factors(st: Any, b: int) -> np.ndarray:
    """``(N, A)`` variance factor of the noise events of scenario ``b`` over the whole episode:
    the larger of the measurement's and the process noise's squared std multipliers (1: none)."""
    vs, ws = st.vscale[b], st.wscale[b]
    n = max(vs.shape[0], ws.shape[0])
    A = st.x.shape[1]
    return np.maximum(np.broadcast_to(vs, (n, A)), np.broadcast_to(ws, (n, A))) ** 2


def _event_now(st: Any, b: int) -> tuple[np.ndarray, np.ndarray]:
    """The current step's ``(A,)`` variance factors of the measurement and the process noise."""
    A = st.x.shape[1]
    out = []
    for s in (st.vscale[b], st.wscale[b]):
        k = min(int(st.k[b]), s.shape[0] - 1)
        out.append(np.broadcast_to(s[k] if s.shape[0] > 1 else s[0], (A,)) ** 2)
    return out[0], out[1]


def _draw_events(core: TuningCore, b: int, ax: Any) -> None:
    """The timeline of the noise events (agents x time) with the current time."""
    cfg = core.cfg
    f = np.log10(event_factors(core.state, b))  # (N, A)
    N, A = f.shape
    chunk = max(1, N // 500)
    n = (N // chunk) * chunk
    img = f[:n].reshape(-1, chunk, A).max(axis=1).T  # (A, columns): the strongest event in a column
    top = max(1.0, float(img.max()))
    ax.imshow(
        img, aspect="auto", cmap="Reds", vmin=0.0, vmax=top, origin="lower",
        extent=(0.0, n * cfg.plant.dt, -0.5, A - 0.5), interpolation="nearest",
    )  # fmt: skip
    t = float(core.state.k[b]) * cfg.plant.dt
    ax.axvline(t, color="k", lw=1.0)
    ax.set_yticks(range(A), [str(a) for a in range(A)], fontsize=6)
    ax.set_ylabel("agent", fontsize=7)
    ax.set_xlabel(f"t (s); shaded: noise events, log10 variance factor up to {top:.1f}", fontsize=7)
    ax.tick_params(labelsize=6)


def draw(core: TuningCore, b: int, fig: Any) -> None:
    """Draw scenario ``b`` of ``core`` onto a matplotlib figure (cleared first)."""
    from matplotlib.patches import Circle, Ellipse

    cfg = core.cfg
    st = core.state
    A = core.n_agents
    C, D = core.grid_shape
    bound = 1.5 * cfg.plant.divergence_bound
    t = float(st.k[b]) * cfg.plant.dt
    x0 = M.leader(np.array(t))[0]
    x = _finite(st.x[b, :, :2], bound)
    xh = _finite(st.xf[b, :, OUT, :2], bound)
    P = st.Pf[b, :, OUT, :2, :2]
    colors = [f"C{a % 10}" for a in range(A)]

    fig.clear()
    events = cfg.events.enabled
    if events:
        gs = fig.add_gridspec(
            2, 2, width_ratios=(2.2, 1.0), height_ratios=(4.0, 1.0), wspace=0.25, hspace=0.45,
            left=0.06, right=0.97, bottom=0.1, top=0.9,
        )  # fmt: skip
        _draw_events(core, b, fig.add_subplot(gs[1, :]))
    else:
        gs = fig.add_gridspec(
            1, 2, width_ratios=(2.2, 1.0), wspace=0.25, left=0.06, right=0.97, bottom=0.12, top=0.88
        )
    ax = fig.add_subplot(gs[0, 0])
    axg = fig.add_subplot(gs[0, 1])

    # plant view: graph edges, leader, agents, estimates with 2-sigma ellipses
    adj = as_array(cfg.graph.adjacency)
    bl = as_array(cfg.graph.leader_gains)
    for i in range(A):
        for j in range(i + 1, A):
            if adj[i, j] > 0:
                ax.plot([x[i, 0], x[j, 0]], [x[i, 1], x[j, 1]], color="0.75", lw=0.8, zorder=1)
        if bl[i] > 0:
            ax.plot([x[i, 0], x0[0]], [x[i, 1], x0[1]], color="0.6", lw=0.8, ls="--", zorder=1)
    ax.add_patch(Circle((0.0, 0.0), 0.5, fill=False, color="k", lw=0.6, ls=":", zorder=0))
    ax.plot([x0[0]], [x0[1]], marker="*", ms=14, color="k", zorder=4, label="leader $x_0$")
    if events:
        fv, fw = _event_now(st, b)
        for ae in np.flatnonzero((fv != 1.0) | (fw != 1.0)):
            ax.plot([x[ae, 0]], [x[ae, 1]], "o", ms=13, mfc="none", mec="red", mew=1.4, zorder=3)
        ax.plot([], [], "o", mfc="none", mec="red", label="under a noise event")
    for a in range(A):
        ax.plot([x[a, 0]], [x[a, 1]], "o", ms=7, color=colors[a], zorder=3)
        ax.plot([xh[a, 0]], [xh[a, 1]], "x", ms=7, mew=1.6, color=colors[a], zorder=3)
        ax.annotate(str(a), (x[a, 0], x[a, 1]), textcoords="offset points", xytext=(5, 4), fontsize=7)
        Pa = P[a]
        if np.all(np.isfinite(Pa)):
            w, v = np.linalg.eigh(0.5 * (Pa + Pa.T))
            w = np.maximum(w, 0.0)
            if w[-1] > 0:
                ang = math.degrees(math.atan2(v[1, -1], v[0, -1]))
                ax.add_patch(
                    Ellipse(
                        (xh[a, 0], xh[a, 1]),
                        4.0 * math.sqrt(w[-1]),
                        4.0 * math.sqrt(w[0]),
                        angle=ang,
                        fill=False,
                        color=colors[a],
                        lw=0.9,
                        alpha=0.8,
                        zorder=2,
                    )
                )
    pts = np.concatenate([x, xh, x0[None], [[-0.6, -0.6], [0.6, 0.6]]])
    lo, hi = pts.min(0), pts.max(0)
    c = 0.5 * (lo + hi)
    half = 0.5 * float(np.max(hi - lo)) * 1.15 + 0.1
    ax.set_xlim(c[0] - half, c[0] + half)
    ax.set_ylim(c[1] - half, c[1] + half)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("$x_1$ (m)", fontsize=8)
    ax.set_ylabel("$x_2$ (m)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.plot([], [], "o", color="0.3", label="true")
    ax.plot([], [], "x", color="0.3", label=r"estimate, $2\sigma$")
    ax.legend(loc="upper right", fontsize=6, framealpha=0.7)

    # grid view: output cells (filled) and probe cells (hollow)
    for i in range(C + 1):
        axg.axhline(i - 0.5, color="0.8", lw=0.8)
    for j in range(D + 1):
        axg.axvline(j - 0.5, color="0.8", lw=0.8)
    i0, j0 = cfg.grid.init_cell
    axg.add_patch(Circle((j0, i0), 0.45, fill=False, color="0.85", lw=0.6))
    if core.action_mode == "continuous":
        step = np.where(core._log_step > 0, core._log_step, 1.0)
        pos = (core.log_scales[b] - core._lo) / step
        ppos = (core.probe_log_scales[b] - core._lo) / step
    else:
        pos = core.cells[b].astype(np.float64)
        ppos = core.probe_cells[b].astype(np.float64)
    phase = 2 * np.pi * np.arange(A) / max(A, 1)
    off = 0.22 * np.stack([np.sin(phase), np.cos(phase)], -1) if A > 1 else np.zeros((A, 2))
    for a in range(A):
        axg.plot(
            [ppos[a, 1] + off[a, 1]], [ppos[a, 0] + off[a, 0]], "s", ms=8, mfc="none", mec=colors[a], mew=1.0
        )
        axg.plot([pos[a, 1] + off[a, 1]], [pos[a, 0] + off[a, 0]], "o", ms=6, color=colors[a])
    axg.set_xlim(-0.5, D - 0.5)
    axg.set_ylim(-0.5, C - 0.5)
    axg.set_xticks(range(D), [_tick(v) for v in cfg.grid.r_values], fontsize=6)
    axg.set_yticks(range(C), [_tick(v) for v in cfg.grid.q_values], fontsize=6)
    axg.set_xlabel("R scale (index j)", fontsize=8)
    axg.set_ylabel("Q scale (index i)", fontsize=8)
    axg.set_aspect("equal", adjustable="box")
    axg.set_title("cells (o) / probes (□)", fontsize=8)

    status = f"diverged at {float(st.t_div[b]):.2f} s" if bool(st.diverged[b]) else "running"
    fig.suptitle(
        f"{cfg.name} [{cfg.tuning.mode}, {core.action_mode}]  t = {t:.2f} s  "
        f"period {int(core.periods[b])}/{core.episode_length}  {status}",
        fontsize=9,
    )


class Renderer:
    """Keeps one Agg figure (and, in ``"human"`` mode, one window) per environment."""

    def __init__(self, render_mode: str | None, size: tuple[int, int] = (720, 400), dpi: int = 100) -> None:
        self.render_mode = check_render_mode(render_mode)
        if self.render_mode in ("rgb_array", "human"):
            from .._extras import require

            require(f"render_mode={self.render_mode!r}", ["plots"], ["matplotlib"])
        self.size = size
        self.dpi = dpi
        self._fig: Any = None
        self._canvas: Any = None
        self._window: Any = None
        self._human_ok: bool | None = None

    def render(self, core: TuningCore, b: int = 0) -> np.ndarray | str | None:
        if self.render_mode is None:
            return None
        if self.render_mode == "ansi":
            return render_ansi(core, b)
        if self.render_mode == "rgb_array":
            return self.rgb(core, b)
        self._show(core, b)
        return None

    def rgb(self, core: TuningCore, b: int = 0) -> np.ndarray:
        if self._fig is None:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            self._fig = Figure(figsize=(self.size[0] / self.dpi, self.size[1] / self.dpi), dpi=self.dpi)
            self._canvas = FigureCanvasAgg(self._fig)
        draw(core, b, self._fig)
        self._canvas.draw()
        return np.asarray(self._canvas.buffer_rgba())[..., :3].copy()

    def _show(self, core: TuningCore, b: int) -> None:
        global _HUMAN_WARNED
        if self._human_ok is None:
            self._human_ok = _display_available()
        if not self._human_ok:
            if not _HUMAN_WARNED:
                warnings.warn(
                    "render_mode='human': no display or interactive matplotlib backend; "
                    "rendering is a no-op (use render_mode='rgb_array')",
                    stacklevel=3,
                )
                _HUMAN_WARNED = True
            return
        import matplotlib.pyplot as plt

        frame = self.rgb(core, b)
        if self._window is None:
            fig = plt.figure("mas_rukf_v0", figsize=(self.size[0] / self.dpi, self.size[1] / self.dpi))
            ax = fig.add_axes((0, 0, 1, 1))
            ax.axis("off")
            self._window = (fig, ax.imshow(frame))
        else:
            self._window[1].set_data(frame)
        plt.pause(1.0 / 10)

    def close(self) -> None:
        if self._window is not None:
            import matplotlib.pyplot as plt

            plt.close(self._window[0])
            self._window = None
        self._fig = None
        self._canvas = None


def _display_available() -> bool:
    if not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") or sys.platform in ("darwin", "win32")
    ):
        return False
    try:
        import matplotlib.pyplot as plt

        return plt.get_backend().lower() not in _NON_INTERACTIVE
    except Exception:  # a broken GUI toolkit: fall back to the no-op
        return False


def render_rgb(core: TuningCore, b: int = 0) -> np.ndarray:
    """One ``(H, W, 3)`` uint8 frame of scenario ``b`` (a fresh figure; see :class:`Renderer`)."""
    return Renderer("rgb_array").rgb(core, b)


def _event_label(fv: float, fw: float) -> str:
    """``R x31.6`` / ``Q x100`` (the variance factors now), ``-`` without an event."""
    parts = [f"{n} x{f:.3g}" for n, f in (("R", fv), ("Q", fw)) if f != 1.0]
    return " ".join(parts) if parts else "-"


def render_ansi(core: TuningCore, b: int = 0) -> str:
    """A text table of scenario ``b``: per agent its cell, probe, NIS and errors."""
    cfg = core.cfg
    st = core.state
    t = float(st.k[b]) * cfg.plant.dt
    x0 = M.leader(np.array(t))[0]
    status = f"DIVERGED at {float(st.t_div[b]):.2f} s" if bool(st.diverged[b]) else "running"
    lines = [
        f"mas_rukf_v0 | {cfg.name} | {cfg.tuning.mode}/{core.action_mode} | t = {t:.2f} s | "
        f"period {int(core.periods[b])}/{core.episode_length} | {status}",
        f"{'agent':>5} {'cell':>7} {'log10 q':>8} {'log10 r':>8} {'probe':>7} {'move':>5} "
        f"{'NIS':>8} {'|x-xh|':>8} {'|x-x0|':>8} {'reward':>9} {'event':>12}",
    ]
    fv, fw = _event_now(st, b)
    for a in range(core.n_agents):
        i, j = core.cells[b, a]
        pi, pj = core.probe_cells[b, a]
        m = int(core.probe_moves[b, a])
        err = float(np.linalg.norm(st.x[b, a, :2] - st.xf[b, a, OUT, :2]))
        trk = float(np.linalg.norm(st.x[b, a, :2] - x0))
        lines.append(
            f"{a:>5} {f'({i},{j})':>7} {core.log_scales[b, a, 0]:>8.2f} {core.log_scales[b, a, 1]:>8.2f} "
            f"{f'({pi},{pj})':>7} {G.MOVE_NAMES[m] if m >= 0 else '-':>5} "
            f"{core.last_nis[b, a, OUT]:>8.3g} {err:>8.3g} {trk:>8.3g} {core.last_reward[b, a]:>9.3g} "
            f"{_event_label(float(fv[a]), float(fw[a])):>12}"
        )
    return "\n".join(lines)
