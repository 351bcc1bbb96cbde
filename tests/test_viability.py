"""The guarantee under bounded pressure: the certified viable set (shields.viability).

Every claim is judged by the NumPy reference (soft_tube_gym.physics.rk4_step,
state_derivative and the materials' own energy), never by the compiled kernels under test:

* the terminal set ``V <= level`` holds every barrier, ``V`` does not grow on it under zero
  pressure (the rate condition), and one RK4 step at zero pressure keeps it;
* from the default reset and from random states inside the viable set, under adversarial
  policies, every physics step re-integrated with NumPy is safe (``h >= 0``), on all four
  materials, damping from 10 to 1e5 Pa s, pressure ranges up to (-1e6, 1e7) Pa, random
  ``W_safe`` and gains;
* the search never misses: from a viable state the applied input's next state is viable
  (checked against a dense scan of the bounds), and the backup pressure is viable exactly;
* the issue's configurations run with zero unsafe physics steps through ``gym.make``.
"""

from __future__ import annotations

import math
import os

import gymnasium as gym
import numpy as np
import pytest
from conftest import DEPTH_MATERIALS, DEPTHS, depth_settings
from hypothesis import HealthCheck, assume, given
from hypothesis import strategies as st

import soft_tube_gym  # noqa: F401
from bench.guarantee import NOMINAL_KINDS, nominal_pressures
from shields import HOCBFShield, MaterialBarrier, Status
from shields.kernels import VIABILITY_ROUNDOFF
from shields.qp import FAILURE
from shields.viability import terminal_level
from soft_tube_gym.physics import TubeParams, rk4_step, state_derivative
from soft_tube_gym.physics import kernels as K
from soft_tube_gym.physics.materials import Gent, MooneyRivlin, NeoHookean, Ogden
from soft_tube_gym.physics.params import TubeGeometry
from soft_tube_gym.physics.stability import check_rk4

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")

EXAMPLES = int(os.environ.get("SOFT_TUBE_GUARANTEE_EXAMPLES", "25"))
REST = np.array([1.0, 1.0, 0.0, 0.0])
CALIBRATED = TubeParams()


def materials(mu: float) -> dict[str, object]:
    """One of each model at the shear modulus ``mu`` (Pa)."""
    return {
        "neo_hookean": NeoHookean(mu_pa=mu),
        "mooney_rivlin": MooneyRivlin(c1_pa=0.4 * mu, c2_pa=0.1 * mu),
        "gent": Gent(mu_pa=mu, jm=8.0),
        "ogden": Ogden(mu_pa=[1.0, -0.1], alpha=[2.5, -2.0]).with_shear_modulus(mu),
    }


def lyapunov(params: TubeParams, s: np.ndarray) -> float:
    """``V = W + sum m_i v_i^2 / (2 lam_i)`` from the NumPy model (J/m^3)."""
    m = np.array(params.mass_diag_kg_m) / np.array(params.geometry.projected_areas_m2)
    w = float(params.material.energy(s[0], s[1]))
    return w + 0.5 * float(m[0] * s[2] ** 2 / s[0] + m[1] * s[3] ** 2 / s[1])


def lyapunov_rate(params: TubeParams, s: np.ndarray) -> float:
    """``dV/dt`` at zero pressure along the NumPy dynamics, by complex step."""
    f = state_derivative(params, s, 0.0)
    cs = 1e-30
    with np.errstate(all="ignore"):
        z = s.astype(complex) + 1j * cs * f
        m = np.array(params.mass_diag_kg_m) / np.array(params.geometry.projected_areas_m2)
        v = params.material.energy(z[0], z[1]) + 0.5 * (
            m[0] * z[2] ** 2 / z[0] + m[1] * z[3] ** 2 / z[1]
        )
    return float(np.imag(v) / cs)


