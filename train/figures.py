"""Saving figures: one format (``--fig-format png|pdf|svg``) and resolution (``--dpi``) for every
figure a command writes (``mas-rukf reproduce``, ``mas-rukf evaluate``)."""

from __future__ import annotations

import os
from typing import Any

__all__ = ["DEFAULT_DPI", "FIG_FORMATS", "check_figure_args", "figure_path", "save_figure"]

FIG_FORMATS = ("png", "pdf", "svg")
DEFAULT_DPI = 150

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
