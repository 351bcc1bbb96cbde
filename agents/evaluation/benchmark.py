"""The graded benchmark: per task, how much a controller can still win (the headroom).

``python -m agents.evaluation.benchmark --json FILE [--tasks NAME ...] [--episodes 10]
[--tuning-episodes 16] [--agents ppo ppo-residual ppo-scheduled] [--seeds 0 1 2]
[--agent-steps 300000 [sac=100000 ...]] [--history 4] [--residual-scale 0.1] [--jobs 1]
[--reuse JSON] [--scored-only]``

For every task of :mod:`soft_tube_gym.tasks`, before any agent, under the task's default
shield and on the same held-out episodes (seeds ``HELDOUT_SEED + i``: targets and, where the
task draws them, plants):

1. **PID, retuned on the task.** :data:`~agents.controllers.baselines.PID_GRID` is searched
   on the task's own tuning episodes (seeds ``TUNING_SEED + i``, disjoint from the held-out
   ones, the task's plants included), scored by the RMSE against the reachable target; with a
   preview, the feedforward's lookahead is then searched with the best gains.
2. **PID, adaptive.** That PID with its proportional gain scheduled by an online estimate of
   the plant's stiffness and damping (:mod:`agents.controllers.adaptive`: least squares on
   the measured stretches and the pressure the tube received), the schedule's three
   coefficients searched on the same tuning episodes
   (:data:`~agents.controllers.adaptive.SCHEDULE_GRID`, the retuned PID among its points).
   It is classical adaptive control. It knows neither the plant nor the true state, but it
   reads one signal that the agents' observation lacks: without a valve, the pressure the
   tube received after the shield (``info["pressure_mean"]``, what a pressure sensor at the
   actuator reads; entry 7 of the observation is the policy's own command). An agent can
   have the same estimate in its observation by wrapping its environment in
   :class:`~agents.controllers.adaptive.PlantEstimate`.
3. **NMPC, nominal.** The tracking NMPC (:mod:`agents.controllers.nmpc`) with the nominal
   model, from the observed (measured) state, with the task's preview.
4. **NMPC, privileged: the reference.** The same NMPC with each episode's true plant and
   true state and the task's preview (:class:`~agents.controllers.nmpc.PrivilegedNMPC`).

With ``--agents ppo`` (or ``sac``, ``td3``, ``ppo-lstm``: sb3-contrib's ``RecurrentPPO``,
whose LSTM can carry what it infers of the plant through the episode) it also trains each
under the task's shield with the factory's default hyperparameters, seeing its last
``--history`` observations (SB3's ``VecFrameStack``;
:class:`~agents.evaluation.evaluate.ModelPolicy` repeats the stack, and the LSTM's state, in
evaluation), one run per ``--seeds`` entry for ``--agent-steps`` control steps (one budget
for all, or one per algorithm, ``sac=100000``, which its residual and scheduled forms
share), and reports every seed, the mean and sample standard deviation over seeds, the
unsafe physics steps in training and evaluation, and the fraction of the headroom the agents'
mean closes (:func:`gap_closed`).
``ppo-residual`` (or ``sac-residual``, ``td3-residual``) is the same agent whose action
corrects the task's retuned PID (the PID row's own controller) by at most
``--residual-scale`` of the action range's half-width (residual policy learning,
:mod:`agents.training.residual`): it starts where the best classical controller is and
learns what that lacks. ``ppo-scheduled`` (``sac-scheduled``, ``td3-scheduled``) sets that
PID's proportional gain (within a factor 4 of the tuned one) and its feedforward's lookahead at
every control step and corrects its output as the residual does
(:mod:`agents.training.scheduled`): the plants of a task want gains far apart
(:mod:`agents.evaluation.gain_oracle`). ``ppo-lag`` is the constrained baseline without a shield:
PPO-Lagrangian (:mod:`agents.training.lagrangian`) trained and evaluated on the bare task
with the cost limit 0 (no control step over ``W_safe``); its unsafe steps are counted, and it
is not scored for the goal, which is the shielded agent's.

Both NMPCs plan under the shield's own limit (its level of ``W`` in the nominal material's
terms), so that their plans are ones the shield lets through. The **headroom** is the best
non-privileged classical controller's (:data:`CLASSICAL`: rows 1 to 3) RMSE against the
reachable target minus the privileged reference's, as a fraction of the former: what an
agent that infers the plant and anticipates could still win; the table also gives it over
the retuned PID alone. A task whose headroom is under 10 % (:data:`HEADROOM_BAR`) tells an agent
too little, and the table says so. It gives both tracking RMSEs, the return, the episode
cost (control steps with a physics step over ``W_safe``), the intervention rate (the fraction
of physics steps at which the shield changed the pressure) and the wall time per control
step of every controller.

The reachable target of an episode is ``min(target, lam_reach)``, ``lam_reach`` the
largest stretch that episode's plant holds inside the task's shield (its robust margins
included) with at most the top of the pressure range: the part of the error no controller
under that shield can remove is left out of the RMSE against it.

``--jobs N`` runs N pieces of work at a time, each in a process of its own: the tasks' rows,
then each (task, agent, seed) run; the numbers do not change, the wall time does. ``--reuse
JSON`` starts from an earlier result of this command: a task's rows and the agents it recorded
with the same episodes, seeds, budget, residual scale and gain span are copied with the
command and commit that produced them (``reused_from``, and a line under the table), and
only the rest runs; a copied task recorded without the adaptive PID gets that row (a line
under the table says so), and its headroom and its agents' gaps are measured again from its
classical rows. It refuses a document run with other episodes or evaluation seeds, or a
task whose keywords have changed since. ``--scored-only`` trains agents only on the tasks
whose headroom meets the bar.

While it runs, every finished piece of work is appended to a file beside ``--json``
(``NAME.runs.jsonl``, :class:`RunLog`), removed once ``--json`` is written: a run that stops
(Ctrl-C, a crash, the machine) is started again with the same command and computes only what
that file lacks.

The NMPC takes tens of milliseconds per control step, and on the softening task over a
hundred (its model carries the history): one task's rows take 5 to 20 minutes on 2 cores,
and each agent seed minutes more (PPO's 300,000 steps about 3, SAC's 100,000 about 17).
Requires the extra ``mpc`` (CasADi).
"""

from __future__ import annotations

import copy
import functools
import itertools
import json
import math
import os
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm import tqdm

from agents.controllers.adaptive import (
    AdaptivePID,
    GainSchedule,
    PlantEstimate,
    VectorPlantEstimate,
    tune_schedule,
)
from agents.controllers.baselines import PID_GRID, PIDPolicy, StaticInverse
from agents.controllers.nmpc import NMPCConfig, NMPCPolicy, PrivilegedNMPC
from agents.evaluation.evaluate import HELDOUT_SEED, TUNING_SEED, ModelPolicy, evaluate
from agents.training.residual import check_scale
from agents.training.scheduled import DEFAULT_KP_SPAN
from shields import MaterialSafetyShield, VectorMaterialSafetyShield
from soft_tube_gym.cli import parser
from soft_tube_gym.envs.config import SoftTubeConfig
from soft_tube_gym.physics.params import TubeParams
from soft_tube_gym.physics.stability import check_rk4
from soft_tube_gym.results import ResultRecord
from soft_tube_gym.tasks import NAMESPACE, TASKS, task_kwargs

#: A task whose headroom is below this fraction of its best classical baseline's RMSE
#: against the reachable target tells an agent too little (the issue's bar).
HEADROOM_BAR = 0.10
#: The NMPCs' horizon, control steps (0.1 s at 100 Hz, as :class:`NMPCConfig`'s default).
HORIZON_STEPS = 10
#: Every task is this environment with the task's keywords.
ENV_ID = "soft_tube_gym/SoftTube-v0"
#: The agents ``--agents`` takes: each algorithm alone, (``-residual``) correcting the task's
#: retuned PID (:mod:`agents.training.residual`), or (``-scheduled``) setting that PID's gain
#: and lookahead and correcting it (:mod:`agents.training.scheduled`).
AGENTS = ("ppo", "sac", "td3", "ppo-residual", "sac-residual", "td3-residual",
          "ppo-scheduled", "sac-scheduled", "td3-scheduled", "ppo-lag", "ppo-lstm")  # fmt: skip
