"""The dual stage's controller config (paper 002): the bus map, the controller's model of the
machine (its nominal geometry and eq (10), read from the rig's plant.toml as a real controller's
would come from the drawings and the paper's identification), the H-infinity weights of
eq (12), the coarse PI, the supervisor's bands and the scenarios."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from canwire.config import Section, load_toml
from controller.config import BusMap, bus_map_fields, check_bus_map_against_dbc
from controller.rigs.dual_stage.fine_design import FineModel, Weights
from controller.rigs.dual_stage.kinematics import NominalGeometry

COARSE = ("coarse_1", "coarse_2", "coarse_3")  # drive roles: carriage target heights (CSP)
FINE = ("piezo_1", "piezo_2", "piezo_3")  # drive roles: amplifier voltages
AXES = ("x", "y", "alpha")  # sensor roles: the scales
POSE_UNITS = np.array([1e-6, 1e-6, 1e-3])  # the fine design's units, um (x, y) and mrad (alpha), in SI

RIG_KEYS = ("coarse", "fine", "supervisor", "scenario")  # the rig's own top-level tables in its controller config


@dataclass(frozen=True)
class Bands:
    """The supervisor's switching bands (Fig. 17): |error| per axis, m (x, y) and rad (alpha)."""

    coarse: np.ndarray  # coarse until within these
    fine: np.ndarray  # then fine until within these: done
    period_s: float  # how often the supervisor looks


@dataclass(frozen=True)
class DualStageScenario:
    duration_s: float  # a step's or a move's length when the request gives none; a circle's budget to its start
    step_at_s: float  # a fine step's instant after the job's start
    step_window_s: float  # and how long after it the response is measured
    step_amplitude: np.ndarray  # per axis when the request gives 0, m or rad
    circle_radius: float  # m
    circle_feed: float  # m/s along the circle
    edge_radius: float  # m: where a tilt error is read as a distance


@dataclass(frozen=True)
class DualStageControllerConfig(BusMap):
    geometry: NominalGeometry
    fine_model: FineModel  # eq (10) in design units
    weights: Weights
    fine_order: int  # each controller element's order after reduction (the paper's 3)
    voltage_limit: float  # V, every amplifier
    coarse_limits: tuple[float, ...]  # m, each coarse drive's target range about home
    coarse_proportional: float  # the coarse PI on the carriage-height error (dimensionless, 1/s)
    coarse_integral_per_s: float
    bands: Bands


def load_dual_stage_controller_config(path: str | Path, **overrides: Any) -> DualStageControllerConfig:
    """Overrides: period_s."""
    top = load_toml(path)
    plant = load_toml(top.path_to("plant"))
    fine = top.section("fine").only("order", "voltage_limit_V", "weights")
    coarse = top.section("coarse").only("proportional", "integral_per_s", "limits_m")
    config = DualStageControllerConfig(
        **bus_map_fields(top, (*COARSE, *FINE), AXES, overrides, evaluation_roles=(), rig_keys=RIG_KEYS),
        scenario=_scenario(top.section("scenario")),
        geometry=_geometry(plant.section("geometry")),
        fine_model=_fine_model(plant.section("fine")),
        weights=_weights(fine.section("weights")),
        fine_order=fine.positive("order", int),
        voltage_limit=fine.positive("voltage_limit_V"),
        coarse_limits=_limits(coarse, "limits_m"),
        coarse_proportional=coarse.non_negative("proportional"),
        coarse_integral_per_s=coarse.non_negative("integral_per_s"),
        bands=_bands(top.section("supervisor")),
    )
    limits = {**dict(zip(COARSE, config.coarse_limits)), **{role: config.voltage_limit for role in FINE}}
    check_bus_map_against_dbc(config, top, limits)
    return config


def _geometry(s: Section) -> NominalGeometry:
    # The plant file's [geometry] is the emulator's too: only the keys both read.
    return NominalGeometry(s.positive("R1_m"), s.positive("R3_m"), s.positive("R3_tilt_m"), s.positive("L_m"))


def _fine_model(s: Section) -> FineModel:
    numerators = np.array(s.get("eq10_numerators", list), dtype=float)
    if numerators.shape != (3, 3):
        raise s.error("eq10_numerators", f"must be 3 rows of 3 numbers, got {numerators.tolist()!r}")
    return FineModel(s.positive("eq10_unit_scale") * numerators, s.positive("eq10_a1"), s.positive("eq10_a0"))


def _weights(s: Section) -> Weights:
    s.only("performance", "robustness", "control_gain", "control_corners_hz")

    def entries(key: str) -> tuple[tuple[list[float], list[float]], ...]:
        value = s.get(key, list)
        if len(value) != 3 or not all(isinstance(e, list) and len(e) == 2 for e in value):
            raise s.error(key, f"must be three [numerator, denominator] pairs (one per axis), got {value!r}")
        return tuple(([float(c) for c in num], [float(c) for c in den]) for num, den in value)

    corners = s.get("control_corners_hz", list)
    if len(corners) != 2 or not 0 < corners[0] < corners[1]:
        raise s.error("control_corners_hz", f"must be [f_a, f_b] with 0 < f_a < f_b, got {corners!r}")
    return Weights(entries("performance"), entries("robustness"), s.positive("control_gain"),
                   (float(corners[0]), float(corners[1])))


def _limits(s: Section, key: str) -> tuple[float, ...]:
    value = s.get(key, list)
    if len(value) != 3 or not all(isinstance(v, (int, float)) and v > 0 for v in value):
        raise s.error(key, f"must be three positive numbers, one per coarse drive, got {value!r}")
    return tuple(float(v) for v in value)


def _bands(s: Section) -> Bands:
    s.only("coarse_um", "coarse_deg", "fine_um", "fine_deg", "period_s")

    def band(um: str, deg: str) -> np.ndarray:
        return np.array([s.positive(um) * 1e-6, s.positive(um) * 1e-6, math.radians(s.positive(deg))])

    bands = Bands(band("coarse_um", "coarse_deg"), band("fine_um", "fine_deg"), s.positive("period_s"))
    if np.any(bands.fine >= bands.coarse):
        raise s.error("fine_um", "the fine band must lie inside the coarse band")
    return bands


def _scenario(s: Section) -> DualStageScenario:
    s.only("duration_s", "step_at_s", "step_window_s", "step_um", "step_deg", "circle_radius_mm", "circle_feed_mm_min", "edge_radius_mm")
    return DualStageScenario(
        duration_s=s.positive("duration_s"),
        step_at_s=s.positive("step_at_s"),
        step_window_s=s.positive("step_window_s"),
        step_amplitude=np.array([s.positive("step_um") * 1e-6, s.positive("step_um") * 1e-6,
                                 math.radians(s.positive("step_deg"))]),
        circle_radius=s.positive("circle_radius_mm") * 1e-3,
        circle_feed=s.positive("circle_feed_mm_min") * 1e-3 / 60.0,
        edge_radius=s.positive("edge_radius_mm") * 1e-3,
    )