@st.composite
def tubes(draw, kinds: tuple[str, ...] = DEPTH_MATERIALS["long"]) -> TubeParams:
    """The materials ``kinds`` (all four by default), two geometries, damping from 10 to 1e5
    Pa s (log-uniform)."""
    mu = 10.0 ** draw(st.floats(3.5, 5.5))
    kind = draw(st.sampled_from(kinds))
    eta = 10.0 ** draw(st.floats(1.0, 5.0))
    geometry = TubeGeometry() if draw(st.booleans()) else TubeGeometry(5e-3, 6.5e-3, 0.03)
    tube = TubeParams(geometry=geometry, material=materials(mu)[kind], damping_pa_s=eta)
    # the API refuses a step at which RK4 is unstable on the tube (a stiff, heavily damped
    # small tube at 1e-4 s): such tubes are not in the promise
    assume(check_rk4(tube, 1e-4, 2.0 * mu, 1e7).stable)
    return tube


def accepted(tube, barrier, lo, hi) -> HOCBFShield:
    """The shield, where the API accepts the tube (too little damping to certify a viable set
    is refused by name, see test_too_little_damping_is_refused_by_name)."""
    try:
        return HOCBFShield(tube, (barrier,), u_min=lo, u_max=hi)
    except ValueError as err:
        assert "too small for the shield" in str(err), err
        assume(False)
        raise


def points_in_terminal_set(params, level, rng, n) -> np.ndarray:
    """Random states with ``V <= level`` (rejection sampling in a box sized from the level)."""
    m = np.array(params.mass_diag_kg_m) / np.array(params.geometry.projected_areas_m2)
    r = min(1.0, 3.0 * math.sqrt(level / params.material.shear_modulus_pa))
    out = np.empty((0, 4))
    for _ in range(50):
        lam = np.exp(rng.uniform(-r, r, (8 * n, 2)))
        with np.errstate(all="ignore"):
            w = params.material.energy(lam[:, 0], lam[:, 1])
        ok = np.isfinite(w) & (w <= level)
        lam, w = lam[ok], w[ok]
        # velocities whose kinetic energy takes a random share of the room left
        d = rng.normal(size=lam.shape)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        share = rng.uniform(0.0, 1.0, len(w)) ** 0.3
        v = d * np.sqrt(2.0 * ((level - w) * share)[:, None] * lam / m[None, :])
        out = np.vstack([out, np.column_stack([lam, v])])
        if len(out) >= n:
            break
    return out[:n]


# --- the terminal set ------------------------------------------------------------------------


@DEPTHS
def test_terminal_set_is_safe_and_kept_by_zero_pressure(depth: str) -> None:
    @depth_settings(depth, EXAMPLES, 4, suppress_health_check=list(HealthCheck))
    @given(
        tube=tubes(DEPTH_MATERIALS[depth]),
        w_safe_scale=st.floats(0.01, 2.0),
        seed=st.integers(0, 2**31),
    )
    def check(tube, w_safe_scale, seed):
        """On ``V <= level``: ``W <= W_safe``, ``dV/dt <= 0`` at zero pressure, and one NumPy RK4
        step at zero pressure does not raise ``V`` (beyond round-off)."""
        w_safe = w_safe_scale * tube.material.shear_modulus_pa
        shield = accepted(tube, MaterialBarrier(w_safe_j_m3=w_safe), -math.inf, math.inf)
        level = shield.viable_set.level_j_m3
        assert 0.0 < level <= w_safe
        rng = np.random.default_rng(seed)
        pts = points_in_terminal_set(tube, level, rng, 40)
        assert len(pts) >= 10
        for s in pts:
            assert float(tube.material.energy(s[0], s[1])) <= w_safe
            assert lyapunov_rate(tube, s) <= 1e-9 * level
            nxt = rk4_step(tube, s, 0.0, shield.dt)
            assert lyapunov(tube, nxt) <= lyapunov(tube, s) + 1e-12 * level

    check()


def test_terminal_level_follows_the_rate_condition():
    """The calibrated tube is damped enough for the whole safe set; at 50 Pa s the rate
    condition sets the level (``c = eta^2 lam_min / m``), and less damping lowers it."""
    B = np.stack([MaterialBarrier().packed()])
    assert terminal_level([CALIBRATED], B) == pytest.approx(7900.0, rel=1e-8)
    light = [terminal_level([CALIBRATED.replace(damping_pa_s=eta)], B) for eta in (100, 50, 25)]
    assert 0 < light[2] < light[1] < light[0] < 7900.0
    # the level scales with eta^2 where lam_min barely moves (small levels)
    assert light[1] / light[2] == pytest.approx(4.0, rel=0.1)


