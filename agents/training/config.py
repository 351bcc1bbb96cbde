"""The typed configuration of ``train.py``: defaults, YAML file, command-line flags."""

from __future__ import annotations

import argparse
import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from agents.training.factory import ALGOS, CONSTRAINED, ON_POLICY
from agents.training.keys import ConfigError, check_keys

__all__ = ["ACTIONS", "ConfigError", "TrainConfig", "check_keys", "parse_args", "run_folder"]

#: The agent's action parameterisations (TrainConfig.action).
ACTIONS = ("absolute", "residual", "scheduled")


def env_keys() -> set[str]:
    """The keyword arguments of ``SoftTube-v0`` (``SoftTubeConfig``'s fields)."""
    from soft_tube_gym.envs.config import SoftTubeConfig

    return {f.name for f in dataclasses.fields(SoftTubeConfig) if f.init}


def shield_keys() -> set[str]:
    """The keyword arguments of the shield wrappers that a config may set."""
    import inspect

    from shields import MaterialSafetyShield

    params = set(inspect.signature(MaterialSafetyShield.__init__).parameters)
    return params - {"self", "env", "intervention_penalty"}


@dataclass
class TrainConfig:
    """Everything one ``train.py`` run needs.

    :param algo: ``ppo``, ``sac``, ``td3``, ``ppo-lstm`` (sb3-contrib's RecurrentPPO: an
        LSTM policy, which can carry what it infers of the plant through an episode), or one
        of the constrained-RL baselines, which are PPO on the bare tube with its episode cost
        as a constraint: ``ppo-lag`` (PPO-Lagrangian, one critic), ``ppo-lag-critic`` (with a
        cost critic) and ``ppo-pid-lag`` (with a cost critic and the PID multiplier).
    :param shield: train (and evaluate) with the material-safety shield; unset: on, except for
        the constrained baselines, which train on the bare tube (under the shield the cost
        is 0).
    :param cost_limit: the constrained baselines only: the budget of the episode cost (control
        steps with a violation per episode) that the Lagrange multiplier enforces; unset: 0.
    :param total_steps: training budget in control steps (summed over environments).
    :param seed: seed of the model and of the training environments.
    :param n_envs: batched tubes; ``None`` takes the algorithm's default from hyperparams.yml.
    :param out: output folder.
    :param force: overwrite an existing output folder.
    :param resume: checkpoint (``.zip``) to continue, or a finished run's ``model.zip`` to
        evaluate again; the run's own ``config.yaml`` supplies every other option.
    :param eval_episodes: held-out episodes for the evaluation.
    :param compare_unshielded: also train the same agent without the shield (for the
        violation comparison); only when ``shield`` is on (an unshielded run records false).
    :param store_executed_action: SAC/TD3: store the shield's executed action in the replay
        buffer instead of the policy's raw one.
    :param intervention_penalty: reward penalty per unit of normalised mean intervention.
    :param action: the agent's action: ``absolute`` (the env's pressure action), ``residual``
        (a bounded correction added to the tuned PID's action, agents/training/residual.py)
        or ``scheduled`` (the tuned PID's gain and lookahead set at every step, and the same
        correction, agents/training/scheduled.py); the task, its reward and the shield are
        unchanged.
    :param residual_scale: action residual or scheduled only: the correction's bound as a
        fraction of the action range's half-width (0.05: 0.25 kPa on the default [-2, 8] kPa;
        of 0.2, 0.1 and 0.05, PPO at seed 0 degraded the PID least at 0.05).
    :param kp_span: action scheduled only: the proportional gain ranges over the tuned gain
        divided or multiplied by this (4: ``agents.training.scheduled.DEFAULT_KP_SPAN``, the
        range in which the per-plant best gains of ``agents.evaluation.gain_oracle`` fall).
    :param checkpoint_freq: control steps between checkpoints.
    :param torch_threads: torch intra-op threads (1 is fastest for these small networks).
    :param progress: show a progress bar.
    :param hyperparams: overrides of the algorithm's defaults from hyperparams.yml.
    :param env: keyword arguments of ``SoftTube-v0`` (``material``, ``material_params``,
        ``geometry``, ``damping_pa_s``, ``randomize``, ...; see the docstring of
        ``soft_tube_gym.envs.soft_tube.SoftTubeEnv``).
    :param shield_kwargs: keyword arguments of the shield wrappers (``alpha1``, ``alpha2``,
        ``w_safe_j_m3``, ``form``, ``modulus_uncertainty``, ...).
    """

    algo: str = "ppo"
    shield: bool | None = None
    cost_limit: float | None = None
    total_steps: int = 300_000
    seed: int = 0
    n_envs: int | None = None
    out: Path = Path("results/main")
    force: bool = False
    resume: Path | None = None
    eval_episodes: int = 20
    compare_unshielded: bool = True
    store_executed_action: bool = False
    intervention_penalty: float = 0.0
    action: str = "absolute"
    residual_scale: float = 0.05
    kp_span: float = 4.0
    checkpoint_freq: int = 50_000
    torch_threads: int = 1
    progress: bool = True
    hyperparams: dict[str, Any] = field(default_factory=dict)
    env: dict[str, Any] = field(default_factory=dict)
    shield_kwargs: dict[str, Any] = field(default_factory=dict)

    def validate(self) -> TrainConfig:
        if self.algo not in ALGOS:
            raise ConfigError(f"algo must be one of {list(ALGOS)}, got {self.algo!r}")
        for name in ("total_steps", "eval_episodes", "checkpoint_freq", "torch_threads"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ConfigError(f"{name} must be a positive integer, got {v!r}")
        if self.n_envs is not None and (not isinstance(self.n_envs, int) or self.n_envs < 1):
            raise ConfigError(f"n_envs must be a positive integer, got {self.n_envs!r}")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            raise ConfigError(f"seed must be an integer, got {self.seed!r}")
        given = self.hyperparams.get("n_envs") if isinstance(self.hyperparams, dict) else None
        if self.n_envs is not None and given is not None and given != self.n_envs:
            raise ConfigError(
                f"n_envs={self.n_envs!r} and hyperparams.n_envs={given!r} disagree: give one"
            )
        if self.store_executed_action and self.algo in ON_POLICY:
            raise ConfigError(f"store_executed_action applies to sac and td3 only, not {self.algo}")
        lagrangian = self.algo in CONSTRAINED
        if self.shield is None:
            self.shield = not lagrangian
        if not isinstance(self.shield, bool):
            raise ConfigError(f"shield must be true or false, got {self.shield!r}")
        if lagrangian and self.shield:
            raise ConfigError(
                f"{self.algo} constrains the bare tube's cost (info['cost']), which the shield "
                "keeps at 0: it trains without the shield (drop --shield / shield: true)"
            )
        if lagrangian and self.intervention_penalty:
            raise ConfigError(
                f"intervention_penalty penalises the shield's intervention; {self.algo} trains "
                "without the shield, so there is none (its constraint is cost_limit)"
            )
        if not self.shield:
            self.compare_unshielded = False  # the run is the unshielded agent: nothing to pair
        if self.cost_limit is not None and not lagrangian:
            raise ConfigError(
                f"cost_limit applies to {', '.join(CONSTRAINED)} only, not {self.algo} "
                f"(got {self.cost_limit!r})"
            )
        if lagrangian:
            limit = 0.0 if self.cost_limit is None else self.cost_limit
            ok = isinstance(limit, int | float) and not isinstance(limit, bool)
            if not ok or not math.isfinite(limit) or limit < 0:
                raise ConfigError(f"cost_limit must be a finite number >= 0, got {limit!r}")
            self.cost_limit = float(limit)
        if not isinstance(self.intervention_penalty, int | float) or self.intervention_penalty < 0:
            raise ConfigError(
                f"intervention_penalty must be a number >= 0, got {self.intervention_penalty!r}"
            )
        if self.action not in ACTIONS:
            raise ConfigError(f"action must be one of {list(ACTIONS)}, got {self.action!r}")
        from agents.training.residual import check_scale

        try:
            self.residual_scale = check_scale(self.residual_scale)
        except ValueError as e:
            raise ConfigError(str(e)) from None
        default_scale = next(
            f.default for f in dataclasses.fields(self) if f.name == "residual_scale"
        )
        if self.action != "absolute" and self.store_executed_action:
            raise ConfigError(
                "store_executed_action stores the pressure the shield applied, on the env's "
                f"action scale; with action: {self.action} the agent's actions act through the "
                "PID's, so the two do not combine: drop one of them"
            )
        if self.action == "absolute" and self.residual_scale != default_scale:
            raise ConfigError(
                "residual_scale applies to action: residual or scheduled only (action is "
                f"{self.action!r})"
            )
        from agents.training.scheduled import DEFAULT_KP_SPAN, check_kp_span

        try:
            self.kp_span = check_kp_span(self.kp_span)
        except ValueError as e:
            raise ConfigError(str(e)) from None
        if self.action != "scheduled" and self.kp_span != DEFAULT_KP_SPAN:
            raise ConfigError(
                f"kp_span applies to action: scheduled only (action is {self.action!r})"
            )
        for name in ("hyperparams", "env", "shield_kwargs"):
            if not isinstance(getattr(self, name), dict):
                raise ConfigError(f"{name} must be a mapping, got {getattr(self, name)!r}")
        check_keys("env", self.env, env_keys())
        check_keys(
            "shield_kwargs",
            self.shield_kwargs,
            shield_keys(),
            {"intervention_penalty": "is set as the config's top-level intervention_penalty"},
        )
        self.out = Path(self.out)
        if self.resume is not None:
            self.resume = Path(self.resume)
        return self

    def to_yaml_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["out"] = str(self.out)
        d["resume"] = None if self.resume is None else str(self.resume)
        return d


def load_yaml(path: Path) -> dict[str, Any]:
    """Read a config file with the safe loader; unknown keys are an error."""
    if not path.is_file():
        raise ConfigError(f"config file {str(path)!r} does not exist")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        msg = f"config file {str(path)!r} is not valid YAML{where}: {problem}"
        raise ConfigError(msg) from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(
            f"config file {str(path)!r} must hold a mapping, got {type(data).__name__}"
        )
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    try:
        check_keys(f"config file {str(path)!r}", data, known)
    except ConfigError as e:
        raise ConfigError(f"{e} (--help describes them)") from None
    return data


#: Options a resumed run may set for itself; every other one is the original run's.
RESUME_OVERRIDES = frozenset(
    {"out", "resume", "total_steps", "progress", "force", "eval_episodes", "torch_threads",
     "checkpoint_freq"}
)  # fmt: skip


def run_folder(checkpoint: Path) -> Path:
    """The run a checkpoint belongs to: ``RUN/checkpoints/step_N.zip`` or, for the unshielded
    comparison, ``RUN/unshielded/checkpoints/step_N.zip``; or a finished run's ``RUN/model.zip``
    (resumed to evaluate it)."""
    if checkpoint.name == "model.zip":
        return checkpoint.resolve().parent
    run = checkpoint.resolve().parent.parent
    if run.name == "unshielded" and (run.parent / "config.yaml").is_file():
        return run.parent
    return run


def resumed_values(checkpoint: Path, given: dict[str, Any]) -> dict[str, Any]:
    """The configuration of a resumed run: the original run's ``config.yaml`` (every option),
    with only :data:`RESUME_OVERRIDES` taken from ``given``; a conflicting option is refused."""
    if not checkpoint.is_file():
        raise ConfigError(f"checkpoint {str(checkpoint)!r} does not exist")
    original_file = run_folder(checkpoint) / "config.yaml"
    if not original_file.is_file():
        raise ConfigError(
            f"could not train from checkpoint {str(checkpoint)!r}: its run folder has no "
            f"config.yaml ({str(original_file)!r}), so the original configuration is unknown"
        )
    original = load_yaml(original_file)
    conflicts = sorted(
        k for k, v in given.items() if k not in RESUME_OVERRIDES and original.get(k) != v
    )
    if conflicts:
        detail = ", ".join(f"{k}={given[k]!r} (original {original.get(k)!r})" for k in conflicts)
        raise ConfigError(
            f"--resume continues a run with its own configuration ({str(original_file)!r}); "
            f"these options differ: {detail}. Drop them, or start a new run"
        )
    values = {k: v for k, v in original.items() if k not in ("resume", "force")}
    values.update({k: v for k, v in given.items() if k in RESUME_OVERRIDES})
    return values


def _meanings() -> dict[str, str]:
    """Each :class:`TrainConfig` field's ``:param:`` text, on one line."""
    import re

    doc = TrainConfig.__doc__ or ""
    return {
        m.group(1): " ".join(m.group(2).replace("``", "").split())
        for m in re.finditer(r":param (\w+): (.*?)(?=\n\s*:param|\Z)", doc, re.S)
    }


def _default(f: dataclasses.Field) -> Any:
    return f.default if f.default is not dataclasses.MISSING else f.default_factory()


def _default_text(f: dataclasses.Field, meaning: str) -> str:
    """`` (default: X)``, or nothing where the meaning says what unset means."""
    value = _default(f)
    return "" if value is None and "unset:" in meaning else f" (default: {value!s})"


def config_reference() -> str:
    """Every key of a ``train.py`` config file, with its default and meaning (for ``--help``)."""
    import textwrap

    meaning = _meanings()
    lines = ["config file keys (YAML; flags override the file):"]
    for f in dataclasses.fields(TrainConfig):
        text = f"{f.name}{_default_text(f, meaning.get(f.name, ''))}: {meaning.get(f.name, '')}"
        lines += textwrap.wrap(text, 96, initial_indent="  ", subsequent_indent="      ")
    lines += [
        "",
        "example:",
        "  algo: sac",
        "  total_steps: 50000",
        "  hyperparams: {learning_rate: 3.0e-4}",
        "  env: {material: gent, material_params: {jm: 5.0}}",
        "  shield_kwargs: {alpha1: 1000.0, alpha2: 1000.0}",
    ]
    return "\n".join(lines)


#: The flag type of each scalar :class:`TrainConfig` annotation; mappings are set in the file.
_FLAG_TYPES: dict[str, type] = {
    "str": str,
    "int": int,
    "int | None": int,
    "float | None": float,
    "float": float,
    "Path": Path,
    "Path | None": Path,
}


def add_config_flags(ap: argparse.ArgumentParser) -> None:
    """One flag per scalar :class:`TrainConfig` field (``--total-steps``; booleans as
    ``--shield`` / ``--no-shield``), each with its meaning and default from the dataclass, so
    a new field needs only its line and its ``:param:``. Mapping fields (``hyperparams``,
    ``env``, ``shield_kwargs``) are set in the config file."""
    meaning = _meanings()
    for f in dataclasses.fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        text = f"{meaning[f.name]}{_default_text(f, meaning[f.name])}".replace("%", "%%")
        if f.type in ("bool", "bool | None"):
            ap.add_argument(flag, action=argparse.BooleanOptionalAction, default=None, help=text)
        elif f.type in _FLAG_TYPES:
            choices = {"algo": ALGOS, "action": ACTIONS}.get(f.name)
            ap.add_argument(flag, type=_FLAG_TYPES[f.type], choices=choices, help=text)
        elif not f.type.startswith("dict"):
            raise TypeError(f"TrainConfig.{f.name}: no flag for the type {f.type!r}")


def parse_args(argv: list[str] | None = None, prog: str = "train.py") -> TrainConfig:
    """Defaults, then ``--config FILE``, then flags (flags win); ``prog`` names the command in
    ``--help`` and errors."""
    ap = argparse.ArgumentParser(
        allow_abbrev=False,
        prog=prog,
        description="Train and evaluate an agent on SoftTube-v0.",
        epilog=config_reference(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--config", type=Path, help="YAML config file (its keys: below)")
    add_config_flags(ap)
    args = ap.parse_args(argv)
    values: dict[str, Any] = {}
    if args.config is not None:
        values.update(load_yaml(args.config))
    for k, v in vars(args).items():
        if k != "config" and v is not None:
            values[k] = v
    if values.get("resume") is not None:
        values = resumed_values(Path(values["resume"]), values)
    try:
        cfg = TrainConfig(**values)
    except TypeError as e:
        raise ConfigError(str(e)) from None
    return cfg.validate()