#: The action forms an agent's name may end with (``ppo-residual``, ``ppo-scheduled``).
FORMS = ("residual", "scheduled")
#: The agents that train and are evaluated on the bare tube, without the shield: the
#: constrained baseline (:class:`agents.training.lagrangian.PPOLagrangian`), not scored for
#: the goal, which is the shielded agent's.
UNSHIELDED = ("ppo-lag",)
#: PPO-Lagrangian's budget of the episode cost in the benchmark: the task's own
#: specification, no control step over ``W_safe``.
COST_LIMIT = 0.0
#: The residual agents' correction bound, a fraction of the action range's half-width
#: (0.1: at most 0.5 kPa on the default range; ``--residual-scale``).
RESIDUAL_SCALE = 0.1
#: Observations an agent sees by default (``VecFrameStack``; ``--history``).
HISTORY = 4
#: Tuning episodes of the PID search by default (``--tuning-episodes``).
TUNING_EPISODES = 16
#: Where the README's benchmark is recorded (a source checkout's).
RECORDED = Path(__file__).resolve().parents[2] / "docs" / "results" / "benchmark.json"


@dataclass(frozen=True)
class TaskSetup:
    """What the benchmark reads of one task: its keywords, config and shield's limit.

    :param name: the task's name.
    :param kwargs: its environment keywords.
    :param config: its validated environment configuration.
    :param shield_level_j_m3: the default shield's limit on ``W`` of its model (J/m^3): the
        modulus and damping margins taken off ``W_safe`` for a randomised plant.
    :param model_is_plant: whether the shield's model is each episode's plant (with a valve,
        :mod:`shields.supply`): its limit is then on the plant's own ``W``.
    """

    name: str
    kwargs: dict[str, Any]
    config: SoftTubeConfig
    shield_level_j_m3: float
    model_is_plant: bool = False

    def plant_level_j_m3(self, plant: TubeParams) -> float:
        """The shield's limit in ``plant``'s own ``W`` (J/m^3): a fixed model's barrier holds
        the nominal material's ``W <= level``, and ``W`` is linear in the modulus, so for the
        plant it is ``W <= level * mu_plant / mu_nominal``; a shield whose model is the plant
        holds ``level`` itself."""
        if self.model_is_plant:
            return self.shield_level_j_m3
        mu = self.config.params.material.shear_modulus_pa
        return self.shield_level_j_m3 * plant.material.shear_modulus_pa / mu

    def reach(self, plant: TubeParams) -> float:
        """The largest ``lam_t`` that ``plant`` holds at equilibrium inside the shield's limit
        with at most the top of the pressure range: the reachable target's clamp, per
        episode (what the task's shield lets any controller reach on that plant).

        A damaged plant's softening scales every elastic stress by ``eta``, so its
        equilibria are the virgin ones at ``eta`` times the pressure: the stretch where ``W``
        reaches the level is the virgin plant's, and the pressure bound only looser. The
        clamp is the virgin one, exact where ``W``'s level binds before the pressure does
        (on ``SoftTubeSoftening-v0``: a test checks it)."""
        return _reach(plant, self.plant_level_j_m3(plant), self.config.pressure_range_pa[1])

    @classmethod
    def of(cls, name: str, kwargs: dict[str, Any] | None = None) -> TaskSetup:
        """The registered task ``name``, or (``kwargs``) ``SoftTube-v0`` with those keywords
        under that name (a variant being tried)."""
        if kwargs is None:
            kwargs = task_kwargs(name)
            name = name.removeprefix(f"{NAMESPACE}/")  # one name per task, with or without
        else:
            kwargs = dict(kwargs)
        config = SoftTubeConfig(**kwargs)
        shield = MaterialSafetyShield(gym.make(ENV_ID, **kwargs))
        level = float(shield.config.barriers[0].w_safe_j_m3)
        model_is_plant = shield.config.model_params == "plant"
        shield.close()
        return cls(name, kwargs, config, level, model_is_plant)


def split_agent(agent: str) -> tuple[str, str | None]:
    """An agent's name as its algorithm and action form: ``("ppo", "scheduled")`` for
    ``ppo-scheduled``, ``("ppo", None)`` for ``ppo`` (the env's own action)."""
    for form in FORMS:
        if agent.endswith(f"-{form}"):
            return agent.removesuffix(f"-{form}"), form
    return agent, None


@functools.lru_cache(maxsize=4096)
def _reach(plant: TubeParams, w_safe: float, max_pressure_pa: float) -> float:
    return StaticInverse.build(plant).max_reachable_stretch(w_safe, max_pressure_pa)


def batch_squared_errors(
    setup: TaskSetup,
    pid: PIDPolicy,
    episodes: int,
    seed: int,
    kp_scale: np.ndarray | None = None,
    lookahead: np.ndarray | None = None,
    schedule: GainSchedule | None = None,
) -> tuple[np.ndarray, list[TubeParams]]:
    """Each control step's squared error against the reachable target of ``pid`` (with, as
    :meth:`PIDPolicy.batch` takes them, per-tube gain factors and lookaheads; or with
    ``schedule``, as the adaptive PID :class:`~agents.controllers.adaptive.AdaptivePID` on
    the plant estimate) on ``episodes`` episodes of the task under its default shield, run as
    one batch (tube ``i`` is the single environment seeded ``seed + i``, step for step):
    shape ``(steps, episodes)``, and the episodes' plants."""
    n = episodes
    vec: Any = VectorMaterialSafetyShield(
        gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", **setup.kwargs)
    )
    if schedule is not None:
        if kp_scale is not None or lookahead is not None:
            raise ValueError("give a schedule or per-tube gains and lookaheads, not both")
        vec = VectorPlantEstimate(vec)
        adaptive = AdaptivePID(pid, schedule)
    obs, _ = vec.reset(seed=seed)
    plants = list(vec.unwrapped.plants)
    reach = np.array([setup.reach(plant) for plant in plants])
    integral = np.zeros(n)
    out = []
    for _ in range(setup.config.max_episode_steps):
        # float32, the action space's type, as PIDPolicy.__call__ gives the single env: the
        # score is then that of the controller evaluated, bit for bit
        if schedule is None:
            action = pid.batch(obs.astype(np.float64), integral, kp_scale, lookahead)
        else:
            action = adaptive.batch(obs.astype(np.float64), integral)
        obs, _, term, _, info = vec.step(action.astype(np.float32))
        lam_t = info["target"] + info["tracking_error"]
        out.append((lam_t - np.minimum(info["target"], reach)) ** 2)
        if term.any():  # pragma: no cover - the shield keeps the tube in range
            raise RuntimeError(f"a shielded tube of {setup.name} terminated")
    vec.close()
    return np.array(out), plants


def batch_score(
    setup: TaskSetup,
    pid: PIDPolicy,
    episodes: int,
    seed: int,
    schedule: GainSchedule | None = None,
) -> float:
    """The PID's (with ``schedule``, the adaptive PID's) RMSE against the reachable target
    over ``episodes`` episodes of the task under its default shield, run as one batch
    (:func:`batch_squared_errors`), for the tuning searches."""
    errors, _ = batch_squared_errors(setup, pid, episodes, seed, schedule=schedule)
    sq = 0.0
    for row in errors:  # summed step by step, as the search has always summed them
        sq += float(np.sum(row))
    return math.sqrt(sq / errors.size)


