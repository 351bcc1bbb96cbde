"""The graded benchmark (agents.evaluation.benchmark): its fast PID scorer against the plain
evaluation, the privileged NMPC's plant and state, the previewing controllers, the command."""

from __future__ import annotations

import copy
import json
import math
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from conftest import require_extra

from agents.controllers.baselines import PIDPolicy
from agents.evaluation import benchmark as B
from agents.evaluation.evaluate import TUNING_SEED, ModelPolicy, evaluate
from shields import MaterialSafetyShield
from soft_tube_gym.physics.params import TubeParams


@pytest.mark.parametrize("name", ["SoftTubeUnknownPlant-v0", "SoftTubeTracking-v0"])
def test_the_batched_pid_score_is_the_plain_evaluation(name: str) -> None:
    """The tuning search scores a PID on a batch of tubes; the same PID through
    agents.evaluation.evaluate, one episode at a time, gives the same RMSE against the
    reachable target (the fast path against the plain reference), to the summation order:
    both feed the environment float32 actions (float64 ones had differed by 1e-8, which the
    shield's switching grew to 5e-6 of the score)."""
    setup = B.TaskSetup.of(name)
    cfg = setup.config
    pid = PIDPolicy(cfg.params, 2e4, 1e4, 100.0, lookahead=min(cfg.preview_steps, 5))
    fast = B.batch_score(setup, pid, 3, TUNING_SEED)
    plain, _ = evaluate(
        pid, True, episodes=3, seed=TUNING_SEED, env_kwargs=setup.kwargs,
        reset_policy=pid.reset, reach=setup.reach,
    )  # fmt: skip
    assert fast == pytest.approx(plain.reachable_rmse, rel=1e-12)


@pytest.mark.parametrize("name", ["SoftTubeUnknownPlant-v0", "SoftTubePneumatic-v0"])
def test_the_reachable_stretch_is_where_the_shield_holds_each_plant(name: str) -> None:
    """At maximum pressure (or, with a valve, the valve fully open) under the task's shield a
    plant settles at the benchmark's reachable stretch for it (independently: the tube
    itself, stepped 2 s). The fixed model's robust margins cost reach; the valve's shield,
    whose model is each episode's plant, holds the plant's own ``W_safe``."""
    setup = B.TaskSetup.of(name)
    env = MaterialSafetyShield(gym.make(B.TASKS[setup.name].id, episode_s=2.0))
    assert setup.model_is_plant == (name == "SoftTubePneumatic-v0")
    reached = []
    for seed in (0, 1, 2):
        env.reset(seed=seed)
        for _ in range(200):
            env.step(np.array([1.0], np.float32))
        lam, plant = float(env.unwrapped.state[0]), env.unwrapped.params
        reached.append((lam, setup.reach(plant)))
        assert plant != env.unwrapped.nominal_params  # a drawn plant
    for lam, reach in reached:
        assert reach - 0.01 < lam <= reach + 1e-3, reached
    # W and the equilibrium pressure both scale with the modulus, so where the pressure range
    # does not bind the limit's stretch is the same for every plant: under the bare tube's
    # 1.705 with the robust margins, at it without (a thick wall may stop short of it at the
    # top of the pressure range, as seeds 0 and 1 do on the valve's task).
    if setup.model_is_plant:
        assert all(r < 1.706 for _, r in reached) and max(r for _, r in reached) > 1.7
    else:
        assert all(r < 1.7 for _, r in reached)


def test_the_tuning_search_finds_the_grid_point_with_the_lowest_score() -> None:
    setup = B.TaskSetup.of("SoftTubeTracking-v0")
    grid = {"kp": [1e4, 2e4], "ki": [0.0], "kd": [0.0, 300.0]}
    best, rmse = B.tune_pid_on_task(setup, 2, progress=False, grid=grid)
    cfg = setup.config
    scores = {}
    for kp in grid["kp"]:
        for kd in grid["kd"]:
            pid = PIDPolicy(cfg.params, kp, 0.0, kd)
            scores[(kp, kd)] = B.batch_score(setup, pid, 2, TUNING_SEED)
    kp, kd = min(scores, key=scores.get)
    assert (best["kp"], best["kd"]) == (kp, kd)
    assert rmse <= scores[(kp, kd)]  # the lookahead search can only improve it
    # anticipation pays on a moving reference: the tuned lookahead is ahead of the target
    assert best["lookahead"] > 0 and rmse < scores[(kp, kd)]


def test_the_pid_lookahead_reads_the_preview_and_refuses_without_one() -> None:
    p = TubeParams()
    obs = np.zeros((1, 12))
    obs[0, :5] = [1.2, 1.0, 0.0, 0.0, 1.2]
    obs[0, 9:] = [1.3, 1.4, 1.5]
    near, far = PIDPolicy(p, 0.0, 0.0, 0.0, lookahead=1), PIDPolicy(p, 0.0, 0.0, 0.0, lookahead=3)
    now = PIDPolicy(p, 0.0, 0.0, 0.0)
    a = [float(c.batch(obs.copy(), np.zeros(1))[0, 0]) for c in (now, near, far)]
    assert a[0] < a[1] < a[2]  # feedforward of 1.2, 1.3, 1.5
    with pytest.raises(ValueError, match="preview_steps >= 4"):
        PIDPolicy(p, 0.0, 0.0, 0.0, lookahead=4).batch(obs.copy(), np.zeros(1))


def test_the_pid_lookahead_reads_the_preview_after_a_valves_chamber_entry() -> None:
    """With a valve the chamber pressure is entry 9 and the preview starts at 10: the PID's
    feedforward ``k`` steps ahead is the static inverse of the k-th previewed target of a
    real observation (gains zero: the action is the feedforward alone), never the chamber's
    entry; a first preview entry that is neither 9 nor 10 is refused by name."""
    env = gym.make("soft_tube_gym/SoftTube-v0", valve=True, reference="moving", preview_steps=3)
    cfg = env.unwrapped.config
    assert cfg.preview_start == 10
    obs, _ = env.reset(seed=0)
    for _ in range(40):
        obs, *_ = env.step(np.array([0.5], np.float32))
    obs = np.asarray(obs, dtype=np.float64)[None, :]
    p = cfg.params
    for k in (1, 2, 3):
        ahead = PIDPolicy(p, 0.0, 0.0, 0.0, lookahead=k, preview_start=cfg.preview_start)
        shown = obs.copy()
        shown[0, 4] = obs[0, 10 + k - 1]  # that previewed target as the current one
        expected = PIDPolicy(p, 0.0, 0.0, 0.0).batch(shown, np.zeros(1))
        assert ahead.batch(obs.copy(), np.zeros(1))[0, 0] == expected[0, 0]
    with pytest.raises(ValueError, match="preview_start must be 9"):
        PIDPolicy(p, 0.0, 0.0, 0.0, lookahead=1, preview_start=11)


def test_the_nmpc_substeps_keep_rk4_stable_on_a_damped_plant() -> None:
    from soft_tube_gym.physics.stability import check_rk4

    cfg = B.TaskSetup.of("SoftTubeUnknownPlant-v0").config
    damped = cfg.params.replace(damping_pa_s=3.0 * cfg.params.damping_pa_s)
    n = B.nmpc_substeps(damped, cfg, 7900.0)
    assert n > 30
    assert check_rk4(damped, cfg.control_period_s / n, 7900.0, 8000.0).stable
    assert B.nmpc_substeps(cfg.params, cfg, 7900.0) == 30


