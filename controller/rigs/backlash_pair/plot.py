"""The backlash pair's teleoperation plot, as paper 001's Figs. 14-15: the master against the
output at the motor scale over time, the backlash error, and the gear trains' torques (a
train at zero is free in its play). The steady window the metrics cover is shaded."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from controller.figures import save_figure
from controller.loop import Trace
from controller.rigs.backlash_pair.config import ANGLE_OF, GEAR_TORQUES, MASTER, OUTPUT, BacklashControllerConfig
from controller.rigs.backlash_pair.law import ReactionLog

MN_M = 1e3


def plot_teleoperation(trace: Trace, log: ReactionLog, results: dict, config: BacklashControllerConfig,
                       path: str | Path | None = None) -> Figure:
    t = np.asarray(trace.t)
    master = np.asarray(trace.measured[ANGLE_OF[MASTER]], dtype=float)
    output = config.ratio * np.asarray(trace.true[OUTPUT], dtype=float)
    fig = Figure(figsize=(9, 10), constrained_layout=True)
    angle, error, reactions, gears = fig.subplots(4, 1, sharex=True)
    angle.plot(t, master, label="master (encoder)")
    angle.plot(t, output, label=f"output x {config.ratio:g} (true)")
    angle.set_ylabel("angle at the motor scale [rad]")
    error.plot(t, master - output, color="tab:red")
    error.set_ylabel("master - N x output [rad]")
    reactions.plot(log.t, MN_M * np.asarray(log.master), label="operator on the master")
    reactions.plot(log.t, -MN_M * np.asarray(log.slave), label="minus the environment on the slave joint")
    if log.twist:
        reactions.plot(log.t, MN_M * np.asarray(log.twist), label="twist of the pair")
    reactions.set_ylabel("RTOB [mN m at the motor]")
    reactions.legend(loc="upper right", fontsize="small")
    for i in range(len(config.slave_roles)):
        gears.plot(t, MN_M * np.asarray(trace.true[GEAR_TORQUES[i]], dtype=float), label=f"gear train {i + 1}")
    gears.axhline(0.0, color="0.5", lw=0.8)
    gears.set_ylabel("gear torque on the output [mN m]")
    gears.set_xlabel("t [s]")
    m = results["metrics"]
    start = t[-1] - m["window_s"]
    for ax in (angle, error, reactions, gears):
        ax.axvspan(start, t[-1], color="0.9", zorder=0)
        ax.grid(True, alpha=0.3)
    angle.legend(loc="upper right")
    gears.legend(loc="upper right")
    fig.suptitle(f"backlash pair, {config.configuration}: backlash error peak {m['backlash_error_rad']['peak']:.3f} rad "
                 f"over the last {m['window_s']:g} s ({results['pacing']}, {config.timing.period_s * 1e3:g} ms)")
    save_figure(fig, path)
    return fig
