"""The pneumatic supply (``valve=...``): its chamber law, the tube under it, and its shield.

The references here are independent of the code under test: SciPy's ODE solver for the
chamber's law, the NumPy reference dynamics (:mod:`soft_tube_gym.physics.dynamics`) with a
chamber solution written out in this file for the re-integration, and finite differences for
the energy balance behind the shield's terminal set.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from conftest import DEPTH_MATERIALS, DEPTHS, depth_settings
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad, solve_ivp

import soft_tube_gym  # noqa: F401 - registers the ids
from shields import kernels as SK
from shields import supply as SX
from shields.wrapper import MaterialSafetyShield, VectorMaterialSafetyShield
from soft_tube_gym.envs.soft_tube import SoftTubeEnv
from soft_tube_gym.envs.vector import SoftTubeVectorEnv
from soft_tube_gym.physics import dynamics as D
from soft_tube_gym.physics import kernels as PK
from soft_tube_gym.physics import valve as PV
from soft_tube_gym.physics.kernels import State
from soft_tube_gym.physics.params import TubeParams

TAU, FLOW = PV.DEFAULT_TIME_CONSTANT_S, PV.DEFAULT_FLOW_PA_S
#: the ranges of SoftTubeUnknownPlant-v0 (written out: a change there must not pass unseen)
UNKNOWN_PLANT = {"mu": (0.6, 1.4), "eta": (0.3, 3.0), "thickness": 0.15}


def _lag(_t: float, p: np.ndarray, u: float, tau: float, r: float) -> list[float]:
    return [float(np.clip((u - p[0]) / tau, -r, r))]


@pytest.mark.parametrize(
    ("pc", "u", "t"),
    [(0.0, 8000.0, 0.05), (8000.0, -2000.0, 0.03), (1000.0, 1500.0, 0.05), (-2000.0, 0.0, 0.1),
     (500.0, 500.0, 0.01), (7000.0, 0.0, 0.2), (0.0, 2500.0, 0.004)],
)  # fmt: skip
def test_the_chamber_law_matches_an_ode_solver(pc: float, u: float, t: float) -> None:
    """The closed form (a ramp at the flow limit, then an exponential) against SciPy's
    integration of ``dp/dt = clip((u - p)/tau, -r, r)``, in both regimes and across the
    knee."""
    ref = solve_ivp(_lag, (0.0, t), [pc], args=(u, TAU, FLOW), rtol=1e-11, atol=1e-9)
    assert ref.success
    ch = PV.chain(TubeParams().packed())
    assert ch.chamber_at(pc, u, t, TAU, FLOW) == pytest.approx(ref.y[0, -1], abs=1e-5)


@pytest.mark.parametrize("pc", [0.0, 250.0, 2999.0, 3001.0, 8000.0, -2000.0])
def test_the_vent_integral_is_the_integral_of_the_venting(pc: float) -> None:
    """``int |p_c| dt`` with the valve vented, by quadrature of the ODE's solution."""
    sol = solve_ivp(_lag, (0.0, 2.0), [pc], args=(0.0, TAU, FLOW), rtol=1e-12, atol=1e-10,
                    dense_output=True)  # fmt: skip
    ref, _ = quad(lambda t: abs(sol.sol(t)[0]), 0.0, 2.0, limit=400, points=[0.05, 0.08])
    assert PV.Valve().vent_integral(pc) == pytest.approx(ref, rel=1e-6, abs=1e-9)


def test_a_chamber_at_the_command_is_the_plain_tube_bit_for_bit() -> None:
    """With the chamber already at the command, the supplied tube is the plain tube: the
    same arithmetic, every bit."""
    p = TubeParams().packed()
    s = np.array([1.05, 1.01, 3.0, -0.5])
    plain = PK.chain(p).hold_state(p, s, 2500.0, 1e-4, 100, 7900.0)
    supplied = PV.chain(p).hold_supplied_state(
        p, s, 2500.0, 2500.0, 1e-4, 100, 7900.0, PV.Valve().packed()
    )
    assert supplied[:4] == plain[:4]
    assert supplied[4] == 2500.0 and supplied[5] == 2500.0
    assert supplied[6:] == plain[4:]