def test_bad_arguments_are_refused_before_any_work(tmp_path, capsys) -> None:
    out = tmp_path / "b.json"
    assert B.main(["--tasks", "SoftTubeTraking-v0", "--json", str(out)]) == 2
    assert "SoftTubeTracking-v0" in capsys.readouterr().err
    assert B.main(["--episodes", "0", "--json", str(out)]) == 2
    assert B.main(["--json", str(tmp_path)]) == 2
    assert B.main(["--jobs", "0", "--json", str(out)]) == 2
    for bad, named in (["sca=100"], "'sca' is not one of"), (["sac=0"], ">= 1"), (["1e5"], "1e5"):
        assert B.main(["--agent-steps", *bad, "--json", str(out)]) == 2
        assert named in capsys.readouterr().err
    # a budget for an algorithm --agents does not train is a mistake, not a full-size run
    assert B.main(["--agents", "ppo", "--agent-steps", "td3=256", "--json", str(out)]) == 2
    assert "gives a budget to ['td3'], which --agents does not train" in capsys.readouterr().err
    assert not out.exists()


def test_agent_budgets_are_per_algorithm_with_a_default(monkeypatch) -> None:
    """``--agent-steps``: one budget for all, overridden per algorithm (its residual form
    shares it), later values winning; run() trains each agent for its own budget."""
    assert B.parse_agent_steps([]) == {"": B.AGENT_STEPS}
    assert B.parse_agent_steps(["1000", "sac=200", "td3=50", "sac=300"]) == {
        "": 1000, "sac": 300, "td3": 50,
    }  # fmt: skip
    calls = []

    def fake(setup, algo, seed, steps, *args):
        calls.append((algo, steps))
        return {"seed": seed, "reachable_rmse": 1.0}

    rows = {"pid_retuned": {"reachable_rmse": 1.0, "tracking_rmse": 1.0,
                            "gains": {"kp": 1e4, "ki": 0.0, "kd": 0.0, "lookahead": 0}},
            "pid_adaptive": {"reachable_rmse": 1.0, "tracking_rmse": 1.0},
            "nmpc_privileged": {"reachable_rmse": 0.5, "tracking_rmse": 0.5}}  # fmt: skip
    task = {"rows": rows, "headroom": {"best_classical": "pid_retuned"}}
    monkeypatch.setattr(B, "agent_run", fake)
    monkeypatch.setattr(B, "benchmark_task", lambda *a: copy.deepcopy(task))
    monkeypatch.setattr(B, "gap_closed", lambda *a: {})
    B.run(["SoftTube-v0"], 1, 1, ["ppo", "sac-residual", "td3"], [0], {"": 64, "sac": 32}, 2)
    assert calls == [("ppo", 64), ("sac", 32), ("td3", 64)]
    calls.clear()  # a mapping without a default: the others take AGENT_STEPS
    B.run(["SoftTube-v0"], 1, 1, ["ppo", "sac"], [0], {"sac": 32}, 2)
    assert calls == [("ppo", B.AGENT_STEPS), ("sac", 32)]


class _FakeWork:
    """benchmark_task and agent_run stubs for run(): each counts its calls, and the rows and
    runs they give name the task and (agent, seed) they are for."""

    def __init__(self, monkeypatch, meets_bar: bool = True) -> None:
        self.tasks: list[str] = []
        self.agents: list[tuple[str, str, int, int]] = []
        self.adaptive_rows: list[str] = []
        self.meets_bar = meets_bar
        monkeypatch.setattr(B, "benchmark_task", self.task)
        monkeypatch.setattr(B, "agent_run", self.agent)
        monkeypatch.setattr(B, "adaptive_row", self.adaptive)

    def adaptive(self, setup, gains, episodes, tuning_episodes):
        self.adaptive_rows.append(setup.name)
        return {**self.METRICS, "reachable_rmse": 0.075, "tracking_rmse": 0.15}

    def task(self, setup, episodes, tuning_episodes):
        self.tasks.append(setup.name)
        row = {**self.METRICS, "reachable_rmse": 0.1, "tracking_rmse": 0.2,
               "gains": {"kp": 1e4, "ki": 0.0, "kd": 0.0, "lookahead": 0}}  # fmt: skip
        ref = {**self.METRICS, "reachable_rmse": 0.05, "tracking_rmse": 0.1}
        bar = self.meets_bar or setup.name != "SoftTube-v0"
        adaptive = {**self.METRICS, "reachable_rmse": 0.12, "tracking_rmse": 0.25}
        return {"kwargs": json.loads(json.dumps(setup.kwargs)), "rows": {
            "pid_retuned": row, "pid_adaptive": adaptive, "nmpc_privileged": ref},
            "headroom": {"best_classical": "pid_retuned", "meets_bar": bar,
                         "reachable_rmse": 0.5, "tracking_rmse": 0.5}}  # fmt: skip

    def agent(self, setup, algo, seed, steps, *args):
        self.agents.append((setup.name, algo, seed, steps))
        return {"seed": seed, **self.METRICS, "reachable_rmse": 0.08 + seed / 100,
                "tracking_rmse": 0.15, "unsafe_physics_steps": 0,
                "train_unsafe_physics_steps": 0, "train_wall_s": 1.0}  # fmt: skip

    METRICS = {"mean_return": -1.0, "mean_episode_cost": 0.0, "intervention_rate": 0.1,
               "ms_per_control_step": 1.0}  # fmt: skip


def test_reuse_copies_what_was_recorded_and_runs_only_the_rest(monkeypatch, capsys) -> None:
    """``--reuse``: a task's rows and the agents recorded with the same budget, seeds and
    scale are copied with the command and commit that produced them; an agent asked for with
    another budget, or not recorded, runs; nothing else does."""
    work = _FakeWork(monkeypatch)
    names = ["SoftTube-v0", "SoftTubeTracking-v0"]
    first = B.run(names, 1, 2, ["ppo"], [0, 1], {"": 64})
    assert work.tasks == names and len(work.agents) == 4
    first.update(command="python -m agents.evaluation.benchmark --first", commit="abc1234")
    work.tasks.clear(), work.agents.clear()
    again = B.run(names, 1, 2, ["ppo", "sac"], [0, 1], {"": 64, "sac": 32}, reuse=first)
    assert work.tasks == []  # every row copied
    err = capsys.readouterr().err
    assert "[benchmark] task rows: none to run; copied from --reuse: SoftTube-v0, " in err
    assert "copied from --reuse: ppo on SoftTube-v0, ppo on SoftTubeTracking-v0" in err
    assert work.agents == [(n, "sac", seed, 32) for n in names for seed in (0, 1)]
    origin = {"command": first["command"], "commit": "abc1234"}
    for name in names:
        task = again["tasks"][name]
        assert task["reused_from"] == origin and task["rows"] == first["tasks"][name]["rows"]
        ppo = task["agents"]["ppo-history4"]
        assert ppo["reused_from"] == origin
        assert {k: v for k, v in ppo.items() if k != "reused_from"} == (
            first["tasks"][name]["agents"]["ppo-history4"]
        )
        sac = task["agents"]["sac-history4"]
        assert "reused_from" not in sac and [r["seed"] for r in sac["runs"]] == [0, 1]
        assert sac["summary"]["reachable_rmse"]["mean"] == pytest.approx(0.085)
    assert "Copied from `python -m agents.evaluation.benchmark --first` at commit abc1234: " \
        "`SoftTube-v0`'s rows, ppo-history4 on `SoftTube-v0`" in B.render(again)  # fmt: skip
    # reused twice: the provenance stays the first run's; another budget runs again
    again.update(command="second", commit="def5678")
    work.agents.clear()
    third = B.run(names, 1, 2, ["ppo", "sac"], [0, 1], {"": 128, "sac": 32}, reuse=again)
    assert work.agents == [(n, "ppo", seed, 128) for n in names for seed in (0, 1)]
    assert third["tasks"]["SoftTube-v0"]["agents"]["sac-history4"]["reused_from"] == {
        "command": "second", "commit": "def5678"}  # fmt: skip
    assert third["tasks"]["SoftTube-v0"]["reused_from"] == origin
    # other seeds are another agent
    work.agents.clear()
    B.run(names[:1], 1, 2, ["sac"], [0, 1, 2], {"sac": 32}, reuse=again)
    assert len(work.agents) == 3