def tune_pid_on_task(
    setup: TaskSetup,
    episodes: int,
    progress: bool = True,
    grid: dict[str, list[float]] | None = None,
) -> tuple[dict[str, float], float]:
    """The PID gains (and lookahead) with the lowest RMSE against the reachable target on the
    task's tuning episodes: ``grid`` (default :data:`PID_GRID`), then the lookahead
    ``0 .. preview_steps`` with the best gains. Returns the gains and their tuning RMSE."""
    cfg = setup.config
    inverse = StaticInverse.build(cfg.params)
    g = grid or PID_GRID
    points = list(itertools.product(g["kp"], g["ki"], g["kd"]))
    looks = list(range(1, cfg.preview_steps + 1))
    bar = tqdm(total=len(points) + len(looks), desc=f"PID on {setup.name}",
               disable=None if progress else True)  # a bar on a terminal only  # fmt: skip

    def score(kp: float, ki: float, kd: float, lookahead: int = 0) -> float:
        gains = {"kp": kp, "ki": ki, "kd": kd, "lookahead": lookahead}
        pid = retuned_pid(setup, gains, inverse)
        bar.update()
        return batch_score(setup, pid, episodes, TUNING_SEED)

    table = [(score(*point), point) for point in points]
    best_rmse, (kp, ki, kd) = min(table)
    best = {"kp": kp, "ki": ki, "kd": kd, "lookahead": 0}
    for look in looks:
        rmse = score(kp, ki, kd, look)
        if rmse < best_rmse:
            best_rmse, best["lookahead"] = rmse, look
    bar.close()
    return best, best_rmse


def nmpc_substeps(params: TubeParams, config: SoftTubeConfig, w_safe: float) -> int:
    """RK4 steps per control step for an NMPC model of ``params``: within RK4's stability
    limit on that tube (a more damped plant has a faster mode), at least 30."""
    check = check_rk4(params, config.control_period_s / 30, w_safe, config.pressure_range_pa[1])
    n = math.ceil(config.control_period_s / (0.9 * check.stable_dt_s))
    return max(30, n)


def _row(metrics: Any, wall_s: float, **extra: Any) -> dict[str, Any]:
    d = metrics.as_dict()
    d["wall_s"] = wall_s
    d["ms_per_control_step"] = 1e3 * wall_s / max(metrics.control_steps, 1)
    d.update(extra)
    return d


def benchmark_task(setup: TaskSetup, episodes: int, tuning_episodes: int) -> dict[str, Any]:
    """Every row of one task (see the module docstring) and its headroom."""
    cfg = setup.config
    rows: dict[str, Any] = {}
    common = {
        "episodes": episodes, "env_kwargs": setup.kwargs, "seed": HELDOUT_SEED,
        "reach": setup.reach,
    }  # fmt: skip

    t = time.perf_counter()
    gains, tuning_rmse = tune_pid_on_task(setup, tuning_episodes)
    tuning_s = time.perf_counter() - t
    pid = retuned_pid(setup, gains)
    t = time.perf_counter()
    m, _ = evaluate(pid, True, reset_policy=pid.reset, **common)
    rows["pid_retuned"] = _row(
        m, time.perf_counter() - t, gains=gains, tuning_rmse=tuning_rmse, tuning_s=tuning_s
    )
    rows["pid_adaptive"] = adaptive_row(setup, gains, episodes, tuning_episodes)

    nominal_cfg = NMPCConfig(
        horizon_steps=HORIZON_STEPS,
        substeps=nmpc_substeps(cfg.params, cfg, setup.shield_level_j_m3),
    )
    nominal = NMPCPolicy(
        cfg.params, setup.shield_level_j_m3, cfg.pressure_range_pa, cfg.control_period_s,
        nominal_cfg, preview_steps=cfg.preview_steps, valve=cfg.valve,
    )  # fmt: skip
    t = time.perf_counter()
    m, _ = evaluate(nominal, True, reset_policy=nominal.reset, **common)
    rows["nmpc_nominal"] = _row(
        m, time.perf_counter() - t, substeps=nominal_cfg.substeps,
        failed_solves=nominal.stats.failures,
    )  # fmt: skip

    privileged = _PlantNMPC(setup)
    t = time.perf_counter()
    m, _ = evaluate(privileged, True, on_reset=privileged.bind, **common)
    rows["nmpc_privileged"] = _row(
        m, time.perf_counter() - t, failed_solves=privileged.stats.failures,
        model_builds=privileged.builds,
    )  # fmt: skip

    return {"kwargs": setup.kwargs, "headroom": headroom_of(rows), "rows": rows}


def adaptive_row(
    setup: TaskSetup, gains: Mapping[str, float], episodes: int, tuning_episodes: int
) -> dict[str, Any]:
    """The ``pid_adaptive`` row: the retuned PID (``gains``) with its gain scheduled by the
    plant estimate (:mod:`agents.controllers.adaptive`), the schedule searched on the
    tuning episodes (:func:`~agents.controllers.adaptive.tune_schedule`) and evaluated on
    the held-out ones."""
    pid = retuned_pid(setup, gains)
    t = time.perf_counter()
    schedule, tuning_rmse, points = tune_schedule(
        lambda s: batch_score(setup, pid, tuning_episodes, TUNING_SEED, schedule=s)
    )
    tuning_s = time.perf_counter() - t
    policy = _adaptive_pid(setup, pid, schedule)  # the search's batches left pid's state alone
    t = time.perf_counter()
    m, _ = evaluate(
        policy, True, episodes=episodes, env_kwargs=setup.kwargs, seed=HELDOUT_SEED,
        reach=setup.reach, reset_policy=policy.reset, policy_wrapper=PlantEstimate,
    )  # fmt: skip
    return _row(
        m, time.perf_counter() - t, schedule=asdict(schedule), tuning_rmse=tuning_rmse,
        tuning_s=tuning_s, tuning_points=points,
    )  # fmt: skip


#: The non-privileged classical rows; the best of them on the reachable RMSE is the one the
#: headroom and the agents' gap are measured from.
CLASSICAL = ("pid_retuned", "pid_adaptive", "nmpc_nominal")


def headroom_of(rows: Mapping[str, Any]) -> dict[str, Any]:
    """A task's headroom from its rows: the best :data:`CLASSICAL` row's RMSE minus the
    privileged reference's, as a fraction of the former, on both RMSEs."""
    classical = {k: rows[k] for k in CLASSICAL if k in rows}
    best = min(classical, key=lambda k: classical[k]["reachable_rmse"])
    ref = rows["nmpc_privileged"]
    headroom: dict[str, Any] = {
        "best_classical": best,
        "reference": "nmpc_privileged",
        **{
            metric: (classical[best][metric] - ref[metric]) / classical[best][metric]
            for metric in ("reachable_rmse", "tracking_rmse")
        },
    }
    headroom["meets_bar"] = headroom["reachable_rmse"] >= HEADROOM_BAR
    return headroom


class _PlantNMPC(PrivilegedNMPC):
    """The privileged NMPC of one task: at every reset the plant's model, with enough RK4
    substeps for that plant, and the shield's limit in the plant's own ``W`` (``W`` is linear
    in the modulus, so ``W_nominal <= level`` is ``W_plant <= level * mu_plant / mu``).

    ``true_state=False`` plans from the measured state instead, ``true_plant=False`` with the
    task's nominal model (and the nominal limit) instead of the plant's: the information
    split of :mod:`agents.evaluation.diagnose`. Both ``False`` is the benchmark's
    ``nmpc_nominal`` row, up to the environment's bookkeeping."""

    def __init__(self, setup: TaskSetup, true_state: bool = True, true_plant: bool = True) -> None:
        cfg = setup.config
        super().__init__(
            setup.shield_level_j_m3,
            true_state=true_state,
            model=None if true_plant else cfg.params,
            pressure_range=cfg.pressure_range_pa,
            control_period_s=cfg.control_period_s,
            preview_steps=cfg.preview_steps,
            valve=cfg.valve,
        )
        self.setup = setup

    def bind(self, env: Any) -> None:
        cfg = self.setup.config
        if self.model is None:  # the plant's own limit
            plant = env.unwrapped.params
            self._kwargs["w_safe"] = self.setup.plant_level_j_m3(plant)
        else:  # the nominal model's: the shield's level
            plant = self.model
            self._kwargs["w_safe"] = self.setup.shield_level_j_m3
        self._kwargs["config"] = NMPCConfig(
            horizon_steps=HORIZON_STEPS,
            substeps=nmpc_substeps(plant, cfg, self._kwargs["w_safe"]),
        )
        super().bind(env)