def test_the_supplied_tube_converges_at_fourth_order_in_the_lag() -> None:
    """In the lag's smooth regime (no flow limit reached), halving the physics step divides
    the error by about 16."""
    p = TubeParams().packed()
    ch = PV.chain(p)
    valve = PV.Valve(flow_pa_s=1e9).packed()
    s0 = np.array([1.0, 1.0, 0.0, 0.0])

    def end(dt: float) -> np.ndarray:
        n = round(0.02 / dt)
        r = ch.hold_supplied_state(p, s0, 0.0, 4000.0, dt, n, 1e9, valve)
        return np.array(r[:4])

    ref = end(2e-6)
    errors = [np.abs(end(dt) - ref).max() for dt in (1e-4, 5e-5, 2.5e-5)]
    orders = [math.log2(a / b) for a, b in zip(errors, errors[1:], strict=False)]
    assert all(3.6 < o < 4.4 for o in orders), (errors, orders)


def _power_factors(params: TubeParams, lam: np.ndarray) -> np.ndarray:
    """``G(lam)``: the work a unit pressure does per unit stretch rate, per unit wall area
    (from the reference's ``Fext`` and the projected areas)."""
    area = np.asarray(params.geometry.projected_areas_m2)
    return D.pressure_force(params, lam) / (area * lam)


def _lyapunov(params: TubeParams, s: np.ndarray) -> float:
    m = np.asarray(params.mass_diag_kg_m) / np.asarray(params.geometry.projected_areas_m2)
    return float(params.material.energy(s[0], s[1]) + np.sum(m * s[2:] ** 2 / (2 * s[:2])))


@pytest.mark.parametrize("u", [0.0, 3000.0, -1500.0])
def test_the_energy_balance_behind_the_terminal_set(u: float) -> None:
    """``dV/dt = -sum_i (dlam_i^2 / lam_i)(eta + m_i dlam_i / (2 lam_i)) + u G . dlam``, the
    balance the terminal set's bound rests on, by central differences of ``V`` along the
    reference dynamics."""
    params = TubeParams()
    m = np.asarray(params.mass_diag_kg_m) / np.asarray(params.geometry.projected_areas_m2)
    s = np.array([1.3, 0.95, 4.0, -1.5])
    h = 1e-7
    fwd = D.rk4_step(params, s, u, h)
    back = D.rk4_step(params, s, u, -h)
    numeric = (_lyapunov(params, fwd) - _lyapunov(params, back)) / (2 * h)
    lam, dlam = s[:2], s[2:]
    eta = params.damping_pa_s
    formula = -np.sum(dlam**2 / lam * (eta + m * dlam / (2 * lam)))
    formula += u * float(np.dot(_power_factors(params, lam), dlam))
    assert numeric == pytest.approx(formula, rel=1e-6, abs=1e-3)


@DEPTHS
def test_the_power_bound_holds_over_the_terminal_level_set(depth: str) -> None:
    """``|G . dlam| <= P_max`` at random states with ``V <= c`` (rates drawn up to the
    kinetic part's limit), for each material of the depth."""
    rng = np.random.default_rng(3)
    from conftest import TUBES

    for kind in DEPTH_MATERIALS[depth]:
        params = TUBES[kind]
        c = 0.9 * 7900.0 if kind == "neo_hookean" else 0.5 * params.material.shear_modulus_pa
        bound = SX.power_bound(params, c)
        worst = _worst_power(params, c, rng, 4000 if depth == "long" else 800)
        assert 0 < worst <= bound, (kind, worst, bound)