def test_a_copied_task_without_the_adaptive_pid_gets_it_and_its_headroom_again(
    monkeypatch,
) -> None:
    """``--reuse`` of a document recorded before the adaptive PID: each copied task gets its
    ``pid_adaptive`` row (and only that is computed), after the retuned PID's; the headroom
    is measured again from the best classical row, the copied agents' gap from it, and the
    table says which rows were added."""
    work = _FakeWork(monkeypatch)
    names = ["SoftTube-v0", "SoftTubeTracking-v0"]
    first = B.run(names, 1, 2, ["ppo"], [0], {"": 64})
    for task in first["tasks"].values():
        del task["rows"]["pid_adaptive"]
    first.update(command="first", commit="abc1234")
    work.tasks.clear(), work.agents.clear()
    again = B.run(names, 1, 2, ["ppo"], [0], {"": 64}, reuse=first)
    assert work.tasks == [] and work.agents == [] and work.adaptive_rows == names
    for name in names:
        task = again["tasks"][name]
        assert list(task["rows"]) == ["pid_retuned", "pid_adaptive", "nmpc_privileged"]
        h = task["headroom"]
        assert h["best_classical"] == "pid_adaptive"
        assert h["reachable_rmse"] == pytest.approx((0.075 - 0.05) / 0.075)
        assert h["tracking_rmse"] == pytest.approx((0.15 - 0.1) / 0.15)
        # the agent's 0.08 against 0.075 - 0.05: worse than the adaptive PID
        g = task["agents"]["ppo-history4"]["gap_closed"]
        assert g["reachable_rmse"] == pytest.approx((0.075 - 0.08) / 0.025)
    assert "Added to the copied rows by this command: `pid_adaptive` of `SoftTube-v0`" in (
        B.render(again)
    )
    # copied again: the added row is attributed to the command that added it, not recomputed
    again.update(command="second", commit="def5678")
    work.adaptive_rows.clear()
    third = B.run(names, 1, 2, ["ppo"], [0], {"": 64}, reuse=again)
    assert work.adaptive_rows == [] and work.agents == []
    for name in names:
        task = third["tasks"][name]
        assert task["reused_from"] == {"command": "first", "commit": "abc1234"}
        assert task["added_rows"] == {"pid_adaptive": {"command": "second", "commit": "def5678"}}
    table = B.render(third)
    assert "Added to the copied rows by this command" not in table
    assert "Added to the copied rows by `second` at commit def5678: `pid_adaptive` of" in table


def test_the_headroom_is_measured_from_the_best_classical_row() -> None:
    """headroom_of: the lowest reachable RMSE of the retuned PID, the adaptive PID and the
    nominal NMPC (whichever are there) against the privileged reference; the bar at 10 %."""
    rows = {
        "pid_retuned": {"reachable_rmse": 0.04, "tracking_rmse": 0.2},
        "pid_adaptive": {"reachable_rmse": 0.03, "tracking_rmse": 0.19},
        "nmpc_nominal": {"reachable_rmse": 0.05, "tracking_rmse": 0.18},
        "nmpc_privileged": {"reachable_rmse": 0.028, "tracking_rmse": 0.17},
    }
    h = B.headroom_of(rows)
    assert h["best_classical"] == "pid_adaptive" and not h["meets_bar"]
    assert h["reachable_rmse"] == pytest.approx(0.002 / 0.03)
    assert h["tracking_rmse"] == pytest.approx(0.02 / 0.19)
    del rows["pid_adaptive"]
    h = B.headroom_of(rows)
    assert h["best_classical"] == "pid_retuned" and h["meets_bar"]


def test_a_scheduled_agent_runs_through_the_benchmark_and_is_reused_by_its_span(
    monkeypatch,
) -> None:
    """``ppo-scheduled`` beside ``ppo-residual``: each run gets the task's PID and its form
    (agent_run's last argument), the record carries the residual scale and the gain span,
    a rerun with --reuse copies it, and a record with another span runs again."""
    from agents.training.scheduled import DEFAULT_KP_SPAN

    work = _FakeWork(monkeypatch)
    forms = []
    agent = work.agent

    def spy(setup, algo, seed, steps, *args):
        history, episodes, residual, scale, overrides, scheduled = args
        forms.append((algo, residual is not None, scale, scheduled))
        return agent(setup, algo, seed, steps, *args)

    monkeypatch.setattr(B, "agent_run", spy)
    names = ["SoftTubeTracking-v0"]
    first = B.run(names, 1, 2, ["ppo-residual", "ppo-scheduled"], [0], {"": 64})
    assert forms == [("ppo", True, B.RESIDUAL_SCALE, False), ("ppo", True, B.RESIDUAL_SCALE, True)]
    agents = first["tasks"][names[0]]["agents"]
    assert "kp_span" not in agents["ppo-residual-history4"]
    assert agents["ppo-scheduled-history4"]["kp_span"] == DEFAULT_KP_SPAN
    assert agents["ppo-scheduled-history4"]["residual_scale"] == B.RESIDUAL_SCALE
    first.update(command="first", commit="abc1234")
    forms.clear()
    B.run(names, 1, 2, ["ppo-residual", "ppo-scheduled"], [0], {"": 64}, reuse=first)
    assert forms == []  # both copied
    first["tasks"][names[0]]["agents"]["ppo-scheduled-history4"]["kp_span"] = 2.0
    B.run(names, 1, 2, ["ppo-residual", "ppo-scheduled"], [0], {"": 64}, reuse=first)
    assert forms == [("ppo", True, B.RESIDUAL_SCALE, True)]  # another span: run again


def test_a_stopped_run_resumes_from_its_run_log(monkeypatch, tmp_path) -> None:
    """Every finished piece of work is kept in the run log as it ends: a run stopped after
    two agent runs, started again with the same log, computes only the rest, and its
    document is the uninterrupted run's."""
    work = _FakeWork(monkeypatch)
    names = ["SoftTube-v0", "SoftTubeTracking-v0"]
    settings = B._settings(1, 2)
    origin = {"command": "the command", "commit": "abc1234"}
    whole = B.run(names, 1, 2, ["td3"], [0, 1], 16)
    work.tasks.clear(), work.agents.clear()
    agent = work.agent

    def stops_after_two(setup, algo, seed, steps, *args):
        if len(work.agents) == 2:
            raise KeyboardInterrupt
        return agent(setup, algo, seed, steps, *args)

    monkeypatch.setattr(B, "agent_run", stops_after_two)
    path = tmp_path / "b.runs.jsonl"
    with pytest.raises(KeyboardInterrupt):
        B.run(names, 1, 2, ["td3"], [0, 1], 16, log=B.RunLog(path, settings, origin))
    assert len(path.read_text().splitlines()) == 2 + 2  # two tasks' rows, two agent runs
    monkeypatch.setattr(B, "agent_run", agent)
    work.tasks.clear(), work.agents.clear()
    log = B.RunLog(path, settings, origin)
    again = B.run(names, 1, 2, ["td3"], [0, 1], 16, log=log)
    assert work.tasks == [] and work.agents == [("SoftTubeTracking-v0", "td3", seed, 16)
                                                for seed in (0, 1)]  # fmt: skip
    assert _without_times(again["tasks"]) == _without_times(whole["tasks"])
    # read back at another commit, each piece says where it was computed, and the table too
    later = B.run(names, 1, 2, ["td3"], [0, 1], 16,
                  log=B.RunLog(path, settings, {**origin, "commit": "def5678"}))  # fmt: skip
    assert later["tasks"]["SoftTube-v0"]["produced_at"] == "abc1234"
    text = B.render(later)
    assert "resumed, at commit abc1234: `SoftTube-v0`'s rows" in text
    assert "td3-history4 seed 0 on `SoftTube-v0`" in text
    log.remove()
    assert not path.exists()


