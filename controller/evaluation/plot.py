"""The step plot: x and theta_y against time, measured (what the controller saw) and true."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # daemons and CI have no display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from controller.loop import Trace  # noqa: E402


def plot_step(trace: Trace, title: str, path: str | Path) -> None:
    t = np.asarray(trace.t)
    fig, (ax_x, ax_th) = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    ax_x.plot(t, np.asarray(trace.references["x_m"]) * 1e6, "k--", lw=1, label="reference")
    ax_x.plot(t, np.asarray(trace.measured["x_m"]) * 1e6, label="measured x_m")
    if "x_m" in trace.true:
        ax_x.plot(t, np.asarray(trace.true["x_m"]) * 1e6, lw=0.8, alpha=0.8, label="true x_m")
    ax_x.set_ylabel("x [um]")
    ax_x.legend(loc="lower right")
    ax_th.plot(t, np.asarray(trace.measured["theta_y"]) * 1e6, label="measured theta_y")
    if "theta_y" in trace.true:
        ax_th.plot(t, np.asarray(trace.true["theta_y"]) * 1e6, lw=0.8, alpha=0.8, label="true theta_y")
    ax_th.set_ylabel("theta_y [urad]")
    ax_th.set_xlabel("time [s]")
    ax_th.legend(loc="upper right")
    for ax in (ax_x, ax_th):
        ax.grid(True, alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