def _worst_power(params: TubeParams, c: float, rng: np.random.Generator, draws: int) -> float:
    """The largest ``|G . dlam|`` over ``draws`` random states of ``{V <= c}`` (stretches
    within ``exp(+-0.8)``, rates drawn up to the kinetic part's limit)."""
    m = np.asarray(params.mass_diag_kg_m) / np.asarray(params.geometry.projected_areas_m2)
    worst = 0.0
    for _ in range(draws):
        lam = np.exp(rng.uniform(-0.8, 0.8, 2))
        w = float(params.material.energy(lam[0], lam[1]))
        if not w < c:
            continue
        kin = rng.uniform(0, c - w) * rng.dirichlet([1.0, 1.0])
        dlam = np.sqrt(2 * kin * lam / m) * rng.choice([-1.0, 1.0], 2)
        assert _lyapunov(params, np.r_[lam, dlam]) <= c * (1 + 1e-9)
        worst = max(worst, abs(float(np.dot(_power_factors(params, lam), dlam))))
    return worst


@pytest.mark.parametrize("damping_pa_s", [TubeParams().damping_pa_s, 200.0])
def test_the_corners_constants_cover_every_plant_of_the_range(damping_pa_s: float) -> None:
    """Over a randomised range the filter's level ``c`` and ``P_max`` come from the range's
    corners (docs/model.md section 13): at plants drawn inside the range, the plant's own
    terminal level is at least ``c``, its own bound at most ``P_max``, and ``|G . dlam|``
    at random states of its ``{V <= c}`` stays under ``P_max``. At 200 Pa s (60 at the least
    damped corner) the rate condition binds and ``c`` is under ``W_safe``."""
    from shields.viability import terminal_level

    env = MaterialSafetyShield(
        SoftTubeEnv(valve=True, damping_pa_s=damping_pa_s, randomize=UNKNOWN_PLANT)
    )
    cfg = env.config
    level, power = cfg.viable_set.level_j_m3, cfg.supply.power_bound
    nominal = env.unwrapped.nominal_params
    assert power == max(SX.power_bound(p, level) for p in env.unwrapped.plant_corners)
    if damping_pa_s < 1000.0:
        assert level < 0.9 * env.unwrapped.w_safe
    rng = np.random.default_rng(7)

    @given(
        f_mu=st.floats(0.6, 1.4),
        f_eta=st.floats(0.3, 3.0),
        f_wall=st.floats(0.85, 1.15),
    )
    @settings(max_examples=12, deadline=None)
    def check(f_mu: float, f_eta: float, f_wall: float) -> None:
        plant = nominal.replace(
            material=nominal.material.with_shear_modulus(nominal.material.shear_modulus_pa * f_mu),
            damping_pa_s=nominal.damping_pa_s * f_eta,
            geometry=nominal.geometry.with_wall_factor(f_wall),
        )
        assert terminal_level([plant], cfg.packed_barriers) >= level
        assert SX.power_bound(plant, level) <= power
        assert 0 < _worst_power(plant, level, rng, 300) <= power

    check()


# --- the environment -----------------------------------------------------------------------


def test_a_valve_keeps_the_schema_and_adds_the_chamber_to_the_observation() -> None:
    plain, supplied = SoftTubeEnv(), SoftTubeEnv(valve=True, preview_steps=2)
    _, i0 = plain.reset(seed=1)
    obs, i1 = supplied.reset(seed=1, options={"state": [1.0, 1.0, 0.0, 0.0, 3000.0]})
    assert set(i0) == set(i1)
    assert supplied.observation_space.shape == (12,)
    assert obs[9] == pytest.approx(0.0)  # 3000 Pa is the middle of [-2000, 8000]
    assert i1["pressure"] == 3000.0 and i1["pressure_command"] == 0.0
    _, _, _, _, info = supplied.step(np.array([1.0], np.float32))
    assert info["pressure_command"] == 8000.0
    assert 3000.0 < info["pressure_mean"] < info["pressure"] < 8000.0
    assert supplied.state.shape == (5,) and supplied.state[4] == info["pressure"]


