"""Train and evaluate an agent on SoftTube-v0 under the material-safety shield.

    python train.py [--config FILE] [--algo ALGO] [--no-shield] [--total-steps N]
                    [--seed S] [--n-envs N] [--out DIR] [--force] [--resume CKPT] ...

The same run is ``soft-tube-train ...`` once the package is installed, and
``python -m agents.training.run ...``; the top-level ``train.py`` of a checkout only calls
:func:`main`.

Reads top to bottom: configuration, output folder, environments, model, training (progress
bar, TensorBoard, checkpoints), the same agent trained without the shield for comparison,
evaluation on the held-out targets with the baselines, then results and plots. Writes into
``--out``: ``model.zip``, ``config.yaml``, ``metrics.json``, ``history.json``,
``learning.png``, ``violations.png``, ``eval_episode.png``, ``tb/`` and ``checkpoints/``
(a run resumed into its own folder writes ``config.resumed.yaml`` and keeps the original
``config.yaml``; one resumed into a new folder writes a full ``config.yaml`` there). Ctrl-C or
SIGTERM in any phase stops with a checkpoint and prints the command that continues.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from agents.controllers.baselines import MaxPressurePolicy, StaticInverse
from agents.controllers.tune_pid import tuned_pid
from agents.evaluation import plots
from agents.evaluation.evaluate import SETTLE_S, evaluate, sb3_policy
from agents.training.callbacks import SafetyMonitor, TrainingHistory
from agents.training.checkpoint import (
    STOP_SIGNALS,
    Checkpointer,
    Interrupted,
    check_checkpoint,
    missing_finished_files,
    restore_state,
)
from agents.training.config import ConfigError, TrainConfig, parse_args
from agents.training.factory import (
    CONSTRAINED,
    LABELS,
    check_hyperparams,
    load_hyperparams,
    load_model,
    make_model,
    make_vec_env,
)
from agents.training.folder_rules import inspect as inspect_folder
from agents.training.folder_rules import is_comparison, overwrite_plan, resume_problem
from agents.training.lagrangian import RECENT_EPISODES, ConstrainedPPO
from agents.training.progress import TrainingProgress, planned_steps
from agents.training.scheduled import action_wrapper
from soft_tube_gym.cli import output_folder_problem
from soft_tube_gym.envs.config import SoftTubeConfig

#: What the evaluation measures of each cost_key, per episode (None: it cannot).
_EVAL_COST = {
    "cost": lambda m: m.mean_episode_cost,
    "unsafe_physics_steps": lambda m: m.unsafe_physics_steps / m.episodes,
}


def constraint_metrics(model: ConstrainedPPO, history: TrainingHistory, m: Any) -> dict[str, Any]:
    """What a constrained run adds to its metrics: the limit, the final multiplier, the mean
    cost (in ``info[cost_key]`` summed per episode, the constrained quantity) of the last
    training episodes and how many, and the same cost in the evaluation ``m`` where it
    measures it."""
    recent = getattr(model, "recent_episode_costs", None)
    if recent is None and model.cost_key == "cost":  # a model saved before it kept them
        recent = history.episode_costs[-RECENT_EPISODES:]
    evaluated = _EVAL_COST.get(model.cost_key)
    return {
        "cost_limit": model.cost_limit,
        "cost_key": model.cost_key,
        "final_multiplier": model.lagrange_multiplier,
        "train_last_episode_cost_mean": float(np.mean(recent)) if recent else None,
        "train_last_episodes": len(recent or []),
        "eval_constrained_cost_mean": None if evaluated is None else float(evaluated(m)),
    }


def hyperparams(cfg: TrainConfig) -> dict[str, Any]:
    """The algorithm's defaults with the config's overrides (checked: unknown keys refused)."""
    hp = load_hyperparams(cfg.algo)
    hp.update(cfg.hyperparams)
    check_hyperparams(cfg.algo, hp)
    return hp


def model_kwargs(cfg: TrainConfig, hp: dict[str, Any]) -> dict[str, Any]:
    """The constructor arguments of the model: ``hp``, and a constrained algorithm's
    ``cost_limit``."""
    extra = {"cost_limit": cfg.cost_limit} if cfg.algo in CONSTRAINED else {}
    return {**{k: v for k, v in hp.items() if k != "n_envs"}, **extra}


#: The copy of ``env.material_file`` a run keeps (``OUT/material.yml``).
MATERIAL_COPY = "material.yml"


def _material_changed(cfg: TrainConfig, run_dir: Path) -> str | None:
    """Why a resumed run cannot continue on its ``material_file`` (changed since the run
    started, or gone), or None."""
    material_file = cfg.env.get("material_file")
    kept = run_dir / MATERIAL_COPY
    if material_file is None or not kept.is_file():
        return None
    path = Path(material_file)
    if not path.is_file():
        return (
            f"the run's material_file {material_file!r} is gone; the run kept a copy from "
            f"its start: copy {kept} back to {material_file!r} to continue"
        )
    if path.read_bytes() != kept.read_bytes():
        return (
            f"the run's material_file {material_file!r} has changed since the run started; "
            f"copy the run's own copy {kept} back to continue, or start a new run"
        )
    return None


def residual_scale(cfg: TrainConfig) -> float | None:
    """The bound of the agent's correction of the tuned PID, or None for an absolute action."""
    return None if cfg.action == "absolute" else cfg.residual_scale