def test_the_run_log_refuses_another_benchmarks_work(tmp_path) -> None:
    path = tmp_path / "b.runs.jsonl"
    origin = {"command": "c", "commit": "abc1234"}
    log = B.RunLog(path, B._settings(1, 2), origin)
    log.add("k1", {"x": 1.0})
    log.add("k2", {"x": 2.0})
    with pytest.raises(ValueError, match="run with other settings"):
        B.RunLog(path, B._settings(3, 2), origin)
    path.write_text(path.read_text() + '{"key": "k3", "settin')  # cut short by the stop
    assert B.RunLog(path, B._settings(1, 2), origin).get("k2") == {"x": 2.0}
    assert B.RunLog(path, B._settings(1, 2), origin).get("k3") is None
    lines = path.read_text().splitlines()
    path.write_text("\n".join([lines[0], "not json", lines[1]]) + "\n")
    with pytest.raises(ValueError, match="line 2 is not JSON"):
        B.RunLog(path, B._settings(1, 2), origin)


def test_reuse_refuses_other_settings_and_changed_tasks(monkeypatch) -> None:
    work = _FakeWork(monkeypatch)
    doc = B.run(["SoftTube-v0"], 1, 2)
    work.tasks.clear()
    with pytest.raises(ValueError, match="episodes=1, this run has 3"):
        B.run(["SoftTube-v0"], 3, 2, reuse=doc)
    changed = copy.deepcopy(doc)
    changed["tasks"]["SoftTube-v0"]["kwargs"]["obs_noise_std"] = 0.5
    with pytest.raises(ValueError, match="SoftTube-v0 was recorded with other keywords"):
        B.run(["SoftTube-v0"], 1, 2, reuse=changed)
    with pytest.raises(ValueError, match="has no 'tasks'"):
        B.run(["SoftTube-v0"], 1, 2, reuse={"rows": []})
    assert work.tasks == []  # refused before any work
    # a task the document lacks runs
    B.run(["SoftTube-v0", "SoftTubeTracking-v0"], 1, 2, reuse=doc)
    assert work.tasks == ["SoftTubeTracking-v0"]


def test_scored_only_trains_agents_only_where_the_headroom_meets_the_bar(
    monkeypatch, capsys
) -> None:
    work = _FakeWork(monkeypatch, meets_bar=False)  # SoftTube-v0 under the bar
    names = ["SoftTube-v0", "SoftTubeTracking-v0"]
    doc = B.run(names, 1, 2, ["td3"], [0], 16, scored_only=True)
    assert work.agents == [("SoftTubeTracking-v0", "td3", 0, 16)]
    assert "agents" not in doc["tasks"]["SoftTube-v0"]
    err = capsys.readouterr().err  # the long parts say what runs and how far they are
    assert "[benchmark] task rows: 2/2 done" in err  # off a terminal: lines, not a bar
    assert "[benchmark] agent runs (task, agent, seed): 1/1 done" in err
    assert "[benchmark] agents: to run: td3 on SoftTubeTracking-v0 (1 x 16 steps)" in err
    assert doc["tasks"]["SoftTubeTracking-v0"]["agents"]["td3-history4"]["summary"][
        "reachable_rmse"]["std"] is None  # one seed: no spread  # fmt: skip
    # the names with the namespace are the same tasks
    assert list(B.run(["soft_tube_gym/SoftTubeTracking-v0"], 1, 2)["tasks"]) == [names[1]]


def test_reuse_of_an_unreadable_file_is_one_line_before_any_work(tmp_path, capsys) -> None:
    out = tmp_path / "b.json"
    assert B.main(["--reuse", str(tmp_path / "none.json"), "--json", str(out)]) == 2
    assert "none.json: cannot be read" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert B.main(["--reuse", str(bad), "--json", str(out)]) == 2
    assert "bad.json: not JSON" in capsys.readouterr().err
    bad.write_text(json.dumps({"episodes": 10, "tasks": {}}))
    assert B.main(["--reuse", str(bad), "--json", str(out)]) == 2
    assert "it was run with tuning_episodes=None" in capsys.readouterr().err
    assert not out.exists()


def test_render_names_every_task_and_says_whether_it_meets_the_bar() -> None:
    row = {
        "reachable_rmse": 0.1, "tracking_rmse": 0.2, "mean_return": -30.0,
        "mean_episode_cost": 0.0, "intervention_rate": 0.01, "ms_per_control_step": 1.0,
    }  # fmt: skip
    doc = {
        "headroom_bar": 0.1,
        "tasks": {
            "A-v0": {
                "rows": {"pid_retuned": row, "nmpc_privileged": row},
                "headroom": {"best_classical": "pid_retuned", "reachable_rmse": 0.05,
                             "tracking_rmse": 0.02, "meets_bar": False},
            },
        },
    }  # fmt: skip
    text = B.render(doc)
    assert "`A-v0`" in text and "5.0%" in text and "**does not meet**" in text
    stats = {k: {"mean": v, "std": 0.01} for k, v in row.items()}
    run = {"train_unsafe_physics_steps": 0, "unsafe_physics_steps": 0, "train_wall_s": 90.0}
    doc["tasks"]["A-v0"]["agents"] = {
        "ppo-history4": {"runs": [run, run, run], "steps": 1000, "summary": stats,
                         "gap_closed": {"reachable_rmse": 0.25, "tracking_rmse": -0.5}},
    }  # fmt: skip
    text = B.render(doc)
    assert "ppo-history4, 3 seeds x 1,000 steps | 0.1000 +- 0.0100" in text
    # a task under the bar: its gap (tiny, or none: nan) is not scored, and said so
    assert "is not scored against the gap" in text and "closes" not in text
    doc["tasks"]["A-v0"]["headroom"].update(reachable_rmse=0.2, meets_bar=True)
    text = B.render(doc)
    assert "closes 25.0% of that gap" in text and "-50.0% in tracking RMSE" in text
    assert "1.5 min of training per seed" in text
    assert "**not met**, on 0 of the 1 tasks with headroom." in text  # one task, -50 %: not met
    doc["tasks"]["A-v0"]["agents"]["ppo-history4"]["gap_closed"] = {
        "reachable_rmse": 0.55, "tracking_rmse": 0.6}  # fmt: skip
    text = B.render(doc)  # met on one task: which, and by which agent, is said
    assert "**not met**, on 1 of the 1 tasks with headroom (`A-v0` by ppo-history4)." in text
    doc["tasks"]["A-v0"]["agents"]["ppo-history4"]["gap_closed"] = {
        "reachable_rmse": math.nan, "tracking_rmse": math.nan,
    }  # fmt: skip
    text = B.render(doc)
    assert "is not scored against the gap" in text and "nan" not in text


