"""A trained agent from its ``model.zip``, with the algorithm and the action parameterisation
of the run that trained it.

A ``train.py`` run keeps its configuration in ``RUN/config.yaml``, beside ``RUN/model.zip`` and
its checkpoints (``RUN/checkpoints/step_N.zip``) and above the unshielded comparison's
``RUN/unshielded/model.zip``. A model trained with ``action: residual`` outputs corrections of
the tuned PID's action, not pressures, so it must be evaluated through
:class:`agents.training.residual.ResidualPID`, and one trained with ``action: scheduled``
through :class:`agents.training.scheduled.ScheduledPID` (with the run's ``kp_span``): the
commands that take ``--model`` read the run's configuration to know which.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml


def run_config(model_zip: Path) -> dict[str, Any] | None:
    """The configuration of the run ``model_zip`` belongs to, or None if no ``config.yaml``
    is beside it or one folder up."""
    here = Path(model_zip).resolve().parent
    for folder in (here, here.parent):
        if (folder / "config.yaml").is_file():
            return yaml.safe_load((folder / "config.yaml").read_text()) or {}
    return None


@dataclass(frozen=True)
class SavedAgent:
    """A loaded agent: ``policy(obs) -> action`` (deterministic), and ``wrapper``, the action
    parameterisation to evaluate it through (None: the env's own pressure action).

    :param name: ``"PPO (--model, action residual, scale 0.05)"`` and the like.
    :param algo: one of :data:`agents.training.factory.ALGOS`.
    :param action: ``absolute``, ``residual`` or ``scheduled``.
    :param residual_scale: the correction's bound (residual or scheduled; NaN otherwise).
    """

    name: str
    algo: str
    action: str
    residual_scale: float
    policy: Any
    wrapper: Any


def load_agent(model_zip: Path, label: str = "--model") -> SavedAgent:
    """Load ``model_zip`` with its run's algorithm and action parameterisation. A model with no
    run configuration is taken as PPO with the absolute action, and a warning says so."""
    from agents.evaluation.evaluate import sb3_policy
    from agents.training.factory import LABELS, load_model
    from agents.training.residual import DEFAULT_SCALE
    from agents.training.scheduled import action_wrapper

    cfg = run_config(model_zip)
    if cfg is None:
        print(
            f"warning: no config.yaml beside or above {str(model_zip)!r}: taking it as a PPO "
            "model with the absolute action (a model trained with action: residual or "
            "scheduled needs its run folder)",
            file=sys.stderr,
        )
        cfg = {}
    algo, action = cfg.get("algo", "ppo"), cfg.get("action", "absolute")
    if action not in ("absolute", "residual", "scheduled"):
        raise ValueError(f"{model_zip}: its run's config.yaml has an unknown action {action!r}")
    scale = math.nan if action == "absolute" else float(cfg.get("residual_scale", DEFAULT_SCALE))
    from agents.training.scheduled import DEFAULT_KP_SPAN

    wrapper = action_wrapper(action, scale, float(cfg.get("kp_span", DEFAULT_KP_SPAN)))
    model = load_model(
        algo, model_zip, store_executed_action=cfg.get("store_executed_action", False)
    )
    what = f"action {action}" + (f", scale {scale:g}" if action != "absolute" else "")
    return SavedAgent(
        name=f"{LABELS.get(algo, algo.upper())} ({label}, {what})",
        algo=algo,
        action=action,
        residual_scale=scale,
        policy=sb3_policy(model),
        wrapper=wrapper,
    )