def policy_wrapper(cfg: TrainConfig) -> Any:
    """The agent's action parameterisation for a single env (None: the env's own action)."""
    return action_wrapper(cfg.action, cfg.residual_scale, cfg.kp_span)


def label_of(cfg: TrainConfig, shield: bool) -> str:
    """The name of a trained agent in the results (``PPO shielded``)."""
    return f"{LABELS[cfg.algo]} {'shielded' if shield else 'unshielded'}"


def train_one(cfg: TrainConfig, shield: bool, out: Path) -> tuple[Any, TrainingHistory, float]:
    """Train one agent (shielded or not) into ``out``; returns model, history, wall time."""
    hp = hyperparams(cfg)
    n_envs = cfg.n_envs or int(hp.get("n_envs", 1))
    env = make_vec_env(
        n_envs,
        shield,
        cfg.env,
        {**cfg.shield_kwargs, "intervention_penalty": cfg.intervention_penalty} if shield else None,
        residual_scale(cfg),
        scheduled=cfg.action == "scheduled",
        kp_span=cfg.kp_span,
    )
    env.seed(cfg.seed)
    env_cfg = SoftTubeConfig(**cfg.env)
    monitor = SafetyMonitor(substeps=env_cfg.substeps)
    if cfg.resume is not None and shield == cfg.shield:
        model = load_model(
            cfg.algo,
            cfg.resume,
            env,
            store_executed_action=cfg.store_executed_action,
            pressure_range=env_cfg.pressure_range_pa,
        )
        hist_file = cfg.resume.with_suffix(".history.json")
        if hist_file.is_file():
            monitor.history = TrainingHistory(**json.loads(hist_file.read_text()))
        buffer = cfg.resume.with_suffix(".buffer.pkl")
        if buffer.is_file() and hasattr(model, "load_replay_buffer"):
            model.load_replay_buffer(buffer)
        restore_state(model, cfg.resume, monitor)
        model.tensorboard_log = str(out / "tb")  # SB3 does not keep it in the saved model
        reset = False
    else:
        model = make_model(
            cfg.algo,
            env,
            cfg.seed,
            model_kwargs(cfg, hp),
            tensorboard_log=str(out / "tb"),
            store_executed_action=cfg.store_executed_action,
            pressure_range=env_cfg.pressure_range_pa,
        )
        reset = True
    remaining = cfg.total_steps - model.num_timesteps
    label = label_of(cfg, shield)
    if remaining <= 0:
        print(
            f"[train] {label}: the checkpoint is at {model.num_timesteps:,} steps, at or beyond "
            f"total_steps {cfg.total_steps:,}: nothing more to train"
        )
    else:
        planned, why = planned_steps(model, remaining)
        if why:  # PPO trains whole rollouts
            print(f"[train] {label}: {why}: {planned:,} steps")
    checkpointer = Checkpointer(out / "checkpoints", cfg.checkpoint_freq, monitor)
    parts: list[BaseCallback] = [monitor, checkpointer]
    if cfg.progress:
        parts.append(TrainingProgress(remaining, label))
    callbacks = CallbackList(parts)
    t0 = time.perf_counter()
    if remaining > 0:
        try:
            model.learn(
                remaining,
                callback=callbacks,
                progress_bar=False,
                reset_num_timesteps=reset,
                tb_log_name="shielded" if shield else "unshielded",
            )
        except KeyboardInterrupt:
            raise Interrupted(checkpointer.save_interrupted(model)) from None
    wall = time.perf_counter() - t0
    model.save(out / "model.zip")
    (out / "history.json").write_text(json.dumps(monitor.history.as_dict()))
    (out / "train_wall.json").write_text(json.dumps({"wall_s": wall}))
    env.close()
    return model, monitor.history, wall