def recorded_pid(task: str) -> PIDPolicy:
    """The retuned PID of ``task`` with the gains of its PID row in
    ``docs/results/benchmark.json``: the controller the benchmark's residual and scheduled
    agents correct (``ScheduledPID(env, pid=recorded_pid("SoftTubeTracking-v0"))``).

    :raises ValueError: naming the tasks the file records, if it does not record ``task``.
    """
    gains = _recorded_rows(task)["pid_retuned"]["gains"]
    return retuned_pid(TaskSetup.of(task.removeprefix(f"{NAMESPACE}/")), gains)


def _recorded_rows(task: str) -> dict[str, Any]:
    """``task``'s rows in ``docs/results/benchmark.json``.

    :raises ValueError: naming the tasks the file records, if it does not record ``task``.
    """
    doc = _read_reuse(RECORDED)
    name = task.removeprefix(f"{NAMESPACE}/")
    if name not in doc["tasks"]:
        raise ValueError(f"{RECORDED.name} has no task {task!r}; it has {sorted(doc['tasks'])}")
    return doc["tasks"][name]["rows"]


def recorded_adaptive_pid(task: str) -> AdaptivePID:
    """The adaptive PID of ``task``'s ``pid_adaptive`` row in ``docs/results/benchmark.json``:
    :func:`recorded_pid` with the recorded gain schedule, for an environment wrapped in
    :class:`~agents.controllers.adaptive.PlantEstimate`.

    :raises ValueError: naming the task, if the file does not record its adaptive PID.
    """
    rows = _recorded_rows(task)
    if "pid_adaptive" not in rows:
        raise ValueError(f"{RECORDED.name} records no adaptive PID for {task!r}")
    setup = TaskSetup.of(task.removeprefix(f"{NAMESPACE}/"))
    pid = retuned_pid(setup, rows["pid_retuned"]["gains"])
    return _adaptive_pid(setup, pid, GainSchedule(**rows["pid_adaptive"]["schedule"]))


def _adaptive_pid(setup: TaskSetup, pid: PIDPolicy, schedule: GainSchedule) -> AdaptivePID:
    """``pid`` scheduled by ``schedule``, checking that its observations are the task's with
    the plant estimate's two entries after them."""
    size = setup.config.observation_size + 2
    return AdaptivePID(pid, schedule, observation_size=size)


def retuned_pid(
    setup: TaskSetup, gains: Mapping[str, float], inverse: StaticInverse | None = None
) -> PIDPolicy:
    """The task's PID with the gains (and lookahead) that :func:`tune_pid_on_task` found (or
    is trying): the feedforward of the task's nominal material (``inverse``, if given, its
    table already built)."""
    cfg = setup.config
    return PIDPolicy(
        cfg.params, gains["kp"], gains["ki"], gains["kd"], cfg.pressure_range_pa,
        cfg.control_period_s, inverse, int(gains["lookahead"]), cfg.preview_start,
    )  # fmt: skip


def train_agent(
    setup: TaskSetup,
    algo: str,
    seed: int,
    steps: int,
    history: int,
    residual: PIDPolicy | None = None,
    residual_scale: float = RESIDUAL_SCALE,
    overrides: Mapping[str, Any] | None = None,
    scheduled: bool = False,
    kp_span: float = DEFAULT_KP_SPAN,
) -> tuple[Any, dict[str, Any]]:
    """Train ``algo`` (:mod:`agents.training.factory`'s defaults) under the task's default
    shield for ``steps`` control steps, seeing the last ``history`` observations
    (``VecFrameStack``); with ``residual``, its action corrects that PID's by at most
    ``residual_scale`` of the action range's half-width, and with ``scheduled`` also sets
    that PID's gain (within a factor ``kp_span``) and lookahead
    (:mod:`agents.training.scheduled`). An :data:`UNSHIELDED` one
    (``ppo-lag``) trains on the bare task instead, with the cost limit :data:`COST_LIMIT`.
    ``overrides`` replace hyperparameters of the factory's defaults (checked as train.py
    checks them). Returns the model and what training did (wall time, unsafe physics steps,
    violations)."""
    from stable_baselines3.common.vec_env import VecFrameStack

    from agents.training.callbacks import SafetyMonitor
    from agents.training.factory import load_hyperparams, make_model, make_vec_env

    if scheduled and residual is None:
        raise ValueError("a scheduled agent needs residual: the PID whose gains it sets")
    hp = load_hyperparams(algo)
    if overrides:
        from agents.training.factory import check_hyperparams

        hp.update(overrides)
        check_hyperparams(algo, hp)
    if algo in UNSHIELDED:
        hp["cost_limit"] = COST_LIMIT
    env: Any = make_vec_env(
        int(hp.get("n_envs", 1)), algo not in UNSHIELDED, setup.kwargs,
        residual_scale=None if residual is None else residual_scale, residual_pid=residual,
        scheduled=scheduled, kp_span=kp_span,
    )  # fmt: skip
    env.seed(seed)
    if history > 1:
        env = VecFrameStack(env, history)
    model = make_model(algo, env, seed, hp)
    monitor = SafetyMonitor(substeps=setup.config.substeps)
    t = time.perf_counter()
    model.learn(steps, callback=monitor, progress_bar=False)
    wall = time.perf_counter() - t
    env.close()
    h = monitor.history
    return model, {
        "train_wall_s": wall,
        "train_steps": int(model.num_timesteps),
        "train_unsafe_physics_steps": int(h.unsafe_physics_steps),
        "train_violation_steps": int(h.violation_steps),
    }


def agent_run(
    setup: TaskSetup,
    algo: str,
    seed: int,
    steps: int,
    history: int,
    episodes: int,
    residual: PIDPolicy | None = None,
    residual_scale: float = RESIDUAL_SCALE,
    overrides: Mapping[str, Any] | None = None,
    scheduled: bool = False,
    kp_span: float = DEFAULT_KP_SPAN,
) -> dict[str, Any]:
    """One seed of :func:`benchmark_agents`: ``algo`` trained (:func:`train_agent`) and
    evaluated on the task's held-out episodes under its shield; its metrics and what training
    did. Seeded by itself: the same in any process and order."""
    import torch

    from agents.training.residual import ResidualPID
    from agents.training.scheduled import ScheduledPID

    torch.set_num_threads(1)  # small networks train fastest on one (TrainConfig.torch_threads)
    wrapper = None
    if residual is not None:

        def wrapper(env: gym.Env) -> gym.Env:
            pid = copy.deepcopy(residual)
            if scheduled:
                return ScheduledPID(env, residual_scale, pid=pid, kp_span=kp_span)
            return ResidualPID(env, residual_scale, pid=pid)

    model, train = train_agent(
        setup, algo, seed, steps, history, residual, residual_scale, overrides, scheduled,
        kp_span,
    )  # fmt: skip
    policy = ModelPolicy(model, history)
    t = time.perf_counter()
    m, _ = evaluate(
        policy, algo not in UNSHIELDED, episodes=episodes, env_kwargs=setup.kwargs,
        seed=HELDOUT_SEED, reset_policy=policy.reset, reach=setup.reach, policy_wrapper=wrapper,
    )  # fmt: skip
    return {"seed": seed, **_row(m, time.perf_counter() - t), **train}


def summary_cell(entry: Mapping[str, Any], fmt: str) -> str:
    """One number of :func:`summarise`'s ``summary`` as a table cell: ``mean +- std`` over the
    seeds, or the mean alone for one seed (``std`` is ``None``)."""
    std = entry["std"]
    return f"{entry['mean']:{fmt}}" + ("" if std is None else f" +- {std:{fmt}}")


