"""The XY table's part of an emulator config: one friction axis per table axis (the `plant` file)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

from canwire.config import Section, parameters_named_by
from emulator.rigs.xy_table.physics import AxisParams


@dataclass(frozen=True)
class XYTableSetup:
    """Paper 003's XY table: one friction axis per table axis."""

    axes: dict[str, AxisParams]  # "x", "y"


def _xy_axes(values: Mapping[str, Any]) -> dict[str, AxisParams]:
    unknown = sorted(set(values) - {"x", "y", "friction_model"})  # the band is the controller's
    if unknown:
        raise ValueError(f"unknown XY table section(s): {', '.join(unknown)}")
    missing = sorted({"x", "y"} - set(values))
    if missing:
        raise ValueError(f"missing XY table axis section(s): {', '.join(missing)}")
    return {axis: AxisParams.from_mapping(values[axis]) for axis in ("x", "y")}


def load_xy_table_setup(top: Section) -> XYTableSetup:
    return XYTableSetup(parameters_named_by(top, "plant", _xy_axes))