def load_finished(algo: str, folder: Path) -> tuple[Any, TrainingHistory, float]:
    """A finished phase's model, history and wall time (s), as :func:`train_one` wrote them."""
    model = load_model(algo, folder / "model.zip")
    history = TrainingHistory(**json.loads((folder / "history.json").read_text()))
    wall = float(json.loads((folder / "train_wall.json").read_text())["wall_s"])
    return model, history, wall


def _latest_checkpoint(folder: Path) -> Path | None:
    ckpts = sorted(folder.glob("step_*.zip"), key=lambda p: int(p.stem.split("_")[1]))
    return ckpts[-1] if ckpts else None


def _trained_steps(algo: str, model_zip: Path) -> int | None:
    """The steps a saved model was trained for (``None`` if it cannot be read)."""
    try:
        return int(load_model(algo, model_zip).num_timesteps)
    except Exception:  # noqa: BLE001  (a damaged final model: treat as unknown)
        return None


def _stop(signum: int, frame: Any) -> None:
    """SIGINT / SIGTERM: stop training with a checkpoint (``KeyboardInterrupt``); the signals
    that follow are ignored, so a second Ctrl-C cannot cut the checkpoint or the message."""
    for sig in STOP_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)
    raise KeyboardInterrupt


def program() -> str:
    """The command the user ran: ``soft-tube-train``, ``python -m agents.training.run`` or (from a
    checkout, and by default) ``python train.py``; errors and hints start with it."""
    launched = Path(sys.argv[0] if sys.argv else "")
    if launched.name == "soft-tube-train":
        return "soft-tube-train"
    if launched.name == "run.py" and launched.parent.name == "agents":
        return "python -m agents.training.run"
    return "python train.py"


def _prog() -> str:
    """The program's name in messages (``train.py: error: ...``), as argparse writes it."""
    return program().removeprefix("python ").removeprefix("-m ")


def _command() -> str:
    """How to run the command again, as the user ran it (through ``scripts/venv-run`` or not)."""
    venv_run = os.environ.get("SOFT_TUBE_VENV_RUN")
    return f"bash scripts/venv-run {program()}" if venv_run else program()


def preflight(cfg: TrainConfig) -> None:
    """Build, once, everything the run will need, so that a bad value costs one line and
    nothing written: the environment and the shield, the evaluation baselines (the static
    inverse must have an equilibrium branch for the material), the hyperparameters (unknown
    keys refused by name) and the model itself. Raises ``ValueError`` (or ``TypeError``)."""
    from shields import MaterialSafetyShield
    from soft_tube_gym.envs.soft_tube import SoftTubeEnv

    MaterialSafetyShield(SoftTubeEnv(**cfg.env), **cfg.shield_kwargs)
    env_cfg = SoftTubeConfig(**cfg.env)
    inverse = StaticInverse.build(env_cfg.params)
    tuned_pid(env_cfg, inverse)
    hp = hyperparams(cfg)
    kwargs = {**cfg.shield_kwargs, "intervention_penalty": cfg.intervention_penalty}
    env = make_vec_env(1, cfg.shield, cfg.env, kwargs if cfg.shield else None, residual_scale(cfg),
                       scheduled=cfg.action == "scheduled", kp_span=cfg.kp_span)  # fmt: skip
    try:
        model = make_model(
            cfg.algo,
            env,
            cfg.seed,
            model_kwargs(cfg, hp),
            store_executed_action=cfg.store_executed_action,
            pressure_range=env_cfg.pressure_range_pa,
        )
    except (AssertionError, ValueError, TypeError, KeyError) as e:  # SB3's own checks
        first = (str(e).strip().splitlines() or [""])[0]
        raise ConfigError(
            f"hyperparams: {cfg.algo} cannot be built with {cfg.hyperparams}: "
            f"{type(e).__name__}: {first}"
        ) from None
    else:
        if isinstance(model, ConstrainedPPO):  # its cost must be in the env's info: one step
            venv = model.get_env()
            venv.reset()
            try:
                venv.step(np.zeros((1, *venv.action_space.shape), venv.action_space.dtype))
            except KeyError as e:
                raise ConfigError(f"hyperparams.cost_key: {e.args[0]}") from None
    finally:
        env.close()


