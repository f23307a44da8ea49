"""The contour error of one XY run against the reference's angle (the quadrant glitches show at
90, 180 and 270 deg, where an axis reverses and its friction changes sign)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # daemons and CI have no display
import matplotlib.pyplot as plt  # noqa: E402


def plot_contour_error(results: dict, path: str | Path) -> None:
    scenario, design = results["scenario"], results["design"]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.plot(results["angle_deg"], [e * 1e6 for e in results["contour_error_m"]], linewidth=1)
    for quadrant in (90, 180, 270):
        ax.axvline(quadrant, color="grey", linewidth=0.5)
    ax.set_xlabel("reference angle on the circle [deg]")
    ax.set_ylabel("contour error [um]")
    modules = f"friction compensation alpha {design['friction_alpha']:g}, cross-coupling " + (
        "off" if design["cross_coupling"] is None else "on")
    ax.set_title(f"XY table, r = {scenario['radius_m'] * 1e3:g} mm at {scenario['feedrate_m_s'] * 60:g} m/min; {modules}")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