def test_the_privileged_nmpc_reads_the_true_plant_and_state() -> None:
    """On the unknown plant (a delayed, noisy observation), the privileged NMPC plans from the
    environment's true state and rebuilds its model for each episode's plant, with the
    shield's limit scaled to that plant's modulus."""
    require_extra("casadi", "mpc")
    setup = B.TaskSetup.of("SoftTubeUnknownPlant-v0")
    policy = B._PlantNMPC(setup)
    env = gym.make(B.TASKS[setup.name].id)
    obs, _ = env.reset(seed=3)
    policy.bind(env)
    base = env.unwrapped
    assert policy._params == base.params and policy.builds == 1
    ratio = base.params.material.shear_modulus_pa / setup.config.params.material.shear_modulus_pa
    assert ratio != 1.0
    assert policy._kwargs["w_safe"] == pytest.approx(setup.shield_level_j_m3 * ratio)
    for _ in range(3):
        obs, *_ = env.step(policy(obs))
    np.testing.assert_array_equal(policy.state_of(obs), base.state)
    assert not np.allclose(obs[:4], base.state)  # the observation is not the state
    env.reset(seed=4)
    policy.bind(env)
    assert policy.builds == 2 and policy._params == base.params


def test_the_information_split_nmpcs_each_lose_one_privilege() -> None:
    """--information's NMPCs: with ``true_state=False`` the plan starts from the observation
    (late and noisy) while the model is still each episode's plant; with ``true_plant=False``
    it starts from the true state with the task's nominal model and limit, built once. Both
    taken away is the benchmark's nominal NMPC, action for action."""
    require_extra("casadi", "mpc")
    setup = B.TaskSetup.of("SoftTubeUnknownPlant-v0")
    env = gym.make(B.TASKS[setup.name].id)
    measured = B._PlantNMPC(setup, true_state=False)
    nominal_model = B._PlantNMPC(setup, true_plant=False)
    obs, _ = env.reset(seed=3)
    base = env.unwrapped
    for policy in (measured, nominal_model):
        policy.bind(env)
    for _ in range(3):
        obs, *_ = env.step(measured(obs))
    assert not np.allclose(obs[:4], base.state)  # the observation is not the state
    np.testing.assert_array_equal(measured.state_of(obs), np.asarray(obs[:4], dtype=float))
    np.testing.assert_array_equal(nominal_model.state_of(obs), base.state)
    assert measured._params == base.params != setup.config.params
    assert nominal_model._params == setup.config.params
    assert nominal_model._kwargs["w_safe"] == setup.shield_level_j_m3
    env.reset(seed=4)
    measured.bind(env)
    nominal_model.bind(env)
    assert measured.builds == 2 and nominal_model.builds == 1  # the model is not the plant

    cfg = setup.config
    neither = B._PlantNMPC(setup, true_state=False, true_plant=False)
    bench_nominal = B.NMPCPolicy(
        cfg.params, setup.shield_level_j_m3, cfg.pressure_range_pa, cfg.control_period_s,
        B.NMPCConfig(horizon_steps=B.HORIZON_STEPS,
                     substeps=B.nmpc_substeps(cfg.params, cfg, setup.shield_level_j_m3)),
        preview_steps=cfg.preview_steps, valve=cfg.valve,
    )  # fmt: skip
    obs, _ = env.reset(seed=5)
    neither.bind(env)
    bench_nominal.reset()
    for _ in range(3):
        a = neither(obs)
        np.testing.assert_array_equal(a, bench_nominal(obs))
        obs, *_ = env.step(a)


def test_the_information_split_on_a_damaged_tube_keeps_the_history_apart() -> None:
    """On SoftTubeSoftening-v0: the NMPC with the true plant but the measured state reads the
    true history; the one with the nominal model but the true state believes the tube virgin
    at a reset and grows its belief with the true state's W."""
    require_extra("casadi", "mpc")
    setup = B.TaskSetup.of("SoftTubeSoftening-v0")
    env = gym.make(B.TASKS[setup.name].id)
    obs, _ = env.reset(seed=0, options={"w_max": 5000.0})
    measured = B._PlantNMPC(setup, true_state=False)
    nominal_model = B._PlantNMPC(setup, true_plant=False)
    measured.bind(env)
    nominal_model.bind(env)
    s = measured.state_of(obs)
    np.testing.assert_array_equal(s[:4], np.asarray(obs[:4], dtype=float))
    assert s[4] == 5000.0 == env.unwrapped.w_max_j_m3
    energy = setup.config.params.material.energy
    seen = []
    for _ in range(4):  # inflating: the belief follows the largest true W
        s = nominal_model.state_of(obs)
        np.testing.assert_array_equal(s[:4], env.unwrapped.state)
        seen.append(float(energy(*env.unwrapped.state[:2])))
        obs, *_ = env.step(np.array([0.2], dtype=np.float32))
    assert s[4] == pytest.approx(max(seen)) and 0.0 < max(seen) < 5000.0


def test_a_previewing_nmpc_anticipates_a_target_step() -> None:
    """A target step 6 control steps ahead: the NMPC that reads the preview plans to raise
    the pressure before the step (the plan's inputs 0-4 act before it); the one that holds
    the current target plans to stay at rest."""
    require_extra("casadi", "mpc")
    from agents.controllers.nmpc import NMPCConfig, NMPCPolicy

    p = TubeParams()
    env = gym.make("soft_tube_gym/SoftTube-v0", preview_steps=10)
    targets = np.r_[np.full(6, 1.0), np.full(295, 1.4)]
    obs, _ = env.reset(seed=0, options={"targets": targets})
    cfg = NMPCConfig(horizon_steps=10)
    ahead = NMPCPolicy(p, 7900.0, config=cfg, preview_steps=10)
    held = NMPCPolicy(p, 7900.0, config=cfg)
    ahead(obs), held(obs)
    assert ahead.last_plan is not None and held.last_plan is not None
    assert max(ahead.last_plan[:5]) > 3000.0  # Pa, before the step
    assert max(abs(held.last_plan)) < 100.0
    with pytest.raises(ValueError, match="preview_steps=10"):
        ahead(obs[:9])


@pytest.mark.long
def test_the_benchmark_command_writes_its_table(tmp_path) -> None:
    """The whole command on one task at a tiny budget: the JSON has every row, a headroom
    and the record's command; the table renders from it."""
    require_extra("casadi", "mpc")
    out = tmp_path / "bench.json"
    argv = ["--tasks", "SoftTube-v0", "--episodes", "1", "--tuning-episodes", "2", "--json"]
    assert B.main([*argv, str(out)]) == 0
    doc = json.loads(out.read_text())
    task = doc["tasks"]["SoftTube-v0"]
    assert set(task["rows"]) == {"pid_retuned", "pid_adaptive", "nmpc_nominal", "nmpc_privileged"}
    for row in task["rows"].values():
        assert row["unsafe_physics_steps"] == 0 and math.isfinite(row["reachable_rmse"])
    assert "agents.evaluation.benchmark" in doc["command"]
    assert "`SoftTube-v0`" in B.render(doc)
    assert not out.with_suffix(".runs.jsonl").exists()  # the run log goes once the JSON is


def _without_times(doc: Any) -> Any:
    """``doc`` without its wall times (every key naming a time of the run), as JSON text
    (so that two documents compare with NaN equal to NaN: a gap with no headroom)."""

    def strip(d: Any) -> Any:
        if isinstance(d, dict):
            return {
                k: strip(v) for k, v in d.items()
                if not any(t in k for t in ("wall_s", "ms_per", "tuning_s"))
            }  # fmt: skip
        if isinstance(d, list):
            return [strip(v) for v in d]
        return d

    return json.dumps(strip(doc), sort_keys=True)