def evaluate_all(
    cfg: TrainConfig,
    label: str,
    model: Any,
    other: Any,
    runs: dict[str, TrainingHistory],
    walls: dict[str, float],
) -> tuple[dict[str, Any], Any]:
    """Evaluate the trained agent (and its unshielded twin ``other``, if any) and the baselines
    on the held-out targets; returns the metrics by policy and the agent's first episode."""
    print(f"[eval] {cfg.eval_episodes} held-out episodes")
    kw = {"episodes": cfg.eval_episodes, "env_kwargs": cfg.env, "shield_kwargs": cfg.shield_kwargs}
    metrics: dict[str, Any] = {}

    def with_training(name: str, m: Any) -> dict[str, Any]:
        h = runs[name]
        return {
            **m.as_dict(),
            "train_wall_s": walls[name],
            "train_violation_steps": h.violation_steps,
            "train_unsafe_physics_steps": h.unsafe_physics_steps,
        }

    own = {"policy_wrapper": policy_wrapper(cfg)}  # the agent's action parameterisation
    agent = sb3_policy(model)  # reset at every episode (a recurrent model's memory)
    m, trace = evaluate(agent, shield=cfg.shield, reset_policy=agent.reset, **kw, **own)
    metrics[label] = with_training(label, m)
    if isinstance(model, ConstrainedPPO):  # was the constraint met while training?
        metrics[label].update(constraint_metrics(model, runs[label], m))
    if other is not None:
        ol = label_of(cfg, False)
        bare = sb3_policy(other)
        metrics[ol] = with_training(
            ol, evaluate(bare, shield=False, reset_policy=bare.reset, **kw, **own)[0]
        )
    pid = tuned_pid(SoftTubeConfig(**cfg.env))
    metrics["PID + feedforward, shielded"] = evaluate(pid, True, reset_policy=pid.reset, **kw)[
        0
    ].as_dict()
    metrics["max pressure, shielded"] = evaluate(MaxPressurePolicy(), True, **kw)[0].as_dict()
    return metrics, trace


#: The columns of the table a run prints (and the README shows).
SUMMARY_COLUMNS = (
    "policy", "RMSE", "reach.RMSE", "steady", "TV kPa/s", "unsafe eval", "unsafe train",
    "interv.",
)  # fmt: skip


def summary_rows(metrics: dict[str, Any]) -> list[tuple[str, ...]]:
    """The printed table's cells, one row per policy of ``metrics.json``: tracking and
    reachable RMSE, steady-state error, the pressure's total variation (kPa/s), unsafe physics
    steps in evaluation and in training (``-`` for a policy that was not trained) and the
    intervention rate."""
    rows = []
    for name, r in metrics.items():
        ss, train = r["steady_state_error"], r.get("train_unsafe_physics_steps")
        rows.append((
            name, f"{r['tracking_rmse']:.4f}", f"{r['reachable_rmse']:.4f}",
            "-" if ss is None else f"{ss:.4f}", f"{r['pressure_tv_pa_s'] / 1e3:.1f}",
            f"{r['unsafe_physics_steps']:d}", "-" if train is None else f"{train:d}",
            f"{r['intervention_rate']:.3f}",
        ))  # fmt: skip
    return rows