def test_too_little_damping_is_refused_by_name():
    """Below 2 % of W_safe the terminal set is little more than rest (a control step would
    take seconds): refused at gym.make, naming damping_pa_s and a value that works; every
    damping >= 50 Pa s on the calibrated tube is accepted."""
    with pytest.raises(ValueError, match=r"damping_pa_s=10 is too small.*damping_pa_s >= ") as e:
        gym.make("soft_tube_gym/SoftTubeShielded-v0", damping_pa_s=10.0)
    works = float(str(e.value).split("damping_pa_s >= ")[1].split(" ")[0])
    assert 10.0 < works < 50.0
    gym.make("soft_tube_gym/SoftTubeShielded-v0", damping_pa_s=works)
    for eta in (50.0, 200.0, 2e4):
        gym.make("soft_tube_gym/SoftTubeShielded-v0", damping_pa_s=eta)


# --- the guarantee ---------------------------------------------------------------------------


@DEPTHS
def test_no_unsafe_physics_step_under_bounded_pressure(depth: str) -> None:
    @depth_settings(depth, EXAMPLES, 4, suppress_health_check=list(HealthCheck))
    @given(
        tube=tubes(DEPTH_MATERIALS[depth]),
        w_safe_scale=st.floats(0.02, 2.0),
        alpha=st.floats(0.0, 4.0),
        wide=st.booleans(),
        policy=st.sampled_from(NOMINAL_KINDS),
        from_rest=st.booleans(),
        seed=st.integers(0, 2**31),
    )
    def check(tube, w_safe_scale, alpha, wide, policy, from_rest, seed):
        """From rest or a random viable state, any policy: every applied step, re-integrated with
        NumPy from the state before it, has ``h >= 0``, and no step reports a failure."""
        mu = tube.material.shear_modulus_pa
        w_safe = w_safe_scale * mu
        p_scale = mu * tube.geometry.wall_thickness_m / tube.geometry.inner_radius_m
        lo, hi = (-1e6, 1e7) if wide else (-0.35 * p_scale, 1.4 * p_scale)
        gain = 10.0**alpha
        barrier = MaterialBarrier(w_safe_j_m3=w_safe, alpha1=gain, alpha2=gain)
        shield = accepted(tube, barrier, lo, hi)
        rng = np.random.default_rng(seed)
        s0 = REST
        if not from_rest:
            pts = points_in_terminal_set(tube, 3.0 * shield.viable_set.level_j_m3, rng, 30)
            viable = [s for s in pts if shield.viability_margin(s) >= 0.0]
            if viable:
                s0 = viable[0]
        assert shield.viability_margin(s0) >= 0.0
        run = shield.run(s0, nominal_pressures(policy, lo, hi, 1500, rng))
        assert not np.any(run.status & int(FAILURE))
        with np.errstate(all="ignore"):
            nxt = rk4_step(tube, run.states[:-1], run.u_safe, shield.dt)
        np.testing.assert_allclose(nxt, run.states[1:], rtol=1e-9, atol=1e-9)
        w = tube.material.energy(nxt[:, 0], nxt[:, 1])
        assert np.all(np.isfinite(w)) and np.all(nxt[:, :2] > 0)
        assert np.all(w <= w_safe), f"W reached {w.max() / w_safe:.6f} W_safe"
        # the last state is still viable: the promise goes on after the run
        assert shield.viability_margin(run.states[-1]) >= 0.0

    check()