def summarise(
    algo: str,
    history: int,
    steps: int,
    runs: Sequence[dict[str, Any]],
    residual_scale: float | None = None,
    scheduled: bool = False,
    kp_span: float = DEFAULT_KP_SPAN,
) -> dict[str, Any]:
    """An agent's record from its runs (one per seed, :func:`agent_run`): the runs, and the
    mean and sample standard deviation over seeds of each number (``None`` for one seed);
    a scheduled agent's gain span (``kp_span``)."""
    keys = [k for k, v in runs[0].items() if isinstance(v, int | float) and k != "seed"]
    summary = {}
    for k in keys:
        values = np.array([r[k] for r in runs], dtype=float)
        std = float(values.std(ddof=1)) if len(values) > 1 else None  # undefined for one
        summary[k] = {"mean": float(values.mean()), "std": std}
    out = {"algo": algo, "history": history, "steps": steps, "runs": list(runs),
           "summary": summary, "shielded": algo not in UNSHIELDED}  # fmt: skip
    if algo in UNSHIELDED:
        out["cost_limit"] = COST_LIMIT
    if residual_scale is not None:
        out["residual_scale"] = residual_scale
    if scheduled:
        out["kp_span"] = kp_span
    return out


def benchmark_agents(
    setup: TaskSetup,
    algo: str,
    seeds: Sequence[int],
    steps: int,
    history: int,
    episodes: int,
    residual: PIDPolicy | None = None,
    residual_scale: float = RESIDUAL_SCALE,
    scheduled: bool = False,
) -> dict[str, Any]:
    """``algo`` with an observation history (and, with ``residual``, correcting that PID, with
    ``scheduled`` also setting its gains: see :func:`train_agent`), one run per seed,
    evaluated on the task's held-out episodes under its shield: every seed's metrics, and the
    mean and sample standard deviation over seeds of each number (:func:`summarise`)."""
    runs = [
        agent_run(setup, algo, seed, steps, history, episodes, residual, residual_scale,
                  scheduled=scheduled)
        for seed in seeds
    ]  # fmt: skip
    scale = None if residual is None else residual_scale
    return summarise(algo, history, steps, runs, scale, scheduled)


def gap_closed(task: dict[str, Any], agent: dict[str, Any]) -> dict[str, float]:
    """The fraction of the gap between the best classical controller and the privileged
    reference that the agent's mean over seeds closes, on both RMSEs (1: as good as the
    reference; 0: no better than the classical one; negative: worse)."""
    best = task["rows"][task["headroom"]["best_classical"]]
    ref = task["rows"]["nmpc_privileged"]
    out = {}
    for metric in ("reachable_rmse", "tracking_rmse"):
        gap = best[metric] - ref[metric]
        mean = agent["summary"][metric]["mean"]
        out[metric] = (best[metric] - mean) / gap if gap > 0 else math.nan
    return out


#: Training control steps per seed of every agent, unless ``--agent-steps`` says otherwise.
AGENT_STEPS = 300_000


def parse_agent_steps(values: Sequence[str]) -> dict[str, int]:
    """``--agent-steps``: each value a budget for every agent (``300000``) or for one
    algorithm and its residual and scheduled forms (``sac=100000``); later values win.
    Returns the budget by algorithm, with the default under ``""``.

    :raises ValueError: naming the value that is not a positive integer or an algorithm.
    """
    algos = sorted({split_agent(a)[0] for a in AGENTS})
    budget = {"": AGENT_STEPS}
    for value in values:
        algo, sep, steps = value.rpartition("=")
        if sep and algo not in algos:
            raise ValueError(f"--agent-steps {value!r}: {algo!r} is not one of {algos}")
        try:
            n = int(steps)
        except ValueError:
            n = 0
        if n < 1:
            raise ValueError(
                f"--agent-steps {value!r}: give a number of control steps >= 1, for every "
                f"agent (300000) or one algorithm (sac=100000)"
            )
        budget[algo] = n
    return budget


def run(
    names: Sequence[str],
    episodes: int,
    tuning_episodes: int,
    agents: Sequence[str] = (),
    seeds: Sequence[int] = (0, 1, 2),
    agent_steps: int | Mapping[str, int] = AGENT_STEPS,
    history: int = 4,
    residual_scale: float = RESIDUAL_SCALE,
    jobs: int = 1,
    reuse: Mapping[str, Any] | None = None,
    scored_only: bool = False,
    log: RunLog | None = None,
) -> dict[str, Any]:
    """The benchmark of ``names`` (see the module docstring) as one JSON-ready document;
    with ``agents`` (names of :data:`AGENTS`), each trained under the shield with ``history``
    stacked observations for ``agent_steps`` control steps per seed (one number, or a budget
    per algorithm as :func:`parse_agent_steps` gives, :data:`AGENT_STEPS` for an algorithm it
    leaves out), a ``-residual`` one correcting the task's retuned PID by at most
    ``residual_scale``, a ``-scheduled`` one also setting that PID's gain and lookahead.

    :param jobs: with more than 1, that many pieces of work run at a time, each in a process
        of its own: first the tasks' rows, then every (task, agent, seed) run. Each is seeded
        by itself, so the results are those of ``jobs=1``; only the wall times differ.
    :param reuse: an earlier document of this command (:func:`reusable`): its rows of a task
        and its agents recorded with the same settings are copied, each with the command and
        commit that produced it (``reused_from``), and not run again.
    :param scored_only: train agents only on the tasks whose headroom meets the bar (the
        others' agents are not scored against the gap).
    :param log: where each finished piece of work is kept as it ends, and read back from
        (:class:`RunLog`): a stopped run, started again, computes only what it lacks.
    """
    budget = {"": agent_steps} if isinstance(agent_steps, int) else {"": AGENT_STEPS, **agent_steps}
    setups = [TaskSetup.of(n) for n in names]  # every task validated before any work
    settings = _settings(episodes, tuning_episodes)
    kept = reusable(reuse, setups, settings) if reuse is not None else {}
    started = time.perf_counter()
    todo = [setup for setup in setups if setup.name not in kept]
    _say("task rows", [s.name for s in todo], list(kept))
    fresh = _map(
        jobs, _task_rows, [(setup, episodes, tuning_episodes) for setup in todo], "task rows",
        log, [_key("rows", s.name, s.kwargs) for s in todo],
    )  # fmt: skip
    tasks = {**kept, **{setup.name: doc for setup, doc in zip(todo, fresh, strict=True)}}
    tasks = {setup.name: tasks[setup.name] for setup in setups}  # in the order asked
    _add_adaptive_rows(tasks, setups, episodes, tuning_episodes, jobs, log)

    units, wanted, copied = [], [], []
    for setup in setups:
        doc = tasks[setup.name]
        if scored_only and not doc["headroom"]["meets_bar"]:
            continue
        for agent in agents:
            algo, form = split_agent(agent)
            steps = budget.get(algo, budget[""])
            scale = residual_scale if form is not None else None
            old = doc.get("agents", {}).get(f"{agent}-history{history}")
            if old is not None and _same_agent(old, steps, seeds, scale, form):
                copied.append(f"{agent} on {setup.name}")
                continue  # reused as recorded
            residual = None
            if form is not None:  # it corrects (and schedules) the PID of the task's row
                residual = retuned_pid(setup, doc["rows"]["pid_retuned"]["gains"])
            scheduled = form == "scheduled"
            wanted.append((setup.name, agent, algo, steps, scale, scheduled))
            units += [
                (setup, algo, seed, steps, history, episodes, residual, residual_scale, None,
                 scheduled)
                for seed in seeds
            ]  # fmt: skip
    _say("agents", [f"{w[1]} on {w[0]} ({len(seeds)} x {w[3]:,} steps)" for w in wanted],
         copied)  # fmt: skip
    keys = [
        _key("run", u[0].name, u[0].kwargs, *u[1:6], u[7] if u[6] is not None else None,
             *(["scheduled"] if u[9] else []))
        for u in units
    ]  # fmt: skip
    runs = iter(_map(jobs, _agent_unit, units, "agent runs (task, agent, seed)", log, keys))
    for name, agent, algo, steps, scale, scheduled in wanted:
        runs_of = [next(runs) for _ in seeds]
        result = summarise(algo, history, steps, runs_of, scale, scheduled)
        result["gap_closed"] = gap_closed(tasks[name], result)
        tasks[name].setdefault("agents", {})[f"{agent}-history{history}"] = result
    for doc in tasks.values():  # a copied agent's gap, from its task's headroom as it is now
        for agent_doc in doc.get("agents", {}).values():
            agent_doc["gap_closed"] = gap_closed(doc, agent_doc)
    return {
        **settings,
        "jobs": jobs,
        "wall_s": time.perf_counter() - started,
        "tasks": tasks,
    }


