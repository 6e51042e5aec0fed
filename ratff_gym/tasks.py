"""Tasks (reference trajectories) of the built-in stages: the default move, the paper-style pair and a
random family of fixed length, each padded so that pre- and post-actuation fit in the trial window."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .references import (
    Move,
    default_move,
    fourth_order_reference,
    make4_rounded_together,
    padding_for,
    random_move,
    second_move,
)


@dataclass(frozen=True)
class TaskSet:
    """The moves and padding (s) of one stage: ``first`` is the default task, ``second`` the other
    reference of the extrapolation pair, ``spread`` the half-width of the random family (relative)."""

    first: Move
    second: Move
    pre_s: float
    post_s: float
    spread: float = 0.3

    def _duration(self, move: Move, Ts: float) -> int:
        t, _ = make4_rounded_together(move.p, move.v, move.a, move.j, move.d, Ts)
        return int(round(float(np.dot([8, 4, 2, 1], t)) / Ts)) + 1

    def move_samples(self, Ts: float) -> int:
        """Samples that every task's move fits in: the slowest corner of the random family.

        Parameters
        ----------
        Ts : float
            Sample time (s).

        Returns
        -------
        int
            Samples of the longest move (both moves and their slowest random corners).
        """
        s = self.spread
        slowest = [Move(abs(m.p) * (1 + s), m.v * (1 - s), m.a * (1 - s), m.j * (1 - s), m.d * (1 - s))
                   for m in (self.first, self.second)]
        return max(self._duration(m, Ts) for m in (self.first, self.second, *slowest))

    def length(self, Ts: float) -> int:
        """Trial length N (samples) shared by all tasks of this set.

        Parameters
        ----------
        Ts : float
            Sample time (s).

        Returns
        -------
        int
            N, pre-padding plus move plus post-padding (samples).
        """
        return padding_for(Ts, self.pre_s) + self.move_samples(Ts) + padding_for(Ts, self.post_s)

    def reference(self, move: Move, Ts: float) -> np.ndarray:
        """``move`` sampled at Ts, padded to the set's common length.

        Parameters
        ----------
        move : Move
            The move to sample.
        Ts : float
            Sample time (s).

        Returns
        -------
        numpy.ndarray
            Position reference (m), shape (N,) with N = ``length(Ts)``.
        """
        pre = padding_for(Ts, self.pre_s)
        x = fourth_order_reference(move, Ts, pre=pre)
        return np.concatenate([x, np.full(self.length(Ts) - x.size, float(move.p))])

    def pair(self, Ts: float) -> tuple[np.ndarray, np.ndarray]:
        """(r1, r2) for extrapolation: the default task and the second move, same length.

        Parameters
        ----------
        Ts : float
            Sample time (s).

        Returns
        -------
        tuple of numpy.ndarray
            r1 and r2 (m), each of shape (N,).
        """
        return self.reference(self.first, Ts), self.reference(self.second, Ts)

    def random(self, rng: np.random.Generator, Ts: float) -> np.ndarray:
        """A random task around the default move, drawn from ``rng``.

        Parameters
        ----------
        rng : numpy.random.Generator
            Source of the random move.
        Ts : float
            Sample time (s).

        Returns
        -------
        numpy.ndarray
            Position reference (m), shape (N,).
        """
        return self.reference(random_move(rng, self.first, self.spread), Ts)


#: Tasks of the built-in stages. Wafer: 0.27 m in 0.22 s, 0.2 s before and 0.4 s after the move (room
#: for pre-actuation and for the error to settle). Bolder: moves of 0.1 m and 0.05 m, ~0.55 s each,
#: in a window of about N = 1000 samples at Ts = 1 ms as in the paper.
TASKS = {
    "wafer": TaskSet(default_move(), second_move(), 0.2, 0.4),
    "bolder": TaskSet(Move(0.1, 0.3, 2.0, 40.0, 1000.0), Move(0.05, 0.2, 1.0, 20.0, 500.0), 0.05, 0.2,
                      spread=0.1),
}
TASKS["noncollocated"] = TASKS["wafer"]