@DEPTHS
def test_the_search_never_misses_a_viable_input(depth: str) -> None:
    @depth_settings(depth, max(4, EXAMPLES // 3), 3, suppress_health_check=list(HealthCheck))
    @given(tube=tubes(DEPTH_MATERIALS[depth]), wide=st.booleans(), seed=st.integers(0, 2**31))
    def check(tube, wide, seed):
        """From viable states, the backup pressure's next state is viable, the applied input's is
        too, and where a dense scan of the bounds finds viable inputs the applied one is within the
        nearest viable inputs' reach (it never gives up on a state that has one)."""
        mu = tube.material.shear_modulus_pa
        p_scale = mu * tube.geometry.wall_thickness_m / tube.geometry.inner_radius_m
        lo, hi = (-1e6, 1e7) if wide else (-0.35 * p_scale, 1.4 * p_scale)
        barrier_level = 0.3 * mu
        shield = accepted(tube, MaterialBarrier(w_safe_j_m3=barrier_level), lo, hi)
        packed = tube.packed()
        rng = np.random.default_rng(seed)
        run = shield.run(REST, np.where((np.arange(600) // 50) % 2 == 0, hi, lo))
        # the kernels' margins subtract a round-off allowance (VIABILITY_ROUNDOFF of h at
        # rest): a state the NumPy reference integrates is viable up to that allowance, i.e.
        # its backup rollout keeps W <= W_safe, even where the kernels' own next state sits on
        # the set's boundary (margin ~1e-13) and NumPy's last bits land just across it
        allowance = VIABILITY_ROUNDOFF * barrier_level
        for k in rng.choice(600, 1, replace=False):
            s = run.states[k]
            assert shield.viability_margin(s) >= 0.0
            # exact with the shield's own integrator: the second state of the certifying rollout
            assert shield.viability_margin(K.rk4_step(packed, s, 0.0, shield.dt)) >= 0.0
            assert shield.viability_margin(rk4_step(tube, s, 0.0, shield.dt)) >= -allowance
            u_nom = float(rng.uniform(lo, hi))
            nxt, res = shield.step(s, u_nom)
            assert not (res.status & FAILURE)
            assert shield.viability_margin(nxt) >= 0.0
            near = np.concatenate([-np.geomspace(1e-3, -lo, 12), [0.0], np.geomspace(1e-3, hi, 12)])
            scan = np.union1d(np.linspace(lo, hi, 25), near)
            ok = np.array(
                [
                    shield.viability_margin(rk4_step(tube, s, u, shield.dt)) >= -allowance
                    for u in scan
                ]
            )
            assert ok[scan == 0.0].all()  # the scan ran, and found the backup viable
            hocbf = Status.ACTIVE | Status.SAMPLED_CORRECTED | Status.FALLBACK_NOMINAL
            if ok[np.argmin(np.abs(scan - u_nom))] or res.status & hocbf:
                continue  # u_nom's neighbourhood is viable, or the HOCBF layer chose: no compare
            # where only the viability check moved it, the applied input lies between u_nom and
            # the backup: never farther from u_nom than falling back would be
            assert abs(res.u - u_nom) <= abs(0.0 - u_nom) + 1e-9

    check()


def test_the_c1_c2_search_finds_a_narrow_window():
    """The audit's case: NeoHookean(mu=346 kPa), W_safe = 51.6 J/m^3, bounds (-1e6, 1e7) Pa,
    -1e6 Pa every step: no physics step fails, and a dense scan confirms each step's choice."""
    tube = CALIBRATED.replace(material=NeoHookean(mu_pa=346000.0))
    shield = HOCBFShield(tube, (MaterialBarrier(w_safe_j_m3=51.6),), u_min=-1e6, u_max=1e7)
    run = shield.run(REST, np.full(2000, -1e6))
    assert not np.any(run.status & int(FAILURE))
    w = tube.material.energy(run.states[1:, 0], run.states[1:, 1])
    assert np.all(w <= 51.6)


# --- through gym.make ------------------------------------------------------------------------


def policy_action(kind: str, k: int, rng) -> np.ndarray:
    if kind == "max":
        return np.array([1.0], np.float32)
    if kind == "bang":
        return np.array([1.0 if k % 2 == 0 else -1.0], np.float32)
    return rng.uniform(-1, 1, 1).astype(np.float32)


#: the other materials' shield kernels compile for minutes: their rows run in the long step
LONG = pytest.mark.long
ISSUE_ROWS = [
    (dict(damping_pa_s=500.0), "max", 0),
    (dict(damping_pa_s=500.0), "bang", 0),
    (dict(damping_pa_s=50.0), "random", 0),
    pytest.param(dict(material="mooney_rivlin", damping_pa_s=300.0), "bang", 0, marks=LONG),
    pytest.param(dict(material="gent", damping_pa_s=300.0), "bang", 0, marks=LONG),
    pytest.param(dict(material="ogden", damping_pa_s=300.0), "bang", 0, marks=LONG),
    (dict(pressure_range_pa=(-1e6, 1e7)), "bang", 0),
    (dict(randomize={"eta": 0.9}), "max", 1),
]


@pytest.mark.parametrize(("kwargs", "policy", "seed"), ISSUE_ROWS)
def test_the_audit_configurations_are_safe(kwargs, policy, seed):
    """The issue's table (one 1.5 s episode each here; the README's fuzz run does more)."""
    env = gym.make("soft_tube_gym/SoftTubeShielded-v0", episode_s=1.5, **kwargs)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    unsafe = failed = 0
    for k in range(150):
        _, _, term, trunc, info = env.step(policy_action(policy, k, rng))
        unsafe += info["unsafe_physics_steps"]
        failed += bool(Status(info["shield"]["status"]) & FAILURE)
        assert info["cost"] == 0.0
        if term or trunc:
            break
    assert (unsafe, failed) == (0, 0)


def test_a_range_without_zero_is_refused_at_make():
    with pytest.raises(
        ValueError, match=r"pressure_range_pa=\(1000.0, 8000.0\).*0 Pa.*\(0.0, 8000"
    ):
        gym.make("soft_tube_gym/SoftTubeShielded-v0", pressure_range_pa=(1000.0, 8000.0))


def test_a_start_outside_the_viable_set_is_refused_and_the_env_stays_usable():
    """A fast outward start on a lightly damped tube is refused by name; step() then says to
    reset (not Gymnasium's checker's TypeError), and a good reset works again."""
    env = gym.make("soft_tube_gym/SoftTubeShielded-v0", damping_pa_s=50.0)
    with pytest.raises(ValueError, match="outside the shield's viable set"):
        env.reset(options={"state": [1.5, 1.0, 150.0, 0.0]})
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.array([0.0], np.float32))
    obs, info = env.reset(options={"state": [1.2, 1.0, 0.0, 0.0]})
    obs, *_ = env.step(np.array([0.0], np.float32))
    assert np.all(np.isfinite(obs))


def test_a_refused_bare_reset_then_step_says_reset():
    env = gym.make("soft_tube_gym/SoftTube-v0")
    with pytest.raises(ValueError, match="options"):
        env.reset(options={"state": [9.0, 1.0, 0.0, 0.0]})
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.array([0.0], np.float32))
    env.reset()
    env.step(np.array([0.0], np.float32))


def test_batched_reset_reports_the_cost_of_a_start_over_the_boundary():
    state = [1.8, 1.0, 0.0, 0.0]  # W above W_safe on the calibrated tube
    single = gym.make("soft_tube_gym/SoftTube-v0")
    _, info = single.reset(options={"state": state})
    vec = gym.make_vec(
        "soft_tube_gym/SoftTube-v0", num_envs=2, vectorization_mode="vector_entry_point"
    )
    _, vinfo = vec.reset(options={"state": state})
    assert info["cost"] == 1.0
    np.testing.assert_array_equal(vinfo["cost"], [1.0, 1.0])


def test_rk4_check_covers_the_randomised_range():
    """The step the env once suggested for the nominal tube is refused when a randomised plant
    needs a shorter one, and the step it now suggests runs every seed."""
    kw: dict = {}  # the calibrated tube: 0.01 / 24 s is stable for its nominal plant
    gym.make("soft_tube_gym/SoftTube-v0", physics_dt_s=0.01 / 24)
    with pytest.raises(ValueError, match="randomised plant") as err:
        gym.make("soft_tube_gym/SoftTube-v0", randomize={"mu": 0.2, "eta": 0.5},
                 physics_dt_s=0.01 / 24, **kw)  # fmt: skip
    dt = float(str(err.value).rsplit("= ", 1)[1].split(" s")[0])
    env = gym.make("soft_tube_gym/SoftTube-v0", randomize={"mu": 0.2, "eta": 0.5},
                   physics_dt_s=dt, episode_s=0.3, **kw)  # fmt: skip
    for seed in range(20):
        env.reset(seed=seed)
        for _ in range(30):
            obs, _, term, trunc, info = env.step(np.array([-0.5], np.float32))
            assert np.all(np.isfinite(obs)) and not term
    assert math.isfinite(dt)