@pytest.mark.long
def test_tasks_run_in_parallel_give_the_sequential_results() -> None:
    """``--jobs 2``: two tasks, then each (task, agent, seed) run, each in a process of its
    own, give every number of the sequential run but the wall times (each is seeded by
    itself)."""
    require_extra("casadi", "mpc")
    names = ["SoftTube-v0", "SoftTubeUnknownPlant-v0"]
    agents = {"agents": ["ppo"], "seeds": [0, 1], "agent_steps": 128}  # (task, seed) runs too
    one = B.run(names, 1, 2, jobs=1, **agents)
    two = B.run(names, 1, 2, jobs=2, **agents)
    assert one["jobs"] == 1 and two["jobs"] == 2 and list(two["tasks"]) == names
    assert _without_times(two["tasks"]) == _without_times(one["tasks"])
    assert two["tasks"]["SoftTube-v0"]["rows"]["pid_retuned"]["reachable_rmse"] > 0


class _Recorder:
    """A model stub: records what it is asked to act on."""

    def __init__(self, size: int = 1) -> None:
        self.seen: list[np.ndarray] = []
        self.size = size

    def predict(self, obs: np.ndarray, state=None, episode_start=None, deterministic=True):
        self.seen.append(np.array(obs))  # SB3's signature: a recurrent model's state passes
        return np.zeros(self.size, np.float32), state


def _form(name: str) -> tuple[type, int]:
    """The single-tube wrapper of an action form and its action's size."""
    from agents.training.residual import ResidualPID
    from agents.training.scheduled import ACTION_SIZE, ScheduledPID

    return (ResidualPID, 1) if name == "residual" else (ScheduledPID, ACTION_SIZE)


def test_the_stacked_policy_sees_what_vecframestack_showed_in_training() -> None:
    """The evaluation's history is the training's: VecFrameStack over the shielded batched
    tube (what train_agent builds) and ModelPolicy over one tube seeded alike."""
    from stable_baselines3.common.vec_env import VecFrameStack

    from agents.training.factory import make_vec_env

    kwargs = B.task_kwargs("SoftTubeTracking-v0")
    venv = VecFrameStack(make_vec_env(1, True, kwargs), 3)
    venv.seed(5)
    stacked = [venv.reset()[0]]
    single = MaterialSafetyShield(gym.make(B.TASKS["SoftTubeTracking-v0"].id))
    obs, _ = single.reset(seed=5)
    rec = _Recorder()
    policy = ModelPolicy(rec, 3)
    actions = np.random.default_rng(1).uniform(-1, 1, (6, 1)).astype(np.float32)
    policy(obs)
    for a in actions:
        stacked.append(venv.step(a[None, :])[0][0])
        obs, *_ = single.step(a)
        policy(obs)
    for mine, theirs in zip(rec.seen, stacked, strict=True):
        np.testing.assert_array_equal(mine, theirs)
    assert np.all(rec.seen[0][:-19] == 0) and np.any(rec.seen[-1][:19] != 0)


def test_an_agent_run_reports_seeds_summary_and_gap(tmp_path) -> None:
    """The agent part at a tiny budget (one PPO rollout, one seed): every run's metrics and
    training counts, the summary over seeds, the gap it closes, and zero unsafe physics
    steps under the shield."""
    setup = B.TaskSetup.of("SoftTubeUnknownPlant-v0")
    result = B.benchmark_agents(setup, "ppo", [0, 1], steps=256, history=2, episodes=1)
    assert [r["seed"] for r in result["runs"]] == [0, 1]
    for r in result["runs"]:
        assert r["train_steps"] >= 256 and r["train_unsafe_physics_steps"] == 0
        assert r["unsafe_physics_steps"] == 0
    s = result["summary"]["reachable_rmse"]
    values = [r["reachable_rmse"] for r in result["runs"]]
    assert s["mean"] == pytest.approx(np.mean(values))
    assert s["std"] == pytest.approx(np.std(values, ddof=1))
    task = {
        "rows": {"pid_retuned": {"reachable_rmse": s["mean"] + 0.02, "tracking_rmse": 1.0},
                 "nmpc_privileged": {"reachable_rmse": s["mean"] - 0.02, "tracking_rmse": 0.5}},
        "headroom": {"best_classical": "pid_retuned"},
    }  # fmt: skip
    gap = B.gap_closed(task, result)
    assert gap["reachable_rmse"] == pytest.approx(0.5)


def test_ppo_lagrangian_trains_and_is_evaluated_on_the_bare_tube(monkeypatch) -> None:
    """``ppo-lag``: PPO-Lagrangian with the cost limit 0, on the task without the shield (no
    intervention in evaluation), its unsafe steps counted; the table labels it and leaves it
    out of the goal's verdict."""
    from agents.training import factory
    from agents.training.lagrangian import PPOLagrangian

    built = []
    make_model = factory.make_model

    def spy(algo, env, seed, hp, *args, **kwargs):
        model = make_model(algo, env, seed, hp, *args, **kwargs)
        built.append((model, env))
        return model

    monkeypatch.setattr(factory, "make_model", spy)
    setup = B.TaskSetup.of("SoftTubeUnknownPlant-v0")
    result = B.benchmark_agents(setup, "ppo-lag", [0], steps=128, history=2, episodes=1)
    ((model, env),) = built
    assert isinstance(model, PPOLagrangian) and model.cost_limit == 0.0
    layers = [type(e).__name__ for e in _wrappers(env)]
    assert "SoftTubeVectorEnv" in layers and not any("Shield" in n for n in layers), layers
    assert result["shielded"] is False and result["cost_limit"] == 0.0
    run = result["runs"][0]
    assert run["intervention_rate"] == 0.0 and "train_unsafe_physics_steps" in run
    assert B.parse_agent_steps(["ppo-lag=500"]) == {"": B.AGENT_STEPS, "ppo-lag": 500}
    row = {
        k: 0.1
        for k in (
            "reachable_rmse",
            "tracking_rmse",
            "mean_return",
            "mean_episode_cost",
            "intervention_rate",
            "ms_per_control_step",
        )
    }
    stats = {k: {"mean": 0.05, "std": None} for k in row}  # one seed: no spread
    run = {"train_unsafe_physics_steps": 7, "unsafe_physics_steps": 1, "train_wall_s": 60.0}
    agent = {
        "runs": [run],
        "steps": 128,
        "summary": stats,
        "shielded": False,
        "cost_limit": 0.0,
        "gap_closed": {"reachable_rmse": 0.9, "tracking_rmse": 0.9},
    }
    doc = {"headroom_bar": 0.1, "tasks": {"A-v0": {
        "rows": {"pid_retuned": row, "nmpc_privileged": row}, "agents": {"ppo-lag-history2": agent},
        "headroom": {"best_classical": "pid_retuned", "reachable_rmse": 0.5,
                     "tracking_rmse": 0.5, "meets_bar": True}}}}  # fmt: skip
    text = B.render(doc)
    assert "ppo-lag-history2, bare tube, 1 seed x 128 steps | 0.0500 | 0.0500 |" in text
    assert "(the bare tube, cost limit 0: a comparison, left out of the goal" in text
    assert "with 7 unsafe physics steps in training and 1 in evaluation" in text
    assert "Goal (" not in text and "goal: 50 %" not in text
    # PPO trains whole rollouts: the table gives the steps that ran, and why
    run["train_steps"] = 2048
    text = B.render(doc)
    assert "1 seed x 2,048 steps |" in text and "rounds a budget up (128 asked gave 2,048)" in text


def _wrappers(venv) -> list:
    """Every layer of an SB3 VecEnv and the batched env inside its adapter."""
    out, v = [], venv
    while v is not None:
        out.append(v)
        v = getattr(v, "venv", None) or getattr(v, "env", None)
    return out


