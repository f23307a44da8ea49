"""The fine stage's part of an emulator config: Table 1 (the `plant` file) and the VCM heights."""

from __future__ import annotations

from dataclasses import dataclass

from canwire.config import Section, check_physical, parameters_named_by
from emulator.rigs.fine_stage.physics import FineStagePhysicsParams


@dataclass(frozen=True)
class FineStageSetup:
    """Paper 000's fine stage: Table 1 and where the two x VCMs sit."""

    params: FineStagePhysicsParams
    actuator_heights: tuple[float, float]


def _physical(values) -> FineStagePhysicsParams:
    params = FineStagePhysicsParams.from_mapping(values)
    check_table_1(params)
    return params


def check_table_1(params: FineStagePhysicsParams) -> None:
    """Table 1, refused where no physical plant has it (a mass that is not positive, a negative
    spring or viscosity, a NaN): it would integrate to nonsense. Also a fault's change of it."""
    check_physical(params, positive=("M_x1", "M_x2", "J_thy", "g"), non_negative=("C_x1", "K_x1", "C_thy", "K_thy"),
                   finite=("L_m", "L_g2"))


def load_fine_stage_setup(top: Section) -> FineStageSetup:
    params = parameters_named_by(top, "plant", _physical)
    geometry = top.section("geometry").only("L_fx1", "L_fx2")
    return FineStageSetup(params, (geometry.get("L_fx1", float), geometry.get("L_fx2", float)))
