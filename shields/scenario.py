"""The paper's simulation study and the features its text reports (docs/model.md section 11)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from shields.barriers import Form, MaterialBarrier
from shields.qp import Status
from shields.shield import HOCBFShield, ShieldedRun
from soft_tube_gym.physics.params import TubeParams

#: The paper's scenario constants (paper, section "Safe Controller Simulation").
DT_S = 1e-4
T_END_S = 1.0
AMPLITUDE_PA = 10_000.0
FREQUENCY_HZ = 1.0
SWITCH_OFF_S = 0.5
ALPHA = 2500.0
W_SAFE_J_M3 = 7900.0
S0 = np.array([1.0, 1.0, 0.0, 0.0])


def nominal_pressure(t: NDArray) -> NDArray:
    """``u_nom(t) = 10000 sin(2 pi t)`` Pa for ``t < 0.5 s``, 0 after."""
    t = np.asarray(t, dtype=np.float64)
    return np.where(t < SWITCH_OFF_S, AMPLITUDE_PA * np.sin(2 * np.pi * FREQUENCY_HZ * t), 0.0)


def time_grid() -> NDArray:
    """Sample times ``k dt`` of the 10,000 steps, s."""
    return np.arange(round(T_END_S / DT_S)) * DT_S


def paper_shield(
    params: TubeParams, form: Form = "correct", sampled_data: bool = True
) -> HOCBFShield:
    """The shield of the paper's scenario: material barrier, gains 2500 1/s, and no input
    bounds (the paper's setting; an explicit opt-in, see :class:`HOCBFShield`)."""
    barrier = MaterialBarrier(w_safe_j_m3=W_SAFE_J_M3, alpha1=ALPHA, alpha2=ALPHA, form=form)
    return HOCBFShield(
        params, (barrier,), u_min=-math.inf, u_max=math.inf, dt=DT_S, sampled_data=sampled_data
    )


def run_paper_scenario(
    params: TubeParams | None = None, form: Form = "correct", sampled_data: bool = True
) -> ShieldedRun:
    """Run the paper's 1 s scenario (10,000 shielded RK4 steps)."""
    params = params or TubeParams()
    return paper_shield(params, form, sampled_data).run(S0, nominal_pressure(time_grid()))


@dataclass(frozen=True)
class ScenarioFeatures:
    """What the paper's text says of its shielded run, measured on one run (SI units)."""

    peak_safe_pressure_pa: float
    plateau_pressure_pa: float
    first_active_s: float
    last_active_s: float
    h_min_j_m3: float
    axial_change_while_active: float
    circumferential_to_axial_range: float
    circumferential_to_axial_rate_range: float
    distance_from_rest_at_end: float
    distance_from_rest_at_switch_off: float

    @property
    def checks(self) -> dict[str, bool]:
        """The six qualitative features of docs/model.md section 11 as pass/fail."""
        return {
            "1_follows_then_drops": self.peak_safe_pressure_pa > 2.5 * self.plateau_pressure_pa,
            "2_plateau_near_1.5kPa": abs(self.plateau_pressure_pa - 1500.0) <= 300.0,
            "3_inactive_before_0.5s": self.last_active_s < SWITCH_OFF_S,
            "4_axial_decreases_circ_dominates": self.axial_change_while_active < 0.0
            and self.circumferential_to_axial_range > 3.0,
            "5_still_settling_at_1s": 1e-3
            < self.distance_from_rest_at_end
            < self.distance_from_rest_at_switch_off,
            "6_h_nonnegative": self.h_min_j_m3 >= 0.0,
        }

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def scenario_features(run: ShieldedRun) -> ScenarioFeatures:
    """Measure the features of docs/model.md section 11 on a run of :func:`run_paper_scenario`."""
    t = time_grid()
    active = run.status != Status.INACTIVE
    idx = np.flatnonzero(active)
    states = run.states[:-1]
    if idx.size == 0:
        first = last = math.nan
        plateau = math.nan
        axial = math.nan
    else:
        first, last = float(t[idx[0]]), float(t[idx[-1]])
        plateau = float(np.median(run.u_safe[idx[idx.size // 2 :]]))
        axial = float(states[idx[-1], 1] - states[idx[0], 1])
    rng = np.ptp(run.states, axis=0)
    k_off = int(round(SWITCH_OFF_S / DT_S))
    rest = np.array([1.0, 1.0])
    return ScenarioFeatures(
        peak_safe_pressure_pa=float(np.max(run.u_safe)),
        plateau_pressure_pa=plateau,
        first_active_s=first,
        last_active_s=last,
        h_min_j_m3=float(np.min(run.h)),
        axial_change_while_active=axial,
        circumferential_to_axial_range=float(rng[0] / rng[1]),
        circumferential_to_axial_rate_range=float(rng[2] / rng[3]),
        distance_from_rest_at_end=float(np.linalg.norm(run.states[-1, :2] - rest)),
        distance_from_rest_at_switch_off=float(np.linalg.norm(run.states[k_off, :2] - rest)),
    )