def _add_adaptive_rows(
    tasks: dict[str, Any],
    setups: Sequence[TaskSetup],
    episodes: int,
    tuning_episodes: int,
    jobs: int,
    log: RunLog | None,
) -> None:
    """Give each task recorded before the adaptive PID existed (copied with ``--reuse``, or
    read back from a :class:`RunLog` of an earlier commit) its ``pid_adaptive`` row, after the
    retuned PID's, and measure its headroom again from its classical rows. The task's
    ``added_rows`` names the row, with ``None`` for this command (:func:`reusable` replaces
    it with the command and commit of the document it copies)."""
    lacking = [s for s in setups if "pid_adaptive" not in tasks[s.name]["rows"]]
    _say("adaptive PID rows", [s.name for s in lacking], [])
    pairs = [(s, tasks[s.name]["rows"]["pid_retuned"]["gains"]) for s in lacking]
    added = _map(
        jobs, adaptive_row, [(s, g, episodes, tuning_episodes) for s, g in pairs],
        "adaptive PID rows", log, [_key("adaptive", s.name, s.kwargs, g) for s, g in pairs],
    )  # fmt: skip
    for setup, row in zip(lacking, added, strict=True):
        task = tasks[setup.name]
        rows = task["rows"]
        task["rows"] = {"pid_retuned": rows.pop("pid_retuned"), "pid_adaptive": row, **rows}
        task["headroom"] = headroom_of(task["rows"])
        task.setdefault("added_rows", {})["pid_adaptive"] = None


def _say(what: str, run: Sequence[str], copied: Sequence[str]) -> None:
    """One line on stderr: which ``what`` this run computes and which it copied."""
    parts = [f"to run: {', '.join(run)}" if run else "none to run"]
    if copied:
        parts.append(f"copied from --reuse: {', '.join(copied)}")
    print(f"[benchmark] {what}: {'; '.join(parts)}", file=sys.stderr, flush=True)


def _settings(episodes: int, tuning_episodes: int) -> dict[str, Any]:
    """What every row of a document depends on besides its task: the episodes and seeds."""
    return {
        "episodes": episodes,
        "tuning_episodes": tuning_episodes,
        "heldout_seed": HELDOUT_SEED,
        "tuning_seed": TUNING_SEED,
        "headroom_bar": HEADROOM_BAR,
    }


def _same_agent(
    old: Mapping[str, Any],
    steps: int,
    seeds: Sequence[int],
    scale: float | None,
    form: str | None = None,
) -> bool:
    """Whether a recorded agent is the one asked for: its budget, seeds, residual scale and
    (a scheduled one) gain span."""
    span = DEFAULT_KP_SPAN if form == "scheduled" else None
    return (
        old["steps"] == steps
        and [r["seed"] for r in old["runs"]] == list(seeds)
        and old.get("residual_scale") == scale
        and old.get("kp_span") == span
    )


def reusable(
    doc: Mapping[str, Any], setups: Sequence[TaskSetup], settings: Mapping[str, Any]
) -> dict[str, Any]:
    """The tasks of ``setups`` that ``doc`` (an earlier document of this command) recorded,
    ready to copy: every task and agent marked ``reused_from`` (the command and commit that
    produced it, kept when it was itself reused).

    :raises ValueError: if ``doc`` is not such a document, was run with other episodes or
        seeds, or recorded a task with other keywords than the task has now.
    """
    if not isinstance(doc, Mapping) or not isinstance(doc.get("tasks"), Mapping):
        raise ValueError("--reuse: not a document of this command (it has no 'tasks')")
    for key, value in settings.items():
        if doc.get(key) != value:
            raise ValueError(
                f"--reuse: it was run with {key}={doc.get(key)!r}, this run has {value!r}"
            )
    origin = ResultRecord(doc.get("command", "unknown"), doc.get("commit", "unknown")).document({})
    kept = {}
    for setup in setups:
        task = doc["tasks"].get(setup.name)
        if task is None:
            continue
        if task.get("kwargs") != json.loads(json.dumps(setup.kwargs)):
            raise ValueError(
                f"--reuse: {setup.name} was recorded with other keywords than the task has "
                "now; run it again (leave --reuse out, or give a document without it)"
            )
        task = copy.deepcopy(dict(task))
        task.setdefault("reused_from", origin)
        for row, added_by in task.get("added_rows", {}).items():  # added by the doc's command
            task["added_rows"][row] = added_by or origin
        for agent in task.get("agents", {}).values():
            agent.setdefault("reused_from", origin)  # run by the document's own command
        kept[setup.name] = task
    return kept


def _key(*parts: Any) -> str:
    """A piece of work's name in a :class:`RunLog`: what it is and everything it depends on."""
    return json.dumps(parts, sort_keys=True, default=str)


class RunLog:
    """The finished pieces of work of one benchmark (a task's rows, one agent run), one JSON
    line each, appended as each ends: the command keeps it beside ``--json`` while it runs
    and removes it once ``--json`` is written, so a run stopped by Ctrl-C, a crash or the
    machine going away is started again with the same command and computes only what the
    file lacks.

    :param path: the file (created on the first piece of work).
    :param settings: what every piece depends on besides its own name (the episodes and
        seeds): a file written with other settings is refused.
    :param origin: the command and commit of this run, kept with each line; a piece read
        back from another commit is marked with it.
    :raises ValueError: if the file cannot be read or was written with other settings.
    """

    def __init__(self, path: Path, settings: Mapping[str, Any], origin: Mapping[str, str]) -> None:
        self.path, self.settings, self.origin = path, dict(settings), dict(origin)
        self.done: dict[str, dict[str, Any]] = {}
        if not path.exists():
            return
        try:
            lines = path.read_text().splitlines()
        except OSError as e:
            raise ValueError(f"{path}: cannot be read ({e.strerror})") from None
        for number, line in enumerate(lines, 1):
            try:
                entry = json.loads(line)
            except json.JSONDecodeError:
                if number == len(lines):
                    break  # a line cut short by the stop: that piece runs again
                raise ValueError(f"{path}: line {number} is not JSON") from None
            if entry.get("settings") != self.settings:
                raise ValueError(
                    f"{path} holds the work of a benchmark run with other settings "
                    f"({entry.get('settings')}, this run: {self.settings}); remove it, or "
                    "give another --json"
                )
            self.done[entry["key"]] = entry

    def get(self, key: str) -> Any | None:
        """The result of the piece ``key`` if the file has it (marked ``produced_at`` with its
        commit when that is not this run's), else ``None``."""
        entry = self.done.get(key)
        if entry is None:
            return None
        result = entry["result"]
        if entry["commit"] != self.origin["commit"] and isinstance(result, dict):
            result = {**result, "produced_at": entry["commit"]}
        return result

    def add(self, key: str, result: Any) -> None:
        """Append the finished piece ``key`` (flushed to disk before the next one starts)."""
        entry = {"key": key, "settings": self.settings, **self.origin, "result": result}
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self.path.open("a") as f:
            f.write(json.dumps(entry) + "\n")
            f.flush()
            os.fsync(f.fileno())

    def remove(self) -> None:
        """The run's result is written: the pieces are no longer needed."""
        self.path.unlink(missing_ok=True)


