"""Saving figures: one format (``--fig-format png|pdf|svg``) and resolution (``--dpi``) for every
figure a command writes (``mas-rukf reproduce``, ``mas-rukf evaluate``)."""

from __future__ import annotations

import os
from typing import Any

__all__ = [
    "DEFAULT_DPI",
    "FIG_FORMATS",
    "GRID_Q_LABEL",
    "GRID_R_LABEL",
    "check_figure_args",
    "empty_panel",
    "figure_path",
    "legend_if_any",
    "save_figure",
]

FIG_FORMATS = ("png", "pdf", "svg")
DEFAULT_DPI = 150

# the axes of a (Q, R) grid heatmap: the scales are plain numbers multiplying the shapes
GRID_Q_LABEL = "q (Q = q Q_shape; a scale, no unit)"
GRID_R_LABEL = "r (R = r R_shape; a scale, no unit)"

# no creation date in vector files, so that the same figure gives the same bytes
_METADATA: dict[str, dict[str, Any]] = {"pdf": {"CreationDate": None}, "svg": {"Date": None}, "png": {}}


def check_figure_args(fig_format: str, dpi: int) -> None:
    """``ValueError`` naming the argument for an unknown format or a non-positive dpi."""
    if fig_format not in FIG_FORMATS:
        raise ValueError(f"fig_format={fig_format!r}: must be one of {list(FIG_FORMATS)}")
    if isinstance(dpi, bool) or not isinstance(dpi, int) or not 10 <= dpi <= 2400:
        raise ValueError(f"dpi={dpi!r}: must be an integer in [10, 2400]")


def figure_path(folder: str, stem: str, fig_format: str) -> str:
    """``folder/stem.fig_format``."""
    return os.path.join(folder, f"{stem}.{fig_format}")


def save_figure(fig: Any, path: str, dpi: int = DEFAULT_DPI) -> None:
    """Save a matplotlib figure in the format of ``path``'s extension (raster parts of a PDF or
    SVG at ``dpi``) and close it."""
    fmt = os.path.splitext(path)[1].lstrip(".").lower()
    if fmt not in FIG_FORMATS:
        raise ValueError(f"path={path!r}: the extension must be one of {list(FIG_FORMATS)}")
    import matplotlib
    import matplotlib.pyplot as plt

    # a fixed salt for the SVG's element ids (random by default)
    with matplotlib.rc_context({"svg.hashsalt": "mas-rukf-env"}):
        fig.savefig(path, dpi=dpi, format=fmt, metadata=_METADATA[fmt])

    plt.close(fig)


def empty_panel(ax: Any, message: str) -> None:
    """Say in the panel that it has nothing to show (``message``), instead of an empty frame."""
    ax.text(0.5, 0.5, message, transform=ax.transAxes, ha="center", va="center", fontsize=9, color="0.35")
    ax.set_xticks([])
    ax.set_yticks([])


def legend_if_any(ax: Any, **kwargs: Any) -> None:
    """``ax.legend(**kwargs)`` if anything in ``ax`` has a label (matplotlib warns otherwise)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kwargs)