def main(argv: list[str] | None = None) -> int:
    """Train and evaluate as the config says; Ctrl-C or SIGTERM at any phase stops it with a
    checkpoint (exit 130)."""
    if threading.current_thread() is not threading.main_thread():
        return run(argv)
    previous = {sig: signal.signal(sig, _stop) for sig in STOP_SIGNALS}
    try:
        return run(argv)
    except KeyboardInterrupt:  # outside training and evaluation (set-up, plots)
        print(f"{_prog()}: interrupted (outside training and evaluation)", file=sys.stderr)
        return 130
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def run(argv: list[str] | None = None) -> int:
    # 1. configuration -------------------------------------------------------------------------
    try:
        cfg = parse_args(argv, prog=_prog())
        problem = output_folder_problem(cfg.out)
        if problem is not None:
            raise ConfigError(f"--out: {problem}")
        preflight(cfg)  # everything the run needs is built before anything is written
    except (ConfigError, ValueError, TypeError) as e:
        print(f"{_prog()}: error: {e}", file=sys.stderr)
        return 2
    torch.set_num_threads(cfg.torch_threads)

    # 2. output folder: never overwrite silently (rules: agents.training.folder_rules) -------
    out = cfg.out
    state = inspect_folder(out, cfg.resume, lambda z: _trained_steps(cfg.algo, z))
    run_dir, finished = state.run_dir, state.finished
    problem = resume_problem(state, cfg.total_steps, cfg.force)
    if problem is not None:
        print(f"{_prog()}: error: {problem}", file=sys.stderr)
        return 2
    if cfg.resume is not None:
        try:  # a corrupt, incomplete or incompatible checkpoint is refused before anything
            check_checkpoint(cfg.resume)  # is written
            load_model(cfg.algo, cfg.resume, store_executed_action=cfg.store_executed_action)
        except Exception as e:  # noqa: BLE001  (SB3 raises many kinds for a bad zip)
            print(
                f"{_prog()}: error: could not train from checkpoint {str(cfg.resume)!r}: "
                f"{type(e).__name__}: {e}",
                file=sys.stderr,
            )
            return 2
    if cfg.resume is not None and run_dir is not None:
        changed = _material_changed(cfg, run_dir)
        if changed:
            print(f"{_prog()}: error: {changed}", file=sys.stderr)
            return 2
    problem, clear = overwrite_plan(state, cfg.force)
    if problem is not None:
        print(f"{_prog()}: error: {problem}", file=sys.stderr)
        return 2
    if clear:
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    # a new folder gets the full config.yaml (so that its own checkpoints resume); the run's own
    # folder keeps the original and adds config.resumed.yaml
    config_name = "config.resumed.yaml" if (out / "config.yaml").is_file() else "config.yaml"
    (out / config_name).write_text(yaml.safe_dump(cfg.to_yaml_dict(), sort_keys=False))
    material_file = cfg.env.get("material_file")
    if material_file is not None and not (out / MATERIAL_COPY).is_file():
        # the material the run trains on, kept with it: a resume refuses a changed file
        shutil.copyfile(material_file, out / MATERIAL_COPY)

    # 3. train the agent, and the same agent without the shield for comparison --------------
    # (a checkpoint under OUT/unshielded/ resumes the comparison: the main run is complete)
    label = label_of(cfg, cfg.shield)
    comparison = cfg.shield and cfg.compare_unshielded
    # (a comparison checkpoint resumes only into its own run folder, checked above)
    resume_comparison = comparison and cfg.resume is not None and is_comparison(cfg.resume)
    try:
        if resume_comparison or finished:
            print(f"[train] {label}: complete in {out}, kept")
            model, history, wall = load_finished(cfg.algo, out)
            if finished and cfg.total_steps > model.num_timesteps:
                print(
                    f"[train] note: --total-steps {cfg.total_steps:,} is not trained: resuming "
                    f"a finished run's model.zip evaluates it again ({model.num_timesteps:,} "
                    "steps). To train further, resume one of its checkpoints "
                    f"({out / 'checkpoints'}, one every --checkpoint-freq steps)"
                )
        else:
            print(f"[train] {label}: {cfg.total_steps} steps, seed {cfg.seed} -> {out}")
            model, history, wall = train_one(cfg, cfg.shield, out)
        runs = {label: history}
        walls = {label: wall}
        other = None
        if comparison:
            olabel = label_of(cfg, False)
            folder = out / "unshielded"
            if finished and not missing_finished_files(folder):
                print(f"[train] {olabel} (comparison): complete in {folder}, kept")
                other, runs[olabel], walls[olabel] = load_finished(cfg.algo, folder)
            else:
                resume = cfg.resume if resume_comparison else None
                if finished:  # the comparison was interrupted: continue its last checkpoint
                    resume = _latest_checkpoint(folder / "checkpoints")
                print(f"[train] {olabel} (comparison): {cfg.total_steps} steps")
                sub = TrainConfig(**{**cfg.__dict__, "resume": resume, "shield": False})
                other, runs[olabel], walls[olabel] = train_one(sub.validate(), False, folder)
    except Interrupted as e:
        phase = "the unshielded comparison" if is_comparison(e.checkpoint) else label
        print(
            f"{_prog()}: interrupted {phase}; saved {e.checkpoint}. Continue with: "
            f"{_command()} --out {out} --resume {e.checkpoint} (the run's own config.yaml "
            "supplies every other option)",
            file=sys.stderr,
        )
        return 130
    except (ValueError, KeyError, OSError, RuntimeError) as e:
        print(
            f"{_prog()}: error: could not train from {cfg.resume or 'scratch'}: {e}",
            file=sys.stderr,
        )
        return 2

    # 4. evaluate on the held-out targets, with the baselines ---------------------------------
    try:
        metrics, trace = evaluate_all(cfg, label, model, other, runs, walls)
    except KeyboardInterrupt:
        print(
            f"{_prog()}: interrupted the evaluation; the trained model(s) are saved in {out}. "
            f"Evaluate them with: {_command()} --out {out} --resume {out / 'model.zip'}",
            file=sys.stderr,
        )
        return 130

    # 5. results and plots -----------------------------------------------------------------
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    plots.plot_learning(out / "learning.png", runs)
    plots.plot_violations(out / "violations.png", runs)
    title = label + (f" (action {cfg.action})" if cfg.action != "absolute" else "")
    plots.plot_episode(out / "eval_episode.png", trace, f"{title}: held-out episode 0")
    if any(r["steady_state_error"] is None for r in metrics.values()):
        print(
            f"[eval] steady-state error undefined ('-', null in metrics.json): no target was "
            f"held {SETTLE_S:g} s (SETTLE_S) in the evaluation episodes"
        )
    if cfg.action != "absolute":
        what = (
            "a correction" if cfg.action == "residual" else "the gain, lookahead and a correction"
        )
        print(f"{label}: action {cfg.action} ({what} of the tuned PID's, scale "
              f"{cfg.residual_scale:g})")  # fmt: skip
    widths = (32, 7, 10, 7, 8, 11, 12, 7)
    print(" ".join(h.rjust(w) if i else h.ljust(w) for i, (h, w) in
                   enumerate(zip(SUMMARY_COLUMNS, widths, strict=True))))  # fmt: skip
    for row in summary_rows(metrics):
        print(" ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in
                       enumerate(zip(row, widths, strict=True))))  # fmt: skip
    if "cost_limit" in metrics[label]:
        print(
            constraint_verdict(label, metrics[label], SoftTubeConfig(**cfg.env).max_episode_steps)
        )
    print(f"[done] results in {out}")
    return 0


