"""What every plot module of the controller shares: writing a figure (matplotlib's object API,
no pyplot, so a long-running process keeps no figures)."""

from __future__ import annotations

from pathlib import Path

from matplotlib.figure import Figure


def save_figure(fig: Figure, path: str | Path | None) -> None:
    """Write `fig` as a PNG at `path` (its folder made), or nothing if path is None."""
    if path is None:
        return
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