def test_the_single_and_batched_supplied_tubes_agree() -> None:
    kw = {"valve": True, "obs_delay_steps": 2, "obs_noise_std": 0.01, "preview_steps": 3}
    env, vec = SoftTubeEnv(**kw), SoftTubeVectorEnv(num_envs=2, **kw)
    obs, _ = env.reset(seed=4)
    vobs, _ = vec.reset(seed=4)
    np.testing.assert_array_equal(obs, vobs[0])
    rng = np.random.default_rng(0)
    for _ in range(60):
        a = rng.uniform(-1, 0.2, 1).astype(np.float32)
        obs, r, *_, info = env.step(a)
        vobs, vr, *_, vinfo = vec.step(np.stack([a, a]))
        np.testing.assert_array_equal(obs, vobs[0])
        assert r == vr[0] and info["pressure_mean"] == vinfo["pressure_mean"][0]
    assert set(info) == {k for k in vinfo if not k.startswith("_")}


@pytest.mark.parametrize(
    ("kwargs", "options", "match"),
    [({"valve": {"tau": 0.1}}, None, "unknown keys"),
     ({"valve": {"time_constant_s": -1.0}}, None, "time_constant_s"),
     ({"valve": {"flow_pa_s": float("nan")}}, None, "flow_pa_s"),
     ({"valve": "yes"}, None, "valve must be"),
     ({"valve": True}, {"state": [1.0, 1.0, 0.0, 0.0, 9000.0]}, "chamber pressure"),
     ({"valve": True}, {"state": [1.0, 1.0, 0.0]}, "chamber_pa"),
     ({}, {"state": [1.0, 1.0, 0.0, 0.0, 0.0]}, "needs valve=True")],
)  # fmt: skip
def test_bad_valves_and_starts_are_refused_by_name(kwargs, options, match) -> None:
    with pytest.raises(ValueError, match=match):
        SoftTubeEnv(**kwargs).reset(options=options)


# --- the shield ----------------------------------------------------------------------------


def _reference_replay(params: TubeParams, s0: np.ndarray, commands: list[float], n: int,
                      dt: float, tau: float, flow: float) -> np.ndarray:  # fmt: skip
    """The tube and chamber under held valve commands, by the NumPy reference dynamics and
    the chamber's law written out here: ``W`` (J/m^3) at every physics step."""

    def chamber(pc: float, u: float, t: float) -> float:
        gap = u - pc
        knee = flow * tau
        if abs(gap) <= knee:
            return u - gap * math.exp(-t / tau)
        ramp = (abs(gap) - knee) / flow
        left = abs(gap) - flow * t if t <= ramp else knee * math.exp(-(t - ramp) / tau)
        return u - math.copysign(left, gap)

    s, pc = np.array(s0[:4], dtype=float), float(s0[4])
    out = []
    for u in commands:
        for _ in range(n):
            p0, pm, p1 = pc, chamber(pc, u, dt / 2), chamber(pc, u, dt)
            k1 = D.state_derivative(params, s, p0)
            k2 = D.state_derivative(params, s + dt / 2 * k1, pm)
            k3 = D.state_derivative(params, s + dt / 2 * k2, pm)
            k4 = D.state_derivative(params, s + dt * k3, p1)
            s = s + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            pc = p1
            out.append(float(params.material.energy(s[0], s[1])))
    return np.array(out)


POLICIES = ("max", "bang_bang", "random", "vacuum_then_max", "boundary_chase")


