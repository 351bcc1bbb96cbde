"""What the policy measures: the state delayed by whole control steps, plus noise.

One :class:`DelayLine` per environment (one row per tube), used the same way by the single
and the batched form, so that both observe exactly the same numbers.
"""

from __future__ import annotations

import numpy as np


def measurement(delayed: np.ndarray, rng: np.random.Generator, std: float) -> np.ndarray:
    """One tube's measurement: a copy of its ``delayed`` state (``(4,)``, or ``(5,)`` with the
    chamber pressure last) plus Gaussian noise of standard deviation ``std`` on each of the
    tube's four entries, drawn from ``rng`` (none drawn for 0; the chamber pressure, in Pa,
    is measured without it)."""
    m = delayed.copy()
    if std > 0:
        m[:4] += rng.normal(0.0, std, size=4)
    return m


class DelayLine:
    """The last ``delay + 1`` states of ``n`` tubes, a ring: :meth:`push` the states after a
    control step, :meth:`delayed` reads the ones ``delay`` control steps earlier (the start
    state, repeated, until the episode is that long).

    :param n: tubes.
    :param delay: the measurement delay, control steps (0: the current state).
    :param width: entries of a state (4, or 5 with a valve's chamber pressure).
    """

    def __init__(self, n: int, delay: int, width: int = 4) -> None:
        self.delay = int(delay)
        self.buffer = np.zeros((self.delay + 1, n, width))
        self.position = 0

    def fill(self, rows: np.ndarray | slice | int | np.integer, states: np.ndarray) -> None:
        """At a reset of ``rows``: every slot of those tubes holds their start ``states``
        (``(len(rows), 4)``, or one state for all)."""
        self.buffer[:, rows] = states

    def push(self, states: np.ndarray) -> None:
        """Append every tube's state after a control step, ``(n, 4)``."""
        self.position = (self.position + 1) % (self.delay + 1)
        self.buffer[self.position] = states

    def delayed(self) -> np.ndarray:
        """The states ``delay`` control steps before the last push, ``(n, 4)`` (a view)."""
        return self.buffer[(self.position + 1) % (self.delay + 1)]

    def get_state(self) -> dict[str, np.ndarray | int]:
        return {"buffer": self.buffer.copy(), "position": self.position}

    def set_state(self, state: dict[str, np.ndarray | int]) -> None:
        buffer = np.asarray(state["buffer"])
        if buffer.shape != self.buffer.shape:
            raise ValueError(
                f"delay line state has shape {buffer.shape}, this env's has {self.buffer.shape}"
            )
        self.buffer = buffer.copy()
        self.position = int(state["position"])
