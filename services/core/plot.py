"""Figures written as PNG files (training curves): matplotlib without a display."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

from services.core.atomic import write_atomic


def line_plot(path: str | Path, x: Sequence[float], series: Mapping[str, Sequence[float]], *, xlabel: str,
              ylabel: str, title: str, right: Mapping[str, Sequence[float]] | None = None,
              right_label: str | None = None) -> Path:
    """Lines of ``series`` against ``x`` (and ``right`` on a second y axis), written atomically."""
    import matplotlib

    matplotlib.use("Agg")  # no display on a server; set before pyplot is imported
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    for label, y in series.items():
        ax.plot(x, y, label=label, linewidth=1.4)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    if right:
        ax2 = ax.twinx()
        for label, y in right.items():
            ax2.plot(x, y, label=label, linewidth=1.0, linestyle="--", color="grey")
        ax2.set_ylabel(right_label or ", ".join(right))
        h2, l2 = ax2.get_legend_handles_labels()
        handles, labels = handles + h2, labels + l2
    ax.legend(handles, labels, loc="best", fontsize=8)
    fig.tight_layout()
    out = write_atomic(path, lambda f: fig.savefig(f, format="png"))
    plt.close(fig)
    return out
