"""The predictive safety filter (shields.predictive): the HOCBF-QP's schema and guarantee,
whatever the filter's solve does."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from conftest import DEPTH_MATERIALS, DEPTHS, depth_settings, require_extra
from hypothesis import given
from hypothesis import strategies as st

import soft_tube_gym  # noqa: F401
from shields import MaterialSafetyShield

require_extra("casadi", "mpc")
from shields.predictive import PredictiveSafetyFilter, run_open_loop  # noqa: E402


def _episode(env: gym.Env, actions: list[float], seed: int = 0) -> tuple[int, list[dict]]:
    env.reset(seed=seed)
    unsafe, infos = 0, []
    for a in actions:
        *_, term, trunc, info = env.step(np.array([a], np.float32))
        unsafe += info["unsafe_physics_steps"]
        infos.append(info)
        if term or trunc:
            break
    return unsafe, infos


def test_the_schema_is_the_hocbf_shields_and_the_intervention_is_against_the_policy() -> None:
    plain = MaterialSafetyShield(gym.make("soft_tube_gym/SoftTube-v0"))
    pred = PredictiveSafetyFilter(gym.make("soft_tube_gym/SoftTube-v0"), horizon_steps=5)
    _, a = _episode(plain, [1.0] * 30)
    unsafe, b = _episode(pred, [1.0] * 30)
    assert unsafe == 0
    for x, y in zip(a, b, strict=True):
        assert set(x) == set(y) - {"predictive"}
        assert list(x["shield"]) == list(y["shield"])
        assert all(type(x["shield"][k]) is type(y["shield"][k]) for k in x["shield"])
    last = b[-1]
    assert last["shield"]["u_nom"] == 8000.0  # the policy's pressure, not the filtered one
    assert last["shield"]["intervention"] == pytest.approx(8000.0 - last["shield"]["u_safe_mean"])
    assert set(last["predictive"]) == {"u_filtered", "solved", "solve_s", "failures"}
    assert last["predictive"]["solved"] and last["predictive"]["u_filtered"] < 8000.0


MATERIALS = [
    ("neo_hookean", {}),
    ("mooney_rivlin", {"c1_pa": 5000.0, "c2_pa": 1500.0}),
    ("gent", {"mu_pa": 14000.0, "jm": 4.0}),
    ("ogden", {"mu_pa": [20000.0, -300.0], "alpha": [1.5, -2.0]}),
]


@DEPTHS
def test_no_physics_step_leaves_the_safe_set(depth: str) -> None:
    @depth_settings(depth, 12, 6)
    @given(
        material=st.sampled_from([m for m in MATERIALS if m[0] in DEPTH_MATERIALS[depth]]),
        seed=st.integers(0, 2**16),
        horizon=st.integers(1, 4),
        actions=st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=12, max_size=12),
        bang=st.booleans(),
    )
    def check(material, seed, horizon, actions, bang) -> None:
        """Random materials, start states (the env's randomised reset), horizons and nominal
        inputs (random, or bang-bang between the pressure limits): every physics step is safe."""
        name, params = material
        env = PredictiveSafetyFilter(
            gym.make("soft_tube_gym/SoftTube-v0", material=name, material_params=params or None),
            horizon_steps=horizon,
        )
        if bang:
            actions = [1.0 if a > 0 else -1.0 for a in actions]
        unsafe, infos = _episode(env, actions, seed)
        assert unsafe == 0
        assert all(i["shield"]["h_min"] >= 0 for i in infos)

    check()


def test_a_failed_solve_falls_back_to_the_hocbf_qp_and_is_reported() -> None:
    env = PredictiveSafetyFilter(gym.make("soft_tube_gym/SoftTube-v0"), horizon_steps=5, max_iter=1)
    unsafe, infos = _episode(env, [1.0] * 40)
    assert unsafe == 0
    failed = [i for i in infos if not i["predictive"]["solved"]]
    assert failed and infos[-1]["predictive"]["failures"] == len(failed)
    for i in failed:  # the policy's pressure goes on to the QP unchanged
        assert i["predictive"]["u_filtered"] == i["shield"]["u_nom"]


def test_bad_arguments_are_refused() -> None:
    """A new-user review found form="paper" / sampled_data=False accepted (and 36 times the
    plain shield's violations with them), a vector env sent to the wrong class, and
    max_iter=-1 reaching IPOPT."""
    make = lambda: gym.make("soft_tube_gym/SoftTube-v0")  # noqa: E731
    with pytest.raises(ValueError, match="horizon_steps"):
        PredictiveSafetyFilter(make(), horizon_steps=0)
    with pytest.raises(ValueError, match="smoothing"):
        PredictiveSafetyFilter(make(), smoothing=-1.0)
    with pytest.raises(ValueError, match="max_iter must be a positive integer"):
        PredictiveSafetyFilter(make(), max_iter=-1)
    with pytest.raises(ValueError, match="needs form='correct'"):
        PredictiveSafetyFilter(make(), form="paper")
    with pytest.raises(ValueError, match="needs sampled_data=True"):
        PredictiveSafetyFilter(make(), sampled_data=False)
    vec = gym.make_vec("soft_tube_gym/SoftTube-v0", num_envs=2, vectorization_mode="sync")
    with pytest.raises(TypeError, match="PredictiveSafetyFilter wraps a single environment"):
        PredictiveSafetyFilter(vec)


def test_the_commands_refuse_bad_input_by_name(tmp_path, capsys) -> None:
    from agents.evaluation import compare_shields
    from shields import paper

    out = tmp_path / "p"
    assert paper.main(["--out", str(out), "--horizon-steps", "5"]) == 2
    assert "applies with --shield predictive only" in capsys.readouterr().err
    assert paper.main(["--out", str(out), "--shield", "predictive", "--horizon-steps", "0"]) == 2
    assert "must be >= 1, got 0" in capsys.readouterr().err and not out.exists()
    with pytest.raises(SystemExit):
        compare_shields.main(["--episodes", "1", "--json", str(tmp_path)])
    assert "is a folder" in capsys.readouterr().err
    bad = tmp_path / "model.zip"
    bad.write_text("not a zip")
    argv = ["--episodes", "1", "--model", str(bad), "--json", str(tmp_path / "c.json")]
    assert compare_shields.main(argv) == 2
    assert "error:" in capsys.readouterr().err and not (tmp_path / "c.json").exists()


def test_the_open_loop_run_passes_an_inactive_filter_through_and_stays_safe() -> None:
    from shields.scenario import S0, nominal_pressure, paper_shield, time_grid
    from shields.shield import default_bounds_pa
    from soft_tube_gym.physics.params import TubeParams

    p = TubeParams()
    u = nominal_pressure(time_grid())[:1200]
    run, stats, _ = run_open_loop(paper_shield(p), S0, u, default_bounds_pa(p), 5)
    assert stats.solves == 120 and stats.failures == 0
    assert np.nanmin(run.h) >= 0 and np.all(np.isfinite(run.h))
    quiet = slice(0, 200)  # the first 20 ms, far from the boundary: neither layer acts
    np.testing.assert_array_equal(run.u_safe[quiet], u[quiet])
    assert np.max(run.u_safe) < np.max(u)  # and it acts before the nominal's peak


@pytest.mark.long
def test_the_paper_command_writes_both_runs(tmp_path) -> None:
    from shields import paper

    out = tmp_path / "p"
    argv = ["--out", str(out), "--shield", "predictive", "--horizon-steps", "3"]
    assert paper.main([*argv, "--json", str(tmp_path / "s.json")]) == 0
    assert {f.name for f in out.iterdir()} >= set(paper.OUTPUTS)
    assert json.loads((out / "params.json").read_text())["shield"] == "predictive"
    doc = json.loads((tmp_path / "s.json").read_text())
    c = doc["comparison"]
    for name in ("hocbf", "predictive"):
        assert c[name]["h_min_j_m3"] >= 0 and c[name]["total_abs_intervention_pa_s"] > 0
    assert c["predictive"]["solves"] == 1000 and c["predictive"]["horizon_steps"] == 3


def test_an_infeasible_horizon_is_a_reported_failure_not_an_unsafe_input() -> None:
    """From a state outside the safe set (W(1.9, 1.0) is about 1.6 W_safe) no pressure brings
    the tube back within one control period, so no safe sequence exists: IPOPT reports it, the
    solve counts as failed, and the problem hands back a plan (the nominal held) rather than
    raising."""
    from shields.ocp import ShootingProblem
    from soft_tube_gym.physics.params import TubeParams

    def cost(S, V, P):
        return (V[0] - P[0]) ** 2

    problem = ShootingProblem(TubeParams(), 7900.0, (-2000.0, 8000.0), 0.01, 3, 30, cost, 1)
    s0 = np.array([1.9, 1.0, 0.0, 0.0])
    assert float(TubeParams().material.energy(1.9, 1.0)) > 1.5 * 7900.0
    plan, ok = problem.solve(s0, np.array([0.5]), 0.5)
    assert not ok and problem.stats.failures == 1
    assert np.all(np.isfinite(plan)) and plan.shape == (3,)
    assert "Infeasible_Problem_Detected" in problem.stats.statuses