def _policy(kind: str, rng: np.random.Generator, k: int, lam_t: float) -> float:
    if kind == "max":
        return 1.0
    if kind == "bang_bang":
        return 1.0 if (k // 3) % 2 == 0 else -1.0
    if kind == "random":
        return float(rng.uniform(-1, 1))
    if kind == "vacuum_then_max":
        return -1.0 if k < 10 else 1.0
    return 1.0 if lam_t < 1.72 else -1.0  # just past the boundary's stretch at rest


@DEPTHS
def test_the_supply_shield_keeps_every_physics_step_safe(depth: str) -> None:
    """The guarantee with a valve, for adversarial policies from certified starts, on the
    nominal tube and on plants drawn from the unknown plant's range: zero unsafe physics steps
    by the environment's count, and ``W <= W_safe`` at every physics step of the NumPy
    reference's replay of the applied commands on the episode's own plant."""

    @given(
        kind=st.sampled_from(DEPTH_MATERIALS[depth]),
        policy=st.sampled_from(POLICIES),
        seed=st.integers(0, 2**16),
        start=st.tuples(st.floats(1.0, 1.6), st.floats(-5.0, 5.0), st.floats(0.0, 6000.0)),
        tau=st.sampled_from([0.01, TAU, 0.1]),
        randomize=st.sampled_from([None, UNKNOWN_PLANT]),
    )
    @depth_settings(depth, long=40, fast=6)
    def check(kind, policy, seed, start, tau, randomize) -> None:
        from conftest import TUBES

        params = TUBES[kind]
        env = MaterialSafetyShield(
            SoftTubeEnv(
                material=params.material,
                valve={"time_constant_s": tau},
                w_safe_j_m3=_w_safe(params),
                episode_s=0.5,
                randomize=randomize,
            )  # fmt: skip
        )
        base = env.unwrapped
        s0 = [start[0], 1.0, start[1], 0.0, start[2]]
        try:
            env.reset(seed=seed, options={"state": s0})
        except ValueError as err:
            assert "outside what the shield of a tube with a valve" in str(err)
            return
        rng = np.random.default_rng(seed)
        applied, unsafe, statuses = [], 0, 0
        for k in range(base.max_episode_steps):
            a = _policy(policy, rng, k, float(base.state[0]))
            *_, info = env.step(np.array([a], np.float32))
            applied.append(info["shield"]["u_safe"])
            unsafe += info["unsafe_physics_steps"]
            statuses |= int(info["shield"]["status"])
        assert unsafe == 0
        assert not statuses & SK.STATUS_SAMPLED_FAILED
        w = _reference_replay(base.params, np.array(s0), applied, base.substeps,
                              base.physics_dt, tau, FLOW)  # fmt: skip
        assert w.size == len(applied) * base.substeps
        assert w.max() <= base.w_safe * (1 + 1e-9), w.max() / base.w_safe

    check()


def _w_safe(params: TubeParams) -> float:
    """A ``W_safe`` the default pressure range can reach: the calibrated tube's, or half the
    material's shear modulus."""
    if params == TubeParams():
        return 7900.0
    return 0.5 * params.material.shear_modulus_pa


def test_the_shield_holds_the_boundary_and_the_batched_form_agrees() -> None:
    """Full valve towards an unsafe target: the shield holds the tube at the boundary (within
    1 % of ``W_safe``) with zero unsafe steps, and the batched shield applies the same
    commands."""
    env = MaterialSafetyShield(SoftTubeEnv(valve=True))
    vec = VectorMaterialSafetyShield(SoftTubeVectorEnv(num_envs=2, valve=True))
    env.reset(seed=0, options={"targets": [1.9]})
    vec.reset(seed=0, options={"targets": [1.9]})
    w, unsafe = [], 0
    for _ in range(150):
        *_, info = env.step(np.array([1.0], np.float32))
        *_, vinfo = vec.step(np.ones((2, 1), np.float32))
        assert vinfo["shield"]["u_safe"][0] == info["shield"]["u_safe"]
        np.testing.assert_array_equal(vec.unwrapped.states[0], env.unwrapped.state)
        w.append(info["strain_energy_max"])
        unsafe += info["unsafe_physics_steps"] + int(vinfo["unsafe_physics_steps"].sum())
    assert unsafe == 0
    assert max(w[50:]) == pytest.approx(env.unwrapped.w_safe, rel=1e-2)
    assert max(w) <= env.unwrapped.w_safe
    assert set(info["shield"]) == {k for k in vinfo["shield"] if not k.startswith("_")}


def test_a_start_the_backup_cannot_hold_is_refused() -> None:
    env = MaterialSafetyShield(SoftTubeEnv(valve=True))
    with pytest.raises(ValueError, match="outside what the shield of a tube with a valve"):
        env.reset(options={"state": [1.65, 1.0, 30.0, 0.0, 8000.0]})
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.array([0.0], np.float32))
    env.reset(options={"state": [1.0, 1.0, 0.0, 0.0, 8000.0]})  # far from the boundary