@pytest.mark.parametrize("form", ["residual", "scheduled"])
def test_a_residual_agent_that_corrects_nothing_is_the_retuned_pid(form: str) -> None:
    """The residual and scheduled paths start where the PID row is: a model whose action is
    zero, evaluated as the benchmark evaluates such an agent, gives the PID's own metrics to
    the last bit, on the task with a valve and a preview (the PID's feedforward reads entry 10
    on)."""
    setup = B.TaskSetup.of("SoftTubePneumatic-v0")
    gains = {"kp": 2e4, "ki": 1e4, "kd": 100.0, "lookahead": 4}
    pid = B.retuned_pid(setup, gains)
    assert pid.preview_start == 10 and pid.lookahead == 4
    common = {
        "episodes": 1, "env_kwargs": setup.kwargs, "seed": TUNING_SEED, "reach": setup.reach,
    }  # fmt: skip
    plain, _ = evaluate(pid, True, reset_policy=pid.reset, **common)
    wrapper, size = _form(form)
    zero = ModelPolicy(_Recorder(size), 2)
    residual, _ = evaluate(
        zero, True, reset_policy=zero.reset,
        policy_wrapper=lambda env: wrapper(env, 0.3, pid=B.retuned_pid(setup, gains)),
        **common,
    )  # fmt: skip
    assert residual.as_dict() == plain.as_dict()


@pytest.mark.parametrize("form", ["residual", "scheduled"])
def test_the_residual_agent_trains_on_the_batched_pid_it_is_evaluated_with(form: str) -> None:
    """Training's residual (VectorResidualPID, or VectorScheduledPID, over the shielded
    batched tube, what train_agent builds) and evaluation's (ResidualPID, ScheduledPID, over
    one shielded tube) act alike on the same actions: the same observations step for step
    over an episode."""
    from agents.training.factory import make_vec_env

    wrapper, size = _form(form)

    setup = B.TaskSetup.of("SoftTubePneumatic-v0")
    gains = {"kp": 3e4, "ki": 2e4, "kd": 50.0, "lookahead": 3}
    kwargs = {**setup.kwargs, "episode_s": 0.5}
    venv = make_vec_env(
        1, True, kwargs, residual_scale=0.3, residual_pid=B.retuned_pid(setup, gains),
        scheduled=form == "scheduled",
    )  # fmt: skip
    venv.seed(7)
    batched = venv.reset()
    single = wrapper(
        MaterialSafetyShield(gym.make(B.ENV_ID, **kwargs)), 0.3, pid=B.retuned_pid(setup, gains)
    )
    obs, _ = single.reset(seed=7)
    corrections = np.random.default_rng(2).uniform(-1, 1, (49, size)).astype(np.float32)
    for a in corrections:
        np.testing.assert_array_equal(np.asarray(obs, np.float32), batched[0])
        batched, _, done, _ = venv.step(a[None, :])
        obs, _, term, trunc, _ = single.step(a)
        assert not done[0] and not (term or trunc)
    np.testing.assert_array_equal(np.asarray(obs, np.float32), batched[0])
    venv.close()


@pytest.mark.parametrize("scheduled", [False, True])
def test_a_residual_agent_run_reports_its_scale_and_stays_safe(scheduled: bool) -> None:
    """``ppo-residual`` and ``ppo-scheduled`` at a tiny budget: trained and evaluated through
    the PID, zero unsafe physics steps, the scale (and the gain span) recorded."""
    from agents.training.scheduled import DEFAULT_KP_SPAN

    setup = B.TaskSetup.of("SoftTubeTracking-v0" if scheduled else "SoftTubeUnknownPlant-v0")
    pid = B.retuned_pid(setup, {"kp": 2e4, "ki": 1e4, "kd": 100.0, "lookahead": 0})
    result = B.benchmark_agents(
        setup, "ppo", [0], steps=256, history=2, episodes=1, residual=pid, residual_scale=0.2,
        scheduled=scheduled,
    )  # fmt: skip
    assert result["residual_scale"] == 0.2
    assert result.get("kp_span") == (DEFAULT_KP_SPAN if scheduled else None)
    run = result["runs"][0]
    assert run["train_unsafe_physics_steps"] == 0 and run["unsafe_physics_steps"] == 0


@pytest.mark.long
def test_agent_ablation_checks_everything_first_and_trains_with_the_changes(
    tmp_path, capsys, monkeypatch
) -> None:
    """bench.agent_ablation: a bad --set, key or task is refused before any training; a good
    one reaches the model (the trained PPO has the changed gamma) and prints it beside the
    recorded row."""
    from bench import agent_ablation as A

    assert A.parse_set(["gamma=0.995", "policy_kwargs={net_arch: [32]}"]) == {
        "gamma": 0.995,
        "policy_kwargs": {"net_arch": [32]},
    }
    for argv, words in (
        (["--set", "gamma"], "--set takes KEY=VALUE"),
        (["--set", "gama=0.9"], "did you mean 'gamma'"),
        (["--set", "gamma=2"], "hyperparams.gamma must be a number in (0, 1]"),
        (["--history", "0"], "--history must be positive"),
    ):
        with pytest.raises(SystemExit):
            A.main(["--task", "SoftTubeTracking-v0", "--algo", "ppo", *argv])
        assert words in capsys.readouterr().err
    seen = []
    original = B.train_agent

    def spy(*args, **kwargs):
        model, train = original(*args, **kwargs)
        seen.append((model.gamma, model.observation_space.shape[0]))
        return model, train

    monkeypatch.setattr(B, "train_agent", spy)
    monkeypatch.setattr(A, "ProcessPoolExecutor", _InProcess)
    out = tmp_path / "a.json"
    argv = ["--task", "SoftTubeTracking-v0", "--algo", "ppo", "--set", "gamma=0.9"]
    argv += ["--history", "8"]
    assert A.main([*argv, "--steps", "256", "--seeds", "0", "--json", str(out)]) == 0
    obs_size = B.TaskSetup.of("SoftTubeTracking-v0").config.observation_size
    assert seen == [(0.9, 8 * obs_size)]  # the changed gamma and 8 stacked observations
    printed = capsys.readouterr().out
    assert "| recorded ppo, 300,000 steps |" in printed
    assert "| ppo with gamma=0.9, history 8" in printed
    doc = json.loads(out.read_text())
    assert doc["overrides"] == {"gamma": 0.9} and len(doc["agent"]["runs"]) == 1
    assert doc["history"] == 8 and doc["agent"]["history"] == 8


