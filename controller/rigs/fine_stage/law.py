"""The fine-stage control law of paper 000: two PIDs by pole assignment and a decoupler.

c1 closes x_m with the total force f_x, c2 closes theta_y with the torque tau_y (Fig. 15);
the decoupler turns (f_x, tau_y) into the three drive setpoints, by thrust distribution
(21)-(22) or by the precompensator k21 (25). Pure: time and measurements come in, setpoints
go out; the loop owns the bus.
"""

from __future__ import annotations

from typing import Callable

from canwire.config import ConfigError
from controller.rigs.fine_stage.analysis import analyse_fine_stage, mimo_stability
from controller.rigs.fine_stage.config import ControllerConfig, LoopConfig, StepScenario
from controller.laws.decoupling import Decoupler, thrust_ratio
from controller.laws.pid import DiscretePid, PidGains, bandwidth_poles, design_pid_by_pole_placement
from controller.rigs.fine_stage.model import nominal_theta_plant, nominal_x_plant


class FineStageLaw:
    def __init__(self, pid_x: DiscretePid, pid_theta: DiscretePid, decoupler: Decoupler):
        self.pid_x = pid_x
        self.pid_theta = pid_theta
        self.decoupler = decoupler

    def reset(self) -> None:
        self.pid_x.reset()
        self.pid_theta.reset()

    def update(self, t: float, references: dict[str, float], measurements: dict[str, float]) -> dict[str, float]:
        f_x1, f_x2, tau_cmd = self.decoupler.apply(*self.efforts(t, references, measurements))
        return {"f_x1": f_x1, "f_x2": f_x2, "tau_y": tau_cmd}

    def efforts(self, t: float, references: dict[str, float], measurements: dict[str, float]) -> tuple[float, float]:
        """The PIDs' (f_x, tau_y) before decoupling (identification adds its excitation here)."""
        f_x = self.pid_x.update(t, references["x_m"] - measurements["x_m"])
        tau_y = self.pid_theta.update(t, references["theta_y"] - measurements["theta_y"])
        return f_x, tau_y


def design_gains(config: ControllerConfig) -> tuple[PidGains, PidGains]:
    """Pole placement on the nominal plants (26), (27) for the configured bandwidths."""
    _, den_x = nominal_x_plant(config.model)
    _, den_theta = nominal_theta_plant(config.model)
    gains_x = design_pid_by_pole_placement(den_x, loop_poles(config.loop_x))
    gains_theta = design_pid_by_pole_placement(den_theta, loop_poles(config.loop_theta))
    return gains_x, gains_theta


def build_decoupler(config: ControllerConfig) -> Decoupler:
    a = config.actuation
    if a.decoupling == "thrust_distribution":
        return Decoupler.thrust_distribution(a.L_fx, a.L_fx1, a.L_fx2)
    fixed_ratio = thrust_ratio(a.precompensator_physical_L_fx, a.L_fx1, a.L_fx2)
    return Decoupler.precompensator(a.L_fx, fixed_ratio, a.L_fx1, a.L_fx2)


def build_fine_stage_law(config: ControllerConfig) -> tuple[FineStageLaw, dict]:
    """The law, and a design report (gains, poles, margins on the full coupled model)."""
    period = config.timing.period_s
    gains_x, gains_theta = design_gains(config)
    decoupler = build_decoupler(config)
    law = FineStageLaw(
        DiscretePid(gains_x, period, -config.loop_x.limit, config.loop_x.limit),
        DiscretePid(gains_theta, period, -config.loop_theta.limit, config.loop_theta.limit),
        decoupler,
    )
    analysis = analyse_fine_stage(
        config.model,
        decoupler.L_phys,
        gains_x,
        gains_theta,
        period,
        config.timing.analysis_loop_delay_s,
        k21=decoupler.k21,
    )
    design = {
        "poles_x": [[p.real, p.imag] for p in loop_poles(config.loop_x)],
        "poles_theta_y": [[p.real, p.imag] for p in loop_poles(config.loop_theta)],
        "gains_x": vars(gains_x),
        "gains_theta_y": vars(gains_theta),
        "thrust_ratio_a": decoupler.a,
        "k21": decoupler.k21,
        "analysis": analysis.to_dict(),
    }
    return law, design


def refuse_unstable(config: ControllerConfig) -> None:
    """A design whose own analysis says its closed loop is unstable (the full coupled model, the
    config's L_fx and decoupling, its analysis delay) is refused at start: it would run, and
    diverge, on the machine (a job at another L_fx is the experiment's, and is not refused)."""
    gains_x, gains_theta = design_gains(config)
    decoupler = build_decoupler(config)
    delay_s = config.timing.analysis_loop_delay_s
    mimo = mimo_stability(config.model, decoupler.L_phys, gains_x, gains_theta, config.timing.period_s, delay_s,
                          k21=decoupler.k21)
    if not mimo.stable:
        raise ConfigError(f"{config.path}: loops: the PID design's closed loop is unstable on the full coupled model "
                          f"at L_fx = {config.actuation.L_fx:g} m, period {config.timing.period_s:g} s, "
                          f"{delay_s:g} s of delay (timing.analysis_loop_delay_s): spectral radius "
                          f"{mimo.spectral_radius:.3f}; choose other [loops.x] / [loops.theta_y] poles")


def loop_poles(loop: LoopConfig) -> tuple[complex, ...]:
    """A dominant pair at the loop's bandwidth and a double real pole (see controller/laws/pid.py)."""
    return bandwidth_poles(loop.bandwidth_hz, loop.damping, loop.real_pole_ratio)


def step_reference(scenario: StepScenario) -> Callable[[float], dict[str, float]]:
    """x_m steps by step_m at step_at_s; theta_y is held at 0."""

    def reference(t: float) -> dict[str, float]:
        return {"x_m": scenario.step_m if t >= scenario.step_at_s else 0.0, "theta_y": 0.0}

    return reference