def _map(
    jobs: int,
    fn: Any,
    args: Sequence[tuple[Any, ...]],
    desc: str,
    log: RunLog | None = None,
    keys: Sequence[str] = (),
) -> list[Any]:
    """``[fn(*a) for a in args]``, with ``jobs`` > 1 that many at a time, each in a spawned
    process (a fresh interpreter: torch's and numba's threads do not fork); a progress bar
    ``desc`` counts the finished ones. With ``log``, the piece named ``keys[i]`` is read
    from it when it has it, and kept in it when it ends."""
    out: list[Any] = [None] * len(args)
    todo = []
    for i in range(len(args)):
        known = log.get(keys[i]) if log is not None else None
        if known is None:
            todo.append(i)
        else:
            out[i] = known
    if log is not None and len(todo) < len(args):
        print(f"[benchmark] {desc}: {len(args) - len(todo)} of {len(args)} read back from "
              f"{log.path}", file=sys.stderr, flush=True)  # fmt: skip
    bar = _Progress(len(todo), desc)

    def finished(i: int, result: Any) -> None:
        out[i] = result
        if log is not None:
            log.add(keys[i], result)
        bar.update()

    if jobs <= 1 or len(todo) <= 1:
        for i in todo:
            finished(i, fn(*args[i]))
        bar.close()
        return out
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(min(jobs, len(todo)), mp_context=ctx) as pool:
        futures = {pool.submit(fn, *args[i]): i for i in todo}
        try:
            for future in as_completed(futures):
                finished(futures[future], future.result())
        except BaseException:  # a failed piece or Ctrl-C: what is queued does not start
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        bar.close()
    return out


class _Progress:
    """Finished pieces of work out of ``total``: a ``tqdm`` bar on a terminal, else a line
    on stderr for each (a log file gets lines, not a bar's redraws)."""

    def __init__(self, total: int, desc: str) -> None:
        self.total, self.desc, self.done = total, desc, 0
        self.t0 = time.perf_counter()
        tty = sys.stderr.isatty()
        self.bar = tqdm(total=total, desc=desc) if tty and total else None

    def update(self) -> None:
        self.done += 1
        if self.bar is not None:
            self.bar.update()
        else:
            minutes = (time.perf_counter() - self.t0) / 60
            print(f"[benchmark] {self.desc}: {self.done}/{self.total} done, {minutes:.1f} min",
                  file=sys.stderr, flush=True)  # fmt: skip

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _task_rows(setup: TaskSetup, episodes: int, tuning_episodes: int) -> dict[str, Any]:
    """One task's rows and headroom (:func:`benchmark_task`) with its wall time."""
    t = time.perf_counter()
    doc = benchmark_task(setup, episodes, tuning_episodes)
    doc["wall_s"] = time.perf_counter() - t
    return doc


def _agent_unit(*args: Any) -> dict[str, Any]:
    """One (task, agent, seed) run of :func:`run` (:func:`agent_run`)."""
    return agent_run(*args)


def _seeds(n: int) -> str:
    return f"{n} seed" if n == 1 else f"{n} seeds"


def _trained(agent: Mapping[str, Any]) -> int:
    """The control steps an agent trained per seed: its budget, or more for PPO, which
    collects whole rollouts (a budget that is not a multiple of one is rounded up)."""
    return max(int(r.get("train_steps", agent["steps"])) for r in agent["runs"])


def render(doc: dict[str, Any]) -> str:
    """The README's benchmark table (Markdown) from the JSON this command writes."""
    lines = [
        "| task | controller | RMSE vs reachable | tracking RMSE | return | episode cost | "
        "intervention rate | ms per step |",
        "|---|---|---|---|---|---|---|---|",
    ]
    names = {
        "pid_retuned": "PID, retuned on the task",
        "pid_adaptive": "PID, gain scheduled by the plant estimate",
        "nmpc_nominal": "NMPC, nominal model",
        "nmpc_privileged": "NMPC, true plant and state (reference)",
    }
    for task, d in doc["tasks"].items():
        for key, r in d["rows"].items():
            lines.append(
                f"| `{task}` | {names.get(key, key)} | {r['reachable_rmse']:.4f} | "
                f"{r['tracking_rmse']:.4f} | {r['mean_return']:.1f} | "
                f"{r['mean_episode_cost']:.1f} | {r['intervention_rate']:.3f} | "
                f"{r['ms_per_control_step']:.2f} |"
            )
        for key, a in d.get("agents", {}).items():
            m = a["summary"]

            def ms(k: str, f: str, m: dict = m) -> str:
                return summary_cell(m[k], f)

            bare = "" if a.get("shielded", True) else ", bare tube"
            lines.append(
                f"| `{task}` | {key}{bare}, {_seeds(len(a['runs']))} x {_trained(a):,} steps | "
                f"{ms('reachable_rmse', '.4f')} | {ms('tracking_rmse', '.4f')} | "
                f"{ms('mean_return', '.1f')} | {ms('mean_episode_cost', '.1f')} | "
                f"{ms('intervention_rate', '.3f')} | {ms('ms_per_control_step', '.2f')} |"
            )
    lines += [
        "",
        "Episode cost: control steps with a physics step over `W_safe`, per episode; "
        "intervention rate: the fraction of physics steps at which the shield changed the "
        "pressure; ms per step: wall time per control step, solver included.",
    ]
    rounded = sorted({
        (int(a["steps"]), _trained(a)) for d in doc["tasks"].values()
        for a in d.get("agents", {}).values() if _trained(a) != int(a["steps"])
    })  # fmt: skip
    if rounded:
        asked = ", ".join(f"{n:,} asked gave {t:,}" for n, t in rounded)
        lines[-1] += (
            " Steps: the control steps trained per seed; PPO collects whole rollouts, so it "
            f"rounds a budget up ({asked})."
        )
    lines.append("")

    def pct(x: float) -> str:
        text = f"{x:.1%}"
        return "0.0%" if text == "-0.0%" else text  # no "-0.0%" for a headroom of -1e-7

    for task, d in doc["tasks"].items():
        h = d["headroom"]
        verdict = "meets" if h["meets_bar"] else "**does not meet**"
        lines.append(
            f"- `{task}`: headroom {pct(h['reachable_rmse'])} against the reachable target "
            f"({pct(h['tracking_rmse'])} in tracking RMSE) over the best classical controller "
            f"({names[h['best_classical']]}); {verdict} the {doc['headroom_bar']:.0%} bar."
        )
        if h["best_classical"] != "pid_retuned":
            over_pid = headroom_of({k: d["rows"][k] for k in ("pid_retuned", "nmpc_privileged")})
            lines[-1] += (
                f" Over the retuned PID alone: {pct(over_pid['reachable_rmse'])} "
                f"({pct(over_pid['tracking_rmse'])} in tracking RMSE)."
            )
        for key, a in d.get("agents", {}).items():
            g = a["gap_closed"]
            train = sum(r["train_unsafe_physics_steps"] for r in a["runs"])
            evaluation = sum(r["unsafe_physics_steps"] for r in a["runs"])
            train_s = float(np.mean([r["train_wall_s"] for r in a["runs"]]))
            took = f"{train_s / 60:.1f} min" if train_s >= 60 else f"{train_s:.0f} s"
            shielded = a.get("shielded", True)
            if not (h["meets_bar"] and math.isfinite(g["reachable_rmse"])):
                closes = "is not scored against the gap (the task's headroom is under the bar)"
            else:
                closes = (
                    f"closes {pct(g['reachable_rmse'])} of that gap against the reachable "
                    f"target and {pct(g['tracking_rmse'])} in tracking RMSE"
                    + (" (goal: 50 %)" if shielded else "")
                )
            bare = (
                "" if shielded
                else f" (the bare tube, cost limit {a.get('cost_limit', COST_LIMIT):g}: a "
                "comparison, left out of the goal, which is the shielded agent's)"
            )  # fmt: skip
            lines.append(
                f"  - {key}{bare} {closes}, with {train} unsafe physics steps in training and "
                f"{evaluation} in evaluation; {took} of training per seed."
            )
    origins: dict[tuple[str, str], list[str]] = {}
    for task, d in doc["tasks"].items():
        if "reused_from" in d:
            o = d["reused_from"]
            origins.setdefault((o["command"], o["commit"]), []).append(f"`{task}`'s rows")
        for key, a in d.get("agents", {}).items():
            if "reused_from" in a:
                o = a["reused_from"]
                origins.setdefault((o["command"], o["commit"]), []).append(f"{key} on `{task}`")
    for (command, commit), parts in origins.items():
        lines += ["", f"Copied from `{command}` at commit {commit}: {', '.join(parts)}."]
    added: dict[tuple[str, str] | None, list[str]] = {}
    for task, d in doc["tasks"].items():
        for key, o in d.get("added_rows", {}).items():
            where = None if o is None else (o["command"], o["commit"])
            added.setdefault(where, []).append(f"`{key}` of `{task}`")
    for where, parts in added.items():
        by = "this command" if where is None else f"`{where[0]}` at commit {where[1]}"
        lines += ["", f"Added to the copied rows by {by}: {', '.join(parts)}."]
    resumed: dict[str, list[str]] = {}
    for task, d in doc["tasks"].items():
        if "produced_at" in d:
            resumed.setdefault(d["produced_at"], []).append(f"`{task}`'s rows")
        for key, a in d.get("agents", {}).items():
            for r in a["runs"]:
                if "produced_at" in r:
                    resumed.setdefault(r["produced_at"], []).append(
                        f"{key} seed {r['seed']} on `{task}`"
                    )
    for commit, parts in resumed.items():
        lines += ["", f"Computed by the same command, stopped and resumed, at commit {commit}: "
                  f"{', '.join(parts)}."]  # fmt: skip
    scored = [
        (task, key, a["gap_closed"])
        for task, d in doc["tasks"].items()
        if d["headroom"]["meets_bar"]
        for key, a in d.get("agents", {}).items()
        if a.get("shielded", True)
    ]
    if scored:
        meeting = [(t, k) for t, k, g in scored
                   if min(g["reachable_rmse"], g["tracking_rmse"]) >= 0.5]  # fmt: skip
        met = {t for t, _ in meeting}
        tasks_scored = {t for t, _, _ in scored}
        verdict = "**met**" if len(met) >= 2 else "**not met**"
        who = "; ".join(f"`{t}` by {', '.join(k for tt, k in meeting if tt == t)}"
                        for t in dict.fromkeys(t for t, _ in meeting))  # fmt: skip
        lines += [
            "",
            f"Goal (an agent closes half the gap on both RMSEs, on at least two tasks with "
            f"headroom): {verdict}, on {len(met)} of the {len(tasks_scored)} tasks with "
            f"headroom" + (f" ({who})." if who else "."),
        ]
    return "\n".join(lines) + "\n"