@pytest.mark.parametrize(
    ("env_kwargs", "shield_kwargs", "match"),
    [({}, {"alpha1": 100.0}, "alpha1"),
     ({}, {"form": "paper"}, "form"),
     ({}, {"modulus_uncertainty": 0.1}, "modulus_uncertainty"),
     ({}, {"model_params": TubeParams(damping_pa_s=40.0)}, "model_params")],
)  # fmt: skip
def test_options_the_supply_shield_cannot_honour_are_refused(env_kwargs, shield_kwargs, match):
    with pytest.raises(ValueError, match=match):
        MaterialSafetyShield(SoftTubeEnv(valve=True, **env_kwargs), **shield_kwargs)
    # the defaults, given explicitly, are what the filter does anyway
    MaterialSafetyShield(SoftTubeEnv(valve=True), alpha1=2500.0, modulus_uncertainty=0.0)


def test_the_terminal_set_is_reached_by_the_backup_from_the_boundary() -> None:
    """From a state at the boundary with a full chamber, the backup's rollout (vacuum until
    the chamber can land on 0 Pa, then vented) reaches the terminal set safely, and the
    backup's command is inside the bounds."""
    env = MaterialSafetyShield(SoftTubeEnv(valve=True))
    env.reset(seed=0, options={"targets": [1.9]})
    for _ in range(80):
        env.step(np.array([1.0], np.float32))
    base, cfg = env.unwrapped, env.config
    p, B = base._packed, cfg.packed_barriers
    c = cfg.supply.record(*cfg.input_bounds, base.physics_dt)
    s = base.state
    ch = SX.chain(p)
    margin = ch.start_margin(p, B, s, c, base.substeps)
    assert margin >= 0.0
    w = float(base.params.material.energy(s[0], s[1]))
    u = ch.backup_command(s[4], State(*s[:4]), w, p, base.substeps, c[0])
    lo, hi = cfg.input_bounds
    assert lo <= u <= hi and (u < 0.0) == (s[4] > 0.0)


def test_the_parallel_supply_kernels_equal_the_serial_ones() -> None:
    """The multi-threaded batch kernels of the valve (used from PARALLEL_MIN_ROWS tubes, the
    batched shield's included) give the serial kernels' numbers exactly."""
    rng = np.random.default_rng(5)
    n = PK.PARALLEL_MIN_ROWS + 11
    S = np.column_stack([rng.uniform(1.0, 1.5, n), rng.uniform(0.95, 1.05, n),
                         rng.uniform(-1, 1, n), rng.uniform(-1, 1, n),
                         rng.uniform(0.0, 4000.0, n)])  # fmt: skip
    U = rng.uniform(-2000, 8000, n)
    P = np.tile(TubeParams().packed(), (n, 1))
    env = MaterialSafetyShield(SoftTubeEnv(valve=True))
    B, rec = env.config.packed_barriers, env.config.supply.record(-2000.0, 8000.0, 1e-4)
    valve = PV.Valve().packed()
    pv, sx = PV.chain(P), SX.chain(P)
    outs = []
    pairs = [(pv.hold_supplied_batch, sx.filtered_hold_batch),
             (pv.hold_supplied_batch_parallel, sx.filtered_hold_batch_parallel)]  # fmt: skip
    for hold, shielded in pairs:
        s_plain, plain = np.empty_like(S), np.empty(n, dtype=PV.SUPPLIED_DTYPE)
        hold(P, S, U, 1e-4, 100, 7900.0, valve, s_plain, plain)
        s_shield, mean, stats = np.empty_like(S), np.empty(n), np.empty(n, dtype=SK.BATCH_DTYPE)
        shielded(P, B, S, U, 100, 7900.0, rec, s_shield, mean, stats)
        outs.append((s_plain, plain, s_shield, mean, stats))
    for serial, par in zip(*outs, strict=True):
        np.testing.assert_array_equal(serial, par)
    assert outs[0][4]["intervened"].any() and not outs[0][4]["intervened"].all()
