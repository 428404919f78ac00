"""Piecewise-constant driving protocols x(t): taps, rests and stepped ramps, as data.

A protocol is a list of segments; segment j holds ``x = x_values[j]`` on
``[switch_times[j-1], switch_times[j])`` (with ``switch_times[-1] = 0`` and the last segment
lasting forever).  Solvers integrate each segment separately, so a switch is handled exactly:
the ODE is restarted at the switch, the KMC truncates the waiting time there and redraws (exact
by memorylessness).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from . import _validate

__all__ = ["Protocol"]


@dataclass(frozen=True, eq=False)
class Protocol:
    """Piecewise-constant gravity ratio x(t).

    Attributes
    ----------
    switch_times : ndarray, shape (n_segments - 1,)
        Strictly increasing times > 0 at which x changes.
    x_values : ndarray, shape (n_segments,) or (n_segments, n_species)
        x on each segment, in [0, 1]; one column applies to every species.
    """

    switch_times: np.ndarray
    x_values: np.ndarray

    def __post_init__(self):
        switches = np.asarray(self.switch_times, dtype=float).reshape(-1)
        values = np.asarray(self.x_values, dtype=float)
        if values.ndim not in (1, 2) or values.shape[0] != switches.size + 1:
            raise ValueError("x_values must have one row per segment (len(switch_times) + 1)")
        if not np.all(np.isfinite(values)) or np.any(values < 0) or np.any(values > 1):
            raise ValueError("x_values must be in [0, 1]")
        if switches.size and (
            not np.all(np.isfinite(switches)) or switches[0] <= 0 or np.any(np.diff(switches) <= 0)
        ):
            raise ValueError("switch_times must be finite, > 0 and strictly increasing")
        object.__setattr__(self, "switch_times", switches)
        object.__setattr__(self, "x_values", values)

    # ---------------------------------------------------------------- constructors
    @classmethod
    def constant(cls, x: float | Sequence[float]) -> Protocol:
        """x fixed for all time."""
        return cls(np.empty(0), np.asarray([x], dtype=float))

    @classmethod
    def steps(cls, switch_times: Sequence[float], x_values: Sequence) -> Protocol:
        """x_values[0] until switch_times[0], then x_values[1], ... (the general case)."""
        return cls(np.asarray(switch_times, dtype=float), np.asarray(x_values, dtype=float))

    @classmethod
    def taps(cls, x0: float, tau0: float, rest: float, n_taps: int) -> Protocol:
        """``n_taps`` taps: x = x0 for ``tau0``, then x = 0 (relaxation) for ``rest``; x = 0 after.

        Observe at :meth:`rest_ends` to sample the state at the end of each rest: ``n_taps``
        times, ``(tau0 + rest) * (1, ..., n_taps)`` (the last rest is a segment of its own,
        followed by x = 0 for ever).
        """
        x0 = _validate.real("x0", x0, low=0.0, high=1.0)
        tau0 = _validate.real("tau0", tau0, low=0.0, low_open=True)
        rest = _validate.real("rest", rest, low=0.0, low_open=True)
        n_taps = _validate.integer("n_taps", n_taps, minimum=1)
        period = tau0 + rest
        starts = period * np.arange(n_taps)
        switches = np.ravel(np.column_stack([starts + tau0, starts + period]))
        values = np.concatenate([np.tile([x0, 0.0], n_taps), [0.0]])
        return cls(switches, values)

    @classmethod
    def ramp(cls, levels: Sequence[float], dwell: float, cycles: int = 1) -> Protocol:
        """Stepped ramps: x up through ``levels`` and back down, ``dwell`` per level.

        A cycle visits ``levels[0], ..., levels[-1], levels[-2], ..., levels[1]``; after the last
        cycle x returns to ``levels[0]`` and stays there (Nowak et al.'s annealing protocol).
        """
        levels = np.asarray(levels, dtype=float)
        if levels.ndim != 1 or levels.size < 2:
            raise ValueError("levels must be a 1-D sequence of at least two x values")
        if not np.all(np.isfinite(levels)) or np.any(levels < 0) or np.any(levels > 1):
            raise ValueError("levels must be x values in [0, 1]")
        dwell = _validate.real("dwell", dwell, low=0.0, low_open=True)
        cycles = _validate.integer("cycles", cycles, minimum=1)
        cycle = np.concatenate([levels, levels[-2:0:-1]])
        values = np.concatenate([np.tile(cycle, cycles), levels[:1]])
        switches = dwell * np.arange(1, values.size)
        return cls(switches, values)

    # ---------------------------------------------------------------- queries
    @property
    def n_segments(self) -> int:
        return self.x_values.shape[0]

    def x_at(self, t: float) -> np.ndarray:
        """x on the segment containing time t (right-continuous)."""
        return self.x_values[int(np.searchsorted(self.switch_times, t, side="right"))]

    def segments(self, t_end: float) -> Iterator[tuple[float, float, np.ndarray]]:
        """Yield ``(t_start, t_stop, x)`` for the segments that intersect [0, t_end]."""
        edges = np.concatenate([[0.0], self.switch_times, [np.inf]])
        for j in range(self.n_segments):
            if edges[j] >= t_end and j > 0:
                return
            yield float(edges[j]), float(min(edges[j + 1], t_end)), self.x_values[j]

    def rest_ends(self) -> np.ndarray:
        """Ends of the x = 0 segments (for :meth:`taps`: the end of each rest)."""
        values = self.x_values if self.x_values.ndim == 1 else self.x_values[:, 0]
        ends = np.concatenate([self.switch_times, [np.inf]])
        return ends[(values == 0.0) & np.isfinite(ends)]

    @classmethod
    def resolve(cls, protocol: Protocol | None, x_default, n_species: int) -> Protocol:
        """The protocol a solver runs: ``protocol``, or the model's constant x when None."""
        if protocol is None:
            return cls.constant(x_default)
        if not isinstance(protocol, Protocol):
            raise ValueError("protocol must be a kinetic.Protocol or None")
        if protocol.x_values.ndim == 2 and protocol.x_values.shape[1] != n_species:
            raise ValueError(f"protocol x_values must have {n_species} column(s), one per species")
        return protocol

    def describe(self) -> dict:
        return {"switch_times": self.switch_times.tolist(), "x_values": self.x_values.tolist()}
