"""Scheduled actions: the agent sets the tuned PID's gain and lookahead, and corrects its output.

The residual action (:mod:`agents.training.residual`) lets an agent move the tuned PID's
pressure by a bounded amount. On a task whose plant is drawn per episode, the PID's best
gains differ from plant to plant by more than that bound allows: picking each held-out
episode's proportional gain and lookahead from a small grid closes most of the gap between
the retuned PID and the privileged NMPC on ``SoftTubeTracking-v0``, with gains from the tuned
one to four times it (``python -m agents.evaluation.gain_oracle``, its table in
``docs/agents.md``). A lightly damped tube wants a low gain, a heavily damped one a high
gain. Here the agent's action chooses them at every control step (gain scheduling), and adds
a bounded residual:

    ``kp = kp_tuned * kp_span ** a[0]``
    ``lookahead = clip(lookahead_tuned + a[1] * preview_steps, 0, preview_steps)``
    ``action_env = clip(pid(obs; kp, lookahead) + scale * a[2], -1, 1)``

with ``a`` in ``[-1, 1]^3``. The lookahead is continuous: between two previewed targets the
feedforward's target is interpolated (:meth:`agents.controllers.baselines.PIDPolicy.batch`).
A zero action is the tuned PID, to the last bit; its integral and derivative terms keep their
tuned gains. As with the residual, the task is unchanged: the same observation, reward,
targets, physics and safety filter (the shield sits inside: whatever the agent schedules, the
pressure is projected onto the safe set).

:class:`ScheduledPID` wraps one environment, :class:`VectorScheduledPID` the batched one, with
the same law (tested bit for bit).
"""

from __future__ import annotations

import functools
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import VectorEnv

from agents.controllers.baselines import PIDPolicy
from agents.training.residual import (
    DEFAULT_SCALE,
    ResidualPID,
    VectorResidualPID,
    _action_box,
    _check_actions,
    check_in,
)

#: The proportional gain's range: the tuned gain divided or multiplied by at most this.
DEFAULT_KP_SPAN = 4.0
#: The action's entries: the gain's exponent, the lookahead's shift, the residual.
ACTION_SIZE = 3


def check_kp_span(span: Any, name: str = "kp_span") -> float:
    """``span`` as a float in ``(1, 100]``, or a ``ValueError`` naming it as ``name``."""
    meaning = "the proportional gain ranges over the tuned gain divided or multiplied by it"
    return check_in(span, name, 1, 100, meaning)


def schedule(
    a: np.ndarray, pid: PIDPolicy, preview_steps: int, kp_span: float
) -> tuple[np.ndarray, np.ndarray]:
    """The gain factors and lookaheads (control steps) of actions ``a``, shape ``(n, 3)`` in
    ``[-1, 1]``: ``kp_span ** a[:, 0]`` and ``pid.lookahead + a[:, 1] * preview_steps``
    clipped to ``[0, preview_steps]``."""
    kp_scale = kp_span ** a[:, 0]
    lookahead = np.clip(pid.lookahead + a[:, 1] * preview_steps, 0.0, preview_steps)
    return kp_scale, lookahead


class _Schedule:
    """What both forms share: the gain span, the preview and the schedule of an action."""

    pid: PIDPolicy
    kp_span: float
    preview_steps: int

    def _set_schedule(self, env: gym.Env | VectorEnv, kp_span: float) -> None:
        self.kp_span = check_kp_span(kp_span)
        config = env.unwrapped.config
        self.preview_steps = int(config.preview_steps)
        if self.pid.preview_start != config.preview_start:
            raise ValueError(
                f"the PID reads the preview from entry {self.pid.preview_start}, the "
                f"environment's starts at entry {config.preview_start} (with a valve, 10): "
                "build the PID with preview_start=config.preview_start"
            )

    def _gains(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return schedule(a, self.pid, self.preview_steps, self.kp_span)


class ScheduledPID(_Schedule, ResidualPID):
    """The agent's action schedules the tuned PID's gain and lookahead and corrects its output
    (see the module docstring).

    :param env: ``SoftTube-v0`` (or a task), shielded or not.
    :param scale: the residual's bound as a fraction of the action range's half-width.
    :param pid: the base controller; default the tuned PID for the env's tube.
    :param kp_span: the proportional gain ranges over ``kp / kp_span .. kp * kp_span``.
    """

    def __init__(
        self,
        env: gym.Env,
        scale: float = DEFAULT_SCALE,
        pid: PIDPolicy | None = None,
        kp_span: float = DEFAULT_KP_SPAN,
    ) -> None:
        super().__init__(env, scale, pid)
        self._set_schedule(env, kp_span)
        self.action_space = _action_box(ACTION_SIZE)

    def _check(self, action: Any) -> np.ndarray:
        return _check_actions(action, 1, ACTION_SIZE, "scheduled")

    def _summed(self, a: np.ndarray) -> np.ndarray:
        kp_scale, lookahead = self._gains(a)
        base = self.pid.step64(self._obs, kp_scale, lookahead)
        return np.clip(base + self.scale * a[0, 2:], -1.0, 1.0)


class VectorScheduledPID(_Schedule, VectorResidualPID):
    """:class:`ScheduledPID` for the batched ``SoftTubeVectorEnv`` (shielded or not): one
    law on the whole batch, each tube's integral reset with its episode. Takes the same
    options as :class:`ScheduledPID`; the vector env's ``autoreset_mode`` must be
    ``SAME_STEP`` or ``NEXT_STEP``."""

    def __init__(
        self,
        env: VectorEnv,
        scale: float = DEFAULT_SCALE,
        pid: PIDPolicy | None = None,
        kp_span: float = DEFAULT_KP_SPAN,
    ) -> None:
        super().__init__(env, scale, pid)
        self._set_schedule(env, kp_span)
        self.single_action_space = _action_box(ACTION_SIZE)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, env.num_envs)

    def _check(self, actions: Any) -> np.ndarray:
        return _check_actions(actions, self.num_envs, ACTION_SIZE, "scheduled")

    def _summed(self, a: np.ndarray) -> np.ndarray:
        kp_scale, lookahead = self._gains(a)
        base = self.pid.batch(self._obs, self._integral, kp_scale, lookahead)
        return np.clip(base + self.scale * a[:, 2:], -1.0, 1.0)


#: The single-env wrapper of each action form besides the env's own (``absolute``).
WRAPPERS: dict[str, type[ResidualPID]] = {"residual": ResidualPID, "scheduled": ScheduledPID}


def action_wrapper(action: str, scale: float, kp_span: float = DEFAULT_KP_SPAN) -> Any:
    """The single-env wrapper of the action form ``action`` (``residual`` or ``scheduled``)
    with the residual's bound ``scale`` (and a scheduled one's gain span ``kp_span``), as a
    callable ``env -> env``; ``None`` for the env's own action (``absolute``)."""
    if action == "absolute":
        return None
    if action not in WRAPPERS:
        raise ValueError(
            f"unknown action {action!r}: one of 'absolute', {', '.join(map(repr, WRAPPERS))}"
        )
    if action == "scheduled":
        return functools.partial(ScheduledPID, scale=scale, kp_span=kp_span)
    return functools.partial(WRAPPERS[action], scale=scale)