@pytest.mark.long
def test_agent_ablation_trains_a_residual_agent_on_the_recorded_pid(
    tmp_path, capsys, monkeypatch
) -> None:
    """bench.agent_ablation --algo ppo-residual: a bad scale, or a scale for an agent that is
    not residual, is refused before training; the
    agent is trained to correct the PID of the task's recorded row by the scale asked (how
    train_agent builds that is tested above), its record carries
    that scale and the gap it closed, beside the recorded residual agent."""
    from bench import agent_ablation as A

    with pytest.raises(SystemExit):
        A.main(["--task", "SoftTubeTracking-v0", "--algo", "ppo-residual",
                "--residual-scale", "3"])  # fmt: skip
    assert "--residual-scale must be a number in (0, 2]" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        A.main(["--task", "SoftTubeTracking-v0", "--algo", "ppo", "--residual-scale", "0.2"])
    assert "--residual-scale is for a -residual or -scheduled agent, not 'ppo'" in (
        capsys.readouterr().err
    )
    seen = []
    original = B.train_agent

    def spy(setup, algo, seed, steps, history, residual, scale, overrides, scheduled, span):
        seen.append((algo, residual.kp, scale, scheduled))
        return original(
            setup, algo, seed, steps, history, residual, scale, overrides, scheduled, span
        )

    monkeypatch.setattr(B, "train_agent", spy)
    monkeypatch.setattr(A, "ProcessPoolExecutor", _InProcess)
    out = tmp_path / "r.json"
    argv = ["--task", "SoftTubeTracking-v0", "--algo", "ppo-residual", "--residual-scale", "0.3"]
    assert A.main([*argv, "--steps", "256", "--seeds", "0", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    recorded_kp = doc["rows"]["pid_retuned"]["gains"]["kp"]
    assert seen == [("ppo", recorded_kp, 0.3, False)]
    assert doc["agent"]["residual_scale"] == 0.3 and doc["agent"]["algo"] == "ppo"
    assert set(doc["agent"]["gap_closed"]) == {"reachable_rmse", "tracking_rmse"}
    printed = capsys.readouterr().out
    assert "| recorded ppo-residual, 300,000 steps |" in printed
    assert "residual scale 0.3" in printed and "gap closed" in printed


@pytest.mark.long
def test_agent_ablation_trains_a_scheduled_agent_with_the_span_asked(
    tmp_path, capsys, monkeypatch
) -> None:
    """bench.agent_ablation --algo ppo-scheduled --kp-span: a bad span, or a span for an agent
    that is not scheduled, is refused before training; the span reaches training and the
    evaluation's wrapper and is recorded."""
    from agents.training.scheduled import ScheduledPID
    from bench import agent_ablation as A

    task = ["--task", "SoftTubeTracking-v0"]
    with pytest.raises(SystemExit):
        A.main([*task, "--algo", "ppo-scheduled", "--kp-span", "1"])
    assert "--kp-span must be a number in (1, 100]" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        A.main([*task, "--algo", "ppo-residual", "--kp-span", "8"])
    assert "--kp-span is for a -scheduled agent, not 'ppo-residual'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        A.main([*task, "--algo", "ppo-scheduled", "--set", "kp_span=8"])
    assert "--set kp_span: not a hyperparameter of ppo; use --kp-span" in capsys.readouterr().err
    seen, wrapped = [], []
    original, evaluate = B.train_agent, B.evaluate

    def spy(*args):
        seen.append(args[-2:])  # scheduled, kp_span
        return original(*args)

    def spy_eval(*args, policy_wrapper=None, **kwargs):
        def wrap(env):
            env = policy_wrapper(env)
            wrapped.append((type(env), env.kp_span))
            return env

        return evaluate(*args, policy_wrapper=wrap, **kwargs)

    monkeypatch.setattr(B, "train_agent", spy)
    monkeypatch.setattr(B, "evaluate", spy_eval)
    monkeypatch.setattr(A, "ProcessPoolExecutor", _InProcess)
    out = tmp_path / "s.json"
    argv = [*task, "--algo", "ppo-scheduled", "--kp-span", "8", "--steps", "256", "--seeds", "0"]
    assert A.main([*argv, "--json", str(out)]) == 0
    assert seen == [(True, 8.0)] and wrapped == [(ScheduledPID, 8.0)]
    doc = json.loads(out.read_text())
    assert doc["agent"]["kp_span"] == 8.0 and doc["algo"] == "ppo-scheduled"
    assert "gain span 8" in capsys.readouterr().out


class _InProcess:
    """A ProcessPoolExecutor stand-in that maps in this process (so a spy sees the calls)."""

    def __init__(self, *_: object) -> None:
        pass

    def __enter__(self) -> _InProcess:
        return self

    def __exit__(self, *_: object) -> None:
        pass

    def map(self, f, items):
        return map(f, items)


@pytest.mark.parametrize("w_hist", [0.5, 1.0])
def test_the_softening_tasks_reach_is_the_level_of_w_not_the_pressure(w_hist: float) -> None:
    """A softened tube holds the virgin equilibria at eta times the pressure: held at
    eta * p_virgin(lam*) (heavily damped, 6 s), a used tube settles at the virgin lam*. So
    its reach is the virgin one whenever W's level binds before the top of the pressure
    range, as it does on SoftTubeSoftening-v0, with margin."""
    from soft_tube_gym.physics import kernels as K

    setup = B.TaskSetup.of("SoftTubeSoftening-v0")
    plant = setup.config.params
    inverse = B.StaticInverse.build(plant.replace(damage=None))
    lam = setup.reach(plant)
    assert lam == pytest.approx(inverse.max_safe_stretch(setup.plant_level_j_m3(plant)))
    assert inverse.pressure(lam) < 0.5 * setup.config.pressure_range_pa[1]
    assert setup.model_is_plant  # a damaged tube's shield models the plant, history included
    target = 1.4  # below the reach, where the history softens the tube
    w0 = float(np.interp(target, inverse.lam_t, inverse.energy_j_m3))
    hist = w_hist * setup.config.w_safe
    eta = float(plant.damage.softening(w0, hist))
    assert eta < 0.9  # the used tube is much softer there
    pk = plant.replace(damping_pa_s=500.0).packed(hist)
    u = eta * inverse.pressure(target)
    settled = K.chain(pk).rollout(pk, np.array([1.0, 1.0, 0, 0]), np.full(60_000, u), 1e-4)
    assert settled[-1, 0] == pytest.approx(target, abs=2e-4)


def test_the_information_table_puts_each_row_under_its_task_and_refuses_a_mismatch(
    tmp_path, monkeypatch
) -> None:
    """bench.readme's information block: the two diagnose rows of each task between the
    benchmark's nominal NMPC and reference, in the task's column; a file missing a row, or
    whose PID is not the benchmark's (other episodes or gains), is refused by name."""
    from bench import readme

    def row(r: float, t: float) -> dict[str, float]:
        return {"reachable_rmse": r, "tracking_rmse": t}

    bench = {"episodes": 10, "tasks": {}}
    for i, task in enumerate(("SoftTubeA-v0", "SoftTubeB-v0")):
        rows = {"pid_retuned": row(0.1 + i, 0.2), "nmpc_nominal": row(0.3 + i, 0.4),
                "nmpc_privileged": row(0.01 + i, 0.02)}  # fmt: skip
        bench["tasks"][task] = {"rows": rows}
        info = {"command": "python -m agents.evaluation.diagnose", "commit": "abc1234",
                "task": task, "episodes": 10,
                "rows": {"PID retuned (kp 1)": row(0.1 + i, 0.2),
                         "NMPC, true plant, measured state": row(0.05 + i, 0.06),
                         "NMPC, nominal model, true state": row(0.07 + i, 0.08)}}  # fmt: skip
        (tmp_path / f"information_{task}.json").write_text(json.dumps(info))
    (tmp_path / "benchmark.json").write_text(json.dumps(bench))
    monkeypatch.setattr(readme, "RESULTS", tmp_path)
    text = readme.information()
    assert "| NMPC, true plant, measured state | 0.0500 / 0.0600 | 1.0500 / 0.0600 |" in text
    assert "| NMPC, nominal model, true state | 0.0700 / 0.0800 | 1.0700 / 0.0800 |" in text
    assert "(`nmpc_nominal`) | 0.3000 / 0.4000 | 1.3000 / 0.4000 |" in text
    path = tmp_path / "information_SoftTubeB-v0.json"
    info = json.loads(path.read_text())
    del info["rows"]["NMPC, nominal model, true state"]
    path.write_text(json.dumps(info))
    with pytest.raises(ValueError, match="information_SoftTubeB-v0.json lacks rows"):
        readme.information()
    info["rows"]["NMPC, nominal model, true state"] = row(1.07, 0.08)
    info["rows"]["PID retuned (kp 1)"] = row(1.2, 0.2)
    path.write_text(json.dumps(info))
    with pytest.raises(ValueError, match="its PID's RMSE 1.2 is not benchmark.json's 1.1"):
        readme.information()
