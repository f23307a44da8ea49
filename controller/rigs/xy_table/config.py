"""The XY table's controller config (paper 003): the bus map plus axis models, servo, friction
compensation, cross-coupling and the circular contour."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from canwire.config import ConfigError, Section, load_toml, parameters_named_by
from controller.config import BusMap, bus_map_fields, check_bus_map_against_dbc
from controller.laws.cross_coupling import CrossCouplingGains
from controller.laws.friction_compensation import FrictionModel

DRIVE_ROLES = ("u_x", "u_y")
SENSOR_ROLES = ("x_m", "y_m")
AXES = {"x": ("x_m", "u_x"), "y": ("y_m", "u_y")}  # axis -> (its position role, its drive role)

RIG_KEYS = ("servo", "friction_compensation", "cross_coupling", "scenario")  # the rig's own top-level tables in its controller config


@dataclass(frozen=True)
class AxisModel:
    """What the controller knows of one axis: Y/U = K/(s(tau s + 1)) and its friction."""

    gain: float  # K [(m/s)/PWM#]
    time_constant_s: float
    friction: FrictionModel


@dataclass(frozen=True)
class ContourScenario:
    radius_m: float
    feedrate_m_s: float
    revolutions: float
    duration_s: float  # the time the reference takes for its revolutions


@dataclass(frozen=True)
class XYControllerConfig(BusMap):
    axes: dict[str, AxisModel]
    zero_velocity_band_m_s: float
    servo_damping: float
    command_limit: float
    velocity_window: int
    friction_alpha: float  # 0: no friction compensation
    cross_coupling: CrossCouplingGains | None  # None: servo only


def load_xy_controller_config(path: str | Path, **overrides: Any) -> XYControllerConfig:
    """Overrides: alpha, cross_coupling (bool), cross_coupling_factor, feedrate_m_min, period_s."""
    top = load_toml(path)
    servo = top.section("servo").only("damping", "command_limit", "velocity_window")
    plant_values = parameters_named_by(top, "plant", lambda values: values)
    config = XYControllerConfig(
        **bus_map_fields(top, DRIVE_ROLES, SENSOR_ROLES, overrides, rig_keys=RIG_KEYS),
        scenario=_scenario(top.section("scenario"), overrides),
        axes=_axes(top, plant_values),
        zero_velocity_band_m_s=_band(top, plant_values),
        servo_damping=servo.positive("damping"),
        command_limit=servo.positive("command_limit"),
        velocity_window=servo.positive("velocity_window", int),
        friction_alpha=_alpha(top.section("friction_compensation"), overrides),
        cross_coupling=_cross_coupling(top.section("cross_coupling"), overrides),
    )
    check_bus_map_against_dbc(config, top, {role: config.command_limit for role in DRIVE_ROLES})
    return config


def _axes(top: Section, values: Mapping[str, Any]) -> dict[str, AxisModel]:
    axes = {}
    for axis in AXES:
        try:
            v = {k: float(values[axis][k]) for k in (
                "drive_gain", "pulley_ratio", "leadscrew_pitch_m", "time_constant_s",
                "stiction_positive", "stiction_negative", "coulomb_positive", "coulomb_negative")}
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"{top.path_to('plant')}: axis {axis}: missing or bad parameter {exc}") from None
        friction = FrictionModel(v["stiction_positive"], v["stiction_negative"], v["coulomb_positive"], v["coulomb_negative"])
        axes[axis] = AxisModel(v["drive_gain"] * v["pulley_ratio"] * v["leadscrew_pitch_m"], v["time_constant_s"], friction)
    return axes


def _band(top: Section, values: Mapping[str, Any]) -> float:
    try:
        return float(values["friction_model"]["zero_velocity_band_m_s"])
    except (KeyError, TypeError, ValueError):
        raise ConfigError(f"{top.path_to('plant')}: friction_model.zero_velocity_band_m_s missing") from None


def _alpha(s: Section, overrides: Mapping[str, Any]) -> float:
    s.only("alpha")
    alpha = overrides.get("alpha")
    alpha = s.get("alpha", float) if alpha is None else float(alpha)
    if not 0.0 <= alpha <= 1.0:
        raise s.error("alpha", f"must be in [0, 1] (a fraction of the identified friction), got {alpha}")
    return alpha


def _cross_coupling(s: Section, overrides: Mapping[str, Any]) -> CrossCouplingGains | None:
    s.only("enabled", "W_P", "W_I", "W_D", "gain_factor")
    enabled = overrides.get("cross_coupling")
    if not (s.get("enabled", bool) if enabled is None else enabled):
        return None
    factor = overrides.get("cross_coupling_factor") or s.positive("gain_factor")
    gains = CrossCouplingGains(s.get("W_P", float), s.get("W_I", float), s.get("W_D", float))
    return gains.scaled(float(factor))


def _scenario(s: Section, overrides: Mapping[str, Any]) -> ContourScenario:
    s.only("radius_m", "feedrate_m_min", "revolutions")
    radius = s.positive("radius_m")
    feedrate = float(overrides.get("feedrate_m_min") or s.positive("feedrate_m_min")) / 60.0
    revolutions = s.positive("revolutions")
    return ContourScenario(radius, feedrate, revolutions, revolutions * 2 * math.pi * radius / feedrate)


def signal_scale(config: BusMap, message: str, signal: str) -> float:
    """A signal's DBC factor: one count of an encoder, one step of a setpoint."""
    return config.db.get_message_by_name(message).get_signal_by_name(signal).scale
