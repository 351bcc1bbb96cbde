"""The safety QP: closed form vs OSQP vs brute force, and the infeasible cases.

``min 1/2 (u - u_nom)^2  s.t.  a_i u <= b_i,  lo <= u <= hi``. Feasible problems are built
around a known feasible input ``u_star``; the brute-force reference searches a dense grid
between ``u_nom`` and ``u_star`` (the optimum, a projection onto an interval that holds
``u_star``, lies between them), keeping the feasible points, so it shares no logic with either
solver.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from shields import OSQPProjector, Status, project_closed_form

pytestmark = pytest.mark.filterwarnings("ignore:The default value of raise_error")

INF = math.inf
_OSQP = {m: OSQPProjector(m) for m in (1, 2, 3)}


@st.composite
def feasible_problems(draw):
    """Rows with random signs and scales (1e-2 .. 1e6) that all hold at ``u_star``."""
    m = draw(st.integers(1, 3))
    u_star = draw(st.floats(-2e4, 2e4))
    a, b = [], []
    for _ in range(m):
        sign = draw(st.sampled_from([-1.0, 1.0]))
        scale = 10.0 ** draw(st.floats(-2.0, 6.0))
        room = draw(st.floats(1e-3, 3e4))  # Pa between u_star and this row's limit
        a.append(sign * scale)
        b.append(sign * scale * u_star + scale * room)
    lo = u_star - draw(st.floats(1e-3, 3e4)) if draw(st.booleans()) else -INF
    hi = u_star + draw(st.floats(1e-3, 3e4)) if draw(st.booleans()) else INF
    u_nom = draw(st.floats(-5e4, 5e4))
    return np.array(a), np.array(b), u_nom, lo, hi, u_star


def brute_force(a, b, u_nom, lo, hi, u_star, n=200_001) -> tuple[float, float]:
    """Nearest feasible grid point to ``u_nom`` on ``[u_nom, u_star]``; returns it and the step."""
    grid = np.linspace(min(u_nom, u_star), max(u_nom, u_star), n)
    grid = np.append(grid, u_star)
    tol = 1e-12 * (np.abs(b) + np.abs(a) * np.abs(grid[:, None]))
    ok = np.all(a * grid[:, None] - b <= tol, axis=1) & (grid >= lo) & (grid <= hi)
    best = grid[ok][np.argmin(np.abs(grid[ok] - u_nom))]
    return float(best), float(abs(u_nom - u_star) / (n - 1))


def _feasible_width(a, b, lo, hi) -> float:
    """The width (Pa) of the inputs that satisfy every row ``a_i u <= b_i`` and the bounds."""
    upper = min([hi, *(bi / ai for ai, bi in zip(a, b, strict=True) if ai > 0)])
    lower = max([lo, *(bi / ai for ai, bi in zip(a, b, strict=True) if ai < 0)])
    return upper - lower


def _close(x: float, y: float, rel: float = 1e-6) -> bool:
    return abs(x - y) <= rel * max(abs(x), abs(y), 1.0)


@settings(max_examples=300)
@given(feasible_problems())
# OSQP stalled on this one (100,000 iterations, twice) with its own rho interval; see
# OSQPProjector._settings
@example((np.array([-1.0, -1.0]), np.array([-2838.87274588, 0.0]), -2.098e-109, 2839.999,
          math.inf, 2840.0))  # fmt: skip
def test_closed_form_equals_osqp_on_feasible_problems(problem) -> None:
    a, b, u_nom, lo, hi, _ = problem
    cf = project_closed_form(a, b, u_nom, lo, hi)
    qp = _OSQP[len(a)].solve(a, b, u_nom, lo, hi)
    assert _close(cf.u, qp.u), (cf, qp)
    # the closed form is exactly feasible and says so
    assert cf.status in (Status.ACTIVE, Status.INACTIVE), cf
    assert cf.slack == 0.0
    assert lo <= cf.u <= hi
    assert np.all(a * cf.u <= b + 1e-12 * (np.abs(b) + np.abs(a * cf.u)))
    assert (cf.status == Status.INACTIVE) == (cf.u == u_nom)
    if _feasible_width(a, b, lo, hi) < 1e-6 * max(1.0, abs(cf.u)):
        # thinner than OSQP resolves: a feasible interval 2e-3 Pa wide at -8165 Pa came back
        # 'primal infeasible' even from a cold solve in CI; its least-violation input is the
        # closed form's to 1e-6 (checked above), and test_closed_form_equals_brute_force
        # checks the closed form on such problems without OSQP
        return
    # OSQP itself solved it (perhaps after a cold restart): nothing substituted
    assert qp.solver_status.endswith("solved") and "infeasible" not in qp.solver_status, qp
    assert qp.status in (Status.ACTIVE, Status.INACTIVE)
    if abs(cf.u - u_nom) > 1e-6 * max(abs(u_nom), 1.0):  # clear of the tie
        assert qp.status == cf.status == Status.ACTIVE
    assert qp.slack <= 1e-6 * max(1.0, float(np.max(np.abs(b))))


def test_a_warm_start_never_declares_a_feasible_problem_infeasible() -> None:
    """A narrow feasible interval (2e-3 Pa wide at -8165 Pa; CI's hypothesis run found it)
    solved right after another problem: warm-started OSQP returned 'primal infeasible' for 39
    of 300 such first problems, and the projector reported INFEASIBLE with the least-violation
    input. A warm solve that does not end solved is now confirmed cold."""
    a, b = np.array([1.0, 0.10647871]), np.array([10294.23982363, -869.40025085])
    u_nom, lo, hi = -1156.1242304020925, -8165.016678880898, -8145.015678880898
    cf = project_closed_form(a, b, u_nom, lo, hi)
    assert cf.status == Status.ACTIVE
    rng = np.random.default_rng(0)
    restarted = 0
    for _ in range(300):
        p = OSQPProjector(2)
        a0 = rng.choice([-1.0, 1.0], 2) * 10 ** rng.uniform(-2, 6, 2)
        us = rng.uniform(-2e4, 2e4)
        b0 = a0 * us + np.abs(a0) * rng.uniform(1e-3, 3e4, 2)
        p.solve(
            a0, b0, rng.uniform(-5e4, 5e4), us - rng.uniform(1e-3, 3e4), us + rng.uniform(1e-3, 3e4)
        )
        qp = p.solve(a, b, u_nom, lo, hi)
        assert qp.status == Status.ACTIVE and _close(qp.u, cf.u), qp
        restarted += "cold restart" in qp.solver_status
    assert restarted > 10  # the warm start did fail, and the restart is what solved it


@settings(max_examples=60)
@given(feasible_problems())
def test_closed_form_equals_brute_force(problem) -> None:
    a, b, u_nom, lo, hi, u_star = problem
    cf = project_closed_form(a, b, u_nom, lo, hi)
    best, step = brute_force(a, b, u_nom, lo, hi, u_star)
    assert abs(cf.u - best) <= step * (1 + 1e-9) + 1e-9 * max(abs(best), 1.0), (cf, best, step)


@pytest.mark.parametrize(
    ("a", "b", "u_nom", "lo", "hi", "expect"),
    [
        ([2.0], [10.0], 3.0, -INF, INF, 3.0),  # inactive
        ([2.0], [10.0], 30.0, -INF, INF, 5.0),  # upper row binds
        ([-4.0], [8.0], -30.0, -INF, INF, -2.0),  # lower row binds
        ([1.0, 3.0], [10.0, 6.0], 50.0, -INF, INF, 2.0),  # tighter row wins
        ([1.0, -1.0], [10.0, 5.0], -50.0, -INF, INF, -5.0),
        ([1.0], [10.0], -3.0, 5.0, 20.0, 5.0),  # bound binds, rows still hold
        ([1.0], [10.0], 3.0, 0.0, 2.0, 2.0),
        ([1.0], [1e300], 7.0, -INF, INF, 7.0),
    ],
)
def test_hand_computed_projections(a, b, u_nom, lo, hi, expect) -> None:
    cf = project_closed_form(a, b, u_nom, lo, hi)
    qp = OSQPProjector(len(a)).solve(a, b, u_nom, lo, hi)
    assert qp.solver_status == "solved"
    for res in (cf, qp):
        assert res.u == pytest.approx(expect, rel=1e-9, abs=1e-9)
        assert res.status != Status.INFEASIBLE
        assert (res.status == Status.INACTIVE) == (expect == u_nom)
        assert res.slack == pytest.approx(0.0, abs=1e-9)


def _least_violation_ref(a, b, lo, hi) -> float:
    """Minimiser over [lo, hi] of the largest violation in Pa, max_i (a_i u - b_i) / |a_i|."""
    grid = np.linspace(lo, hi, 400_001)
    live = (a != 0) & np.isfinite(a) & np.isfinite(b)
    viol = np.max((a[live] * grid[:, None] - b[live]) / np.abs(a[live]), axis=1)
    return float(grid[np.argmin(viol)])


INFEASIBLE = {
    # rows conflict with the bounds: u <= -100 but u >= 0
    "row_vs_bounds": ([1.0], [-100.0], 500.0, 0.0, 1e4),
    "row_vs_bounds_from_below": ([-2.0], [-3e4], 0.0, -1e4, 1e4),  # u >= 15000 > hi
    # rows conflict with each other: u <= -100 and u >= 100
    "rows_vs_rows": ([1.0, -1.0], [-100.0, -100.0], 50.0, -1e4, 1e4),
    "rows_vs_rows_scaled": ([4.0, -0.5, 1.0], [-400.0, -150.0, 1e6], -7.0, -1e4, 1e4),
    "rows_vs_rows_and_bounds": ([1.0, -1.0], [-1000.0, -3000.0], 50.0, 2500.0, 1e4),
    # a vanishing coefficient with b < 0: no input meets 0 u <= -5
    "zero_coefficient": ([0.0, 1.0], [-5.0, 100.0], 50.0, -1e4, 1e4),
    "zero_coefficient_alone": ([0.0], [-5.0], -2e4, -1e4, 1e4),
}


@pytest.mark.parametrize("case", list(INFEASIBLE))
def test_infeasible_rows_give_bounded_least_violation(case: str) -> None:
    a, b, u_nom, lo, hi = INFEASIBLE[case]
    a, b = np.array(a), np.array(b)
    cf = project_closed_form(a, b, u_nom, lo, hi)
    assert cf.status == Status.INFEASIBLE
    assert lo <= cf.u <= hi and math.isfinite(cf.u)
    assert cf.slack > 0
    assert cf.slack == pytest.approx(float(np.max(a * cf.u - b)), rel=1e-12)
    live = a != 0
    if np.any(a[live] * cf.u - b[live] > 0):  # a row that u can change is violated
        assert cf.u == pytest.approx(_least_violation_ref(a, b, lo, hi), abs=0.1)
    else:  # only the dead row is violated: u still solves the QP of the other rows
        ok = project_closed_form(a[live], b[live], u_nom, lo, hi) if live.any() else None
        assert cf.u == (ok.u if ok else min(max(u_nom, lo), hi))
    # OSQP detects the infeasibility itself and its least-violation problem gives the answer
    qp = OSQPProjector(len(a)).solve(a, b, u_nom, lo, hi)
    _assert_same_infeasible(qp, cf, only_dead=not np.any(a[live] * cf.u - b[live] > 0))


def _assert_same_infeasible(qp, cf, only_dead: bool) -> None:
    assert qp.status == Status.INFEASIBLE
    if only_dead:  # the rows u can change are feasible: OSQP solved them directly
        assert qp.solver_status == "solved", qp
    else:
        assert qp.solver_status == "primal infeasible; least violation: solved", qp
    assert qp.u == pytest.approx(cf.u, rel=1e-6, abs=1e-6), (qp, cf)
    assert qp.slack == pytest.approx(cf.slack, rel=1e-6, abs=1e-6), (qp, cf)


@pytest.mark.parametrize(
    ("a", "b"),
    [
        ([math.nan], [1.0]),
        ([1.0], [math.nan]),
        ([math.nan, 2.0], [1.0, 50.0]),
        ([2.0, 1.0], [50.0, math.inf]),
        ([math.inf], [1.0]),
        ([-math.inf, 1.0], [1.0, 40.0]),
    ],
)
def test_non_finite_rows_are_infeasible_never_nan(a, b) -> None:
    lo, hi = -1e4, 1e4
    for u_nom in (100.0, -3e4, 3e4):
        cf = project_closed_form(a, b, u_nom, lo, hi)
        assert cf.status == Status.INFEASIBLE
        assert math.isfinite(cf.u) and lo <= cf.u <= hi
        assert cf.slack == math.inf  # a non-finite row counts as infinitely violated
        finite = np.isfinite(a) & np.isfinite(b)
        if finite.any():  # the finite rows still shape the answer
            sub = project_closed_form(np.array(a)[finite], np.array(b)[finite], u_nom, lo, hi)
            assert cf.u == sub.u
        qp = OSQPProjector(len(a)).solve(a, b, u_nom, lo, hi)
        assert qp.status == Status.INFEASIBLE and qp.slack == math.inf
        assert qp.solver_status.endswith("solved"), qp
        assert qp.u == pytest.approx(cf.u, rel=1e-6, abs=1e-6), (qp, cf)


def test_osqp_never_calls_the_closed_form(monkeypatch) -> None:
    """The reference must not fall back to the code it checks: with the closed form (Python
    and compiled) made to fail, OSQP still answers feasible, infeasible and invalid rows."""
    import shields.qp as qp_module

    def boom(*args, **kwargs):
        raise AssertionError("the OSQP path called the closed form")

    monkeypatch.setattr(qp_module, "project_closed_form", boom)
    monkeypatch.setattr(qp_module.SK, "project", boom)
    proj = OSQPProjector(2)
    assert proj.solve([4.0, -1.0], [10.0, 3.0], 20.0).u == pytest.approx(2.5, rel=1e-9)
    res = proj.solve([1.0, -1.0], [-100.0, -100.0], 50.0, -1e4, 1e4)
    assert res.status == Status.INFEASIBLE and res.u == pytest.approx(0.0, abs=1e-6)
    res = proj.solve([math.nan, 1.0], [1.0, 40.0], 100.0, -1e4, 1e4)
    assert res.status == Status.INFEASIBLE and res.u == pytest.approx(40.0, abs=1e-6)


def test_osqp_recovers_after_an_infeasible_or_invalid_problem() -> None:
    proj = OSQPProjector(2)
    for a, b in (([1.0, -1.0], [-100.0, -100.0]), ([math.nan, 1.0], [1.0, 2.0])):
        proj.solve(a, b, 0.0)
        res = proj.solve([4.0, -1.0], [10.0, 3.0], 20.0)
        assert res.u == pytest.approx(2.5, rel=1e-9) and res.status == Status.ACTIVE


def test_bad_bounds_and_shapes_raise() -> None:
    with pytest.raises(ValueError, match="lo <= hi"):
        project_closed_form([1.0], [1.0], 0.0, lo=1.0, hi=0.0)
    with pytest.raises(ValueError, match="lo <= hi"):
        project_closed_form([1.0], [1.0], 0.0, lo=math.nan, hi=0.0)
    with pytest.raises(ValueError, match="lo <= hi"):
        OSQPProjector(1).solve([1.0], [1.0], 0.0, lo=1.0, hi=0.0)
    with pytest.raises(ValueError, match="rows"):
        project_closed_form([1.0, 2.0], [1.0], 0.0)
    with pytest.raises(ValueError, match="rows"):
        OSQPProjector(2).solve([1.0], [1.0], 0.0)
    with pytest.raises(ValueError, match="m="):
        OSQPProjector(0)


def test_nan_nominal_never_reaches_the_plant() -> None:
    from shields import HOCBFShield
    from shields.kernels import project as kernel_project
    from soft_tube_gym.physics import TubeParams

    a, b = np.array([2.0]), np.array([10.0])
    u, status, slack = kernel_project(a, b, 1, float("nan"), -5.0, 20.0)
    assert u == 0.0 and status == Status.INFEASIBLE and slack == float("inf")
    u, status, _ = kernel_project(a, b, 1, float("nan"), 8.0, 20.0)
    assert u == 8.0 and status == Status.INFEASIBLE  # bounded even though the row says <= 5
    shield = HOCBFShield(TubeParams())
    with pytest.raises(ValueError, match="u_nom"):
        shield.project([1.0, 1.0, 0.0, 0.0], float("nan"))
    with pytest.raises(ValueError, match="u_nom"):
        shield.run([1.0, 1.0, 0.0, 0.0], [0.0, float("inf")])
