"""Saving figures: one format (``--fig-format png|pdf|svg``) and resolution (``--dpi``) for every
figure a command writes (``mas-rukf reproduce``, ``mas-rukf evaluate``)."""

from __future__ import annotations

import os
import textwrap
from collections.abc import Callable, Sequence
from typing import Any

__all__ = [
    "DEFAULT_DPI",
    "FIG_FORMATS",
    "GRID_Q_LABEL",
    "GRID_R_LABEL",
    "MAX_LINES",
    "check_figure_args",
    "empty_panel",
    "figure_path",
    "legend_if_any",
    "legend_outside",
    "save_figure",
    "split_lines",
    "text_color",
    "wrap",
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


# the most lines a panel draws one by one; the rest go into one band (:func:`split_lines`)
MAX_LINES = 6


def split_lines(names: Sequence[str], rank: Callable[[str], int]) -> tuple[list[str], list[str]]:
    """(drawn, banded): the ``MAX_LINES`` names of lowest ``rank`` (ties in the given order),
    drawn as lines, and the rest, drawn as one band."""
    order = sorted(range(len(names)), key=lambda k: (rank(names[k]), k))
    keep = set(order[:MAX_LINES])
    return [n for k, n in enumerate(names) if k in keep], [n for k, n in enumerate(names) if k not in keep]


def legend_outside(ax: Any, **kwargs: Any) -> None:
    """The legend to the right of ``ax``, off the data (only if anything has a label)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, **kwargs)


def wrap(text: str, width: int = 90) -> str:
    """A title broken into lines of at most ``width`` characters (no title runs off the figure)."""
    return textwrap.fill(text, width, break_on_hyphens=False)


def text_color(rgba: Sequence[float]) -> str:
    """Black or white, whichever reads on a cell of colour ``rgba`` (its WCAG relative luminance)."""

    def lin(c: float) -> float:
        return c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4

    r, g, b = (lin(float(c)) for c in rgba[:3])
    return "k" if 0.2126 * r + 0.7152 * g + 0.0722 * b > 0.179 else "w"
