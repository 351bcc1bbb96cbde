"""Training progress that reads right in a terminal and in a log file.

SB3's own bar (``progress_bar=True``) shows nothing until 100 % when the output is not a
terminal (a log file, a cluster job), and counts past the requested steps (``301,056/300,000``)
because on-policy algorithms collect whole rollouts. :class:`TrainingProgress` counts the steps
that will really run, says why they differ from the request, draws a ``tqdm`` bar on a terminal
and prints a line every ``every`` of the run (10 % by default) elsewhere.
"""

from __future__ import annotations

import math
import sys
import time
from typing import IO

from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm


def planned_steps(model, requested: int) -> tuple[int, str]:
    """The steps ``model.learn(requested)`` will run, and why they differ (or ``""``).

    On-policy algorithms (PPO) collect whole rollouts of ``n_steps * n_envs`` steps.
    """
    if isinstance(model, OnPolicyAlgorithm):
        rollout = int(model.n_steps) * int(model.n_envs)
        total = math.ceil(requested / rollout) * rollout
        if total != requested:
            return total, f"{requested:,} asked, in whole rollouts of {rollout:,} steps"
        return total, ""
    return requested, ""


class TrainingProgress(BaseCallback):
    """Progress of one ``learn`` call, in control steps (summed over environments).

    :param requested: the steps passed to ``learn``.
    :param label: what is being trained (shown with the progress).
    :param stream: where to write (default ``sys.stderr``).
    :param every: fraction of the run between two lines when ``stream`` is not a terminal.
    """

    def __init__(
        self, requested: int, label: str, stream: IO[str] | None = None, every: float = 0.1
    ) -> None:
        super().__init__()
        self.requested = int(requested)
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.every = float(every)
        self.total = self.requested
        self.note = ""
        self._bar = None
        self._done = 0
        self._next_line = 0
        self._t0 = 0.0

    def _on_training_start(self) -> None:
        self.total, self.note = planned_steps(self.model, self.requested)
        self._t0 = time.perf_counter()
        self._done = 0
        self._next_line = self.every
        desc = self.label + (f" ({self.note})" if self.note else "")
        if getattr(self.stream, "isatty", lambda: False)():
            from tqdm import tqdm

            self._bar = tqdm(total=self.total, desc=desc, file=self.stream, unit="step")
        else:
            print(f"[progress] {desc}: {self.total:,} steps", file=self.stream, flush=True)

    def _on_step(self) -> bool:
        n = int(self.training_env.num_envs)
        self._done = min(self._done + n, self.total)
        if self._bar is not None:
            self._bar.update(self._done - self._bar.n)
        elif self._done >= self._next_line * self.total - 1e-9:
            elapsed = time.perf_counter() - self._t0
            rate = self._done / elapsed if elapsed > 0 else float("nan")
            eta = (self.total - self._done) / rate if rate > 0 else float("nan")
            print(
                f"[progress] {self.label}: {self._done:,}/{self.total:,} steps "
                f"({100.0 * self._done / self.total:.0f} %), {elapsed:.0f} s elapsed, "
                f"{rate:,.0f} steps/s, about {eta:.0f} s left",
                file=self.stream,
                flush=True,
            )
            while self._next_line * self.total <= self._done + 1e-9:
                self._next_line += self.every
        return True

    def _on_training_end(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