def constraint_verdict(label: str, lag: dict[str, Any], episode_steps: int) -> str:
    """The constrained run's last line: its training cost against the limit, the multiplier,
    the evaluation's cost and, if evaluation episodes ended early, their mean length."""
    key = lag.get("cost_key", "cost")
    what = "episode cost" if key == "cost" else f"episode cost (info[{key!r}] summed)"
    last, n = lag["train_last_episode_cost_mean"], lag.get("train_last_episodes")
    if last is None:
        verdict = "no training episode ended"
    else:
        met = "met" if last <= lag["cost_limit"] else "NOT met"
        episodes = f"last {n} training episodes" if n else "last training episodes"
        verdict = f"mean {what} of the {episodes} {last:.2f} against the limit "
        verdict += f"{lag['cost_limit']:g} ({met})"
    line = f"{label}: {verdict}; multiplier {lag['final_multiplier']:.3f}"
    evaluated = lag.get("eval_constrained_cost_mean", lag.get("mean_episode_cost"))
    if evaluated is not None:
        line += f"; in evaluation {evaluated:.2f}"
    length = lag["control_steps"] / lag["episodes"]
    if length < episode_steps:
        line += (
            f" (evaluation episodes ended early: {length:.0f} of {episode_steps} control "
            "steps on average, a terminated episode's cost stops counting)"
        )
    return line


def cli() -> None:
    """The ``soft-tube-train`` and ``python train.py`` command: :func:`main`, then exit."""
    code = main()
    for sig in STOP_SIGNALS:  # a late Ctrl-C must not print a traceback at exit
        signal.signal(sig, signal.SIG_IGN)
    sys.exit(code)


if __name__ == "__main__":
    cli()