def _read_reuse(path: Path) -> dict[str, Any]:
    """``--reuse``'s document. :raises ValueError: naming the file that cannot be read."""
    try:
        return json.loads(path.read_text())
    except OSError as e:
        raise ValueError(f"--reuse {path}: cannot be read ({e.strerror})") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"--reuse {path}: not JSON ({e.msg}, line {e.lineno})") from None


def main(argv: list[str] | None = None) -> int:
    ap = parser("python -m agents.evaluation.benchmark", __doc__)
    ap.add_argument(
        "--tasks", nargs="+", default=list(TASKS), help=f"task names (default all: {list(TASKS)})"
    )
    ap.add_argument(
        "--episodes", type=int, default=10, help="held-out episodes per task (default 10)"
    )
    ap.add_argument(
        "--tuning-episodes", type=int, default=TUNING_EPISODES,
        help=f"tuning episodes of the PID search (default {TUNING_EPISODES})",
    )  # fmt: skip
    ap.add_argument(
        "--agents", nargs="*", default=[], choices=AGENTS,
        help="also train these under the shield with an observation history; a -residual one "
        "corrects the task's retuned PID, a -scheduled one also sets its gain and lookahead "
        "(default none)",
    )  # fmt: skip
    ap.add_argument(
        "--residual-scale", type=float, default=RESIDUAL_SCALE,
        help="a residual agent's correction bound, as a fraction of the action range's "
        f"half-width (default {RESIDUAL_SCALE})",
    )  # fmt: skip
    ap.add_argument(
        "--seeds", type=int, nargs="+", default=[0, 1, 2], help="agent seeds (default 0 1 2)"
    )
    ap.add_argument(
        "--agent-steps", nargs="+", default=[], metavar="[ALGO=]STEPS",
        help=f"training control steps per seed: for every agent, or (sac=100000) for one "
        f"algorithm of --agents and its residual and scheduled forms; later values win (default "
        f"{AGENT_STEPS:_} for all; PPO trains whole rollouts, rounding a budget up)",
    )  # fmt: skip
    ap.add_argument(
        "--history", type=int, default=HISTORY,
        help=f"observations an agent sees (default {HISTORY})",
    )  # fmt: skip
    ap.add_argument(
        "--jobs", type=int, default=1,
        help="pieces of work run at a time, each in a process of its own: the tasks' rows, "
        "then each (task, agent, seed) run (default 1; the results do not change, the wall "
        "times do)",
    )  # fmt: skip
    ap.add_argument(
        "--reuse", type=Path, metavar="JSON",
        help="an earlier result of this command, run with the same --episodes and "
        "--tuning-episodes: its rows of each task and every agent it recorded are copied "
        "(marked with the command and commit that produced them), not run again; an agent of "
        "--agents it recorded with another budget, other --seeds, another residual scale or "
        "gain span runs again and replaces it. It may be the --json file itself",
    )  # fmt: skip
    ap.add_argument(
        "--scored-only", action="store_true",
        help="train agents only on the tasks whose headroom meets the bar",
    )  # fmt: skip
    ap.add_argument("--json", type=Path, required=True, help="write the results here")
    args = ap.parse_args(argv)
    from shields.ocp import casadi

    record = ResultRecord.start(
        "python -m agents.evaluation.benchmark", argv
    )  # before the tree can change
    try:
        for name in ("episodes", "tuning_episodes", "history", "jobs"):
            if getattr(args, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1")
        budget = parse_agent_steps(args.agent_steps)
        asked = {split_agent(a)[0] for a in args.agents}
        unused = sorted(set(budget) - asked - {""})
        if unused:
            raise ValueError(
                f"--agent-steps gives a budget to {unused}, which --agents does not train "
                f"(--agents {' '.join(args.agents) or '(none)'})"
            )
        check_scale(args.residual_scale, "--residual-scale")
        for name in args.tasks:
            task_kwargs(name)  # every name checked before any work
        if args.json.is_dir():
            raise ValueError(f"--json {args.json} is a folder; give a file name")
        log = RunLog(
            args.json.with_suffix(".runs.jsonl"),
            _settings(args.episodes, args.tuning_episodes),
            record.document({}),
        )
        earlier = None
        if args.reuse is not None:
            earlier = _read_reuse(args.reuse)
            settings = _settings(args.episodes, args.tuning_episodes)
            reusable(earlier, [TaskSetup.of(n) for n in args.tasks], settings)
        casadi()
    except (ValueError, ImportError) as e:
        print(f"{ap.prog}: error: {e}", file=sys.stderr)
        return 2
    doc = run(
        args.tasks, args.episodes, args.tuning_episodes, args.agents, args.seeds,
        budget, args.history, args.residual_scale, args.jobs, earlier, args.scored_only, log,
    )  # fmt: skip
    record.write(args.json, doc)
    log.remove()
    print(render(doc))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
