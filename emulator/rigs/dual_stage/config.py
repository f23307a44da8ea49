"""The dual stage's part of an emulator config: the `plant` file's geometry, fine and coarse
actuators, and the config's `hysteresis` (off, or the stacks' Bouc-Wen loop)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from canwire.config import Section, load_toml
from emulator.rigs.dual_stage.kinematics import KinematicsError, PlatformGeometry
from emulator.rigs.dual_stage.physics import BoucWen, CoarseDriveParams, PiezoParams
from emulator.rigs.dual_stage.plant import HomeTransferMatrix, piezo_params_for, structural_coupling

HYSTERESIS = ("off", "bouc_wen")
COARSE_ACTUATORS = ("actuator_1", "actuator_2", "actuator_3")


@dataclass(frozen=True)
class DualStageSetup:
    geometry: PlatformGeometry
    piezo: PiezoParams
    coupling: np.ndarray  # E of plant.py
    coarse: tuple[CoarseDriveParams, ...]  # actuators 1-3


def load_dual_stage_setup(top: Section) -> DualStageSetup:
    plant = load_toml(top.path_to("plant")).only("geometry", "fine", "coarse")
    hysteresis = top.choice("hysteresis", HYSTERESIS, "off")
    geometry = _geometry(plant.section("geometry").only("R1_m", "R3_m", "R3_tilt_m", "L_m"))
    fine = plant.section("fine").only("eq10_numerators", "eq10_a1", "eq10_a0", "eq10_unit_scale", "mass_kg",
                                      "hysteresis")
    home = HomeTransferMatrix(_matrix(fine, "eq10_numerators"), fine.positive("eq10_a1"), fine.positive("eq10_a0"),
                              fine.positive("eq10_unit_scale"))
    bw = fine.section("hysteresis").only("alpha", "beta_per_V", "gamma_per_V")
    loop = BoucWen(bw.positive("alpha"), bw.non_negative("beta_per_V"), bw.non_negative("gamma_per_V"))
    piezo = piezo_params_for(home, geometry, fine.positive("mass_kg"), loop if hysteresis == "bouc_wen" else None)
    coarse = plant.section("coarse").only(*COARSE_ACTUATORS)
    return DualStageSetup(geometry, piezo, structural_coupling(home, geometry, piezo.stroke_per_volt),
                          tuple(_coarse(coarse.section(name)) for name in COARSE_ACTUATORS))


def _geometry(s: Section) -> PlatformGeometry:
    try:
        return PlatformGeometry(R1=s.positive("R1_m"), R3=s.positive("R3_m"), R3_tilt=s.positive("R3_tilt_m"),
                                L=s.positive("L_m"))
    except KinematicsError as exc:
        raise s.error("R3_m", str(exc)) from None


def _matrix(s: Section, key: str) -> np.ndarray:
    rows = s.get(key, list)
    try:
        matrix = np.array(rows, dtype=float)
    except (TypeError, ValueError):
        matrix = np.zeros(0)
    if matrix.shape != (3, 3) or not np.all(np.isfinite(matrix)):
        raise s.error(key, f"must be 3 rows of 3 numbers, got {rows!r}")
    return matrix


def _coarse(s: Section) -> CoarseDriveParams:
    s.only("stroke_m", "max_speed_m_s", "resolution_m", "reversal_error_m", "position_gain", "position_integral",
           "speed_lag_s")
    return CoarseDriveParams(max_speed=s.positive("max_speed_m_s"), resolution=s.positive("resolution_m"),
                             play=s.non_negative("reversal_error_m"), position_gain=s.positive("position_gain"),
                             position_integral=s.non_negative("position_integral"),
                             speed_lag_s=s.positive("speed_lag_s"), stroke=s.positive("stroke_m"))
