"""Bode plots of an identification (measured points over the model's curve), and Fig. 13 of paper 000."""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

import matplotlib

matplotlib.use("Agg")  # daemons and CI have no display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from controller.fidelity import FidelityCase  # noqa: E402
from controller.identification.report import mag_db, pair_name  # noqa: E402

DENSE_POINTS = 400


def _on_branch(points_deg: Sequence[float], f: np.ndarray, dense: np.ndarray, curve_deg: np.ndarray) -> np.ndarray:
    """Identified phases moved by whole turns onto the model curve's unwrapped branch."""
    ref = np.interp(f, dense, curve_deg)
    return np.asarray(points_deg) + 360.0 * np.round((ref - np.asarray(points_deg)) / 360.0)


def _unwrapped_deg(values: np.ndarray) -> np.ndarray:
    return np.degrees(np.unwrap(np.angle(values)))


def _dense(freqs_hz: Sequence[float]) -> np.ndarray:
    return np.logspace(np.log10(min(freqs_hz)), np.log10(max(freqs_hz)), DENSE_POINTS)


def plot_bode(entry: dict, case: FidelityCase, title: str, path: str | Path) -> None:
    """Each compared pair a column, magnitude over phase: identified points, model line."""
    table = entry["frequency_response"]
    f = np.asarray(table["freqs_hz"])
    dense = _dense(f)
    G = case.response(dense)
    pairs = case.checked_pairs()
    columns = 2
    rows = -(-len(pairs) // columns)
    fig, axes = plt.subplots(2 * rows, columns, sharex=True, figsize=(11, 5 * rows), squeeze=False)
    for n, (i, j, out, inp) in enumerate(pairs):
        data = table["pairs"][pair_name(out, inp)]
        row, column = divmod(n, columns)
        ax_m, ax_p = axes[2 * row, column], axes[2 * row + 1, column]
        ax_m.semilogx(dense, mag_db(G[:, i, j]), "k-", lw=1, label="model (ZOH + delay)")
        ax_m.semilogx(f, data["mag_db"], "o", ms=3, label="identified")
        curve = _unwrapped_deg(G[:, i, j])
        ax_p.semilogx(dense, curve, "k-", lw=1)
        ax_p.semilogx(f, _on_branch(data["phase_deg"], f, dense, curve), "o", ms=3)
        ax_m.set_title(pair_name(out, inp))
        ax_m.set_ylabel("dB")
        ax_p.set_ylabel("deg")
        for ax in (ax_m, ax_p):
            ax.grid(True, which="both", alpha=0.3)
    axes[0, 0].legend(loc="lower left", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("frequency [Hz]")
    fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path)


def plot_fig13(entries: list[dict], models: dict[float, Callable[[np.ndarray], np.ndarray]], path: str | Path) -> None:
    """g21 = theta_y / f_x for several L_fx (paper 000, Fig. 13): identified points, model lines."""
    fig, (ax_m, ax_p) = plt.subplots(2, 1, sharex=True, figsize=(8, 7))
    for entry in entries:
        L_fx = entry["L_fx"]
        table = entry["frequency_response"]
        f = np.asarray(table["freqs_hz"])
        data = table["pairs"]["theta_y/f_x"]
        dense = _dense(f)
        g21 = models[L_fx](dense)[:, 1, 0]
        (line,) = ax_m.semilogx(dense, mag_db(g21), lw=1, label=f"L_fx = {L_fx:g} m")
        ax_m.semilogx(f, data["mag_db"], "o", ms=3, color=line.get_color())
        curve = _unwrapped_deg(g21)
        ax_p.semilogx(dense, curve, lw=1, color=line.get_color())
        ax_p.semilogx(f, _on_branch(data["phase_deg"], f, dense, curve), "o", ms=3, color=line.get_color())
    ax_m.set_ylabel("|g21| [dB rad/N]")
    ax_p.set_ylabel("phase [deg]")
    ax_p.set_xlabel("frequency [Hz]")
    ax_m.legend(fontsize=8)
    for ax in (ax_m, ax_p):
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle("g21 through the bus (points) and eqs (15)-(19) with ZOH and delay (lines): paper 000 Fig. 13")
    fig.tight_layout()
    _save(fig, path)


def _save(fig: plt.Figure, path: str | Path) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
