"""Is the column tall enough for its lid to be inert?  (physics notes "Monodisperse master
equation in flux form": the top planes must be empty; the stationary tail falls like x^k.)

A filled top plane is reported where it means something: when the exact stationary state of a
gravity ratio the run holds (same masses) fills it too, so the lid shapes where the run goes
(the column is too short for the model itself), and at the last observation time (the run ends
with mass held back by the lid).  A transient through the top plane that is gone by the end, in
a column whose stationary states leave it empty -- the first moments of a uniform start -- is
not a defect of the column and is not reported; nor is a too-short stationary state that the
run never approaches (its top plane stays below the threshold at every observation time).
"""

from __future__ import annotations

import warnings

import numpy as np

from .model import Model
from .protocol import Protocol
from .theory.mean_field import stationary_profile

__all__ = ["ColumnTooShortWarning", "check_column"]


class ColumnTooShortWarning(UserWarning):
    """The top plane holds mass where it matters: the column is too short for the lid to be
    inert.

    Issued by :func:`kinetic.solve_master` when the top plane's occupied volume fraction
    exceeds ``top_tolerance`` during the run and also in the stationary state of a gravity
    ratio the run holds (same masses), or at the last observation time.  The message gives
    the fraction, the threshold and their ratio (and the stationary value next to an excess
    at the last time).
    """


def stationary_top(model: Model, protocol: Protocol, masses: np.ndarray, t_end: float):
    """The largest stationary top-plane volume fraction over the run's x > 0, and its x.

    Returns ``(None, None)`` when no stationary state applies (every x = 0, a species without
    grains, a full column).
    """
    worst, worst_x = None, None
    rows = {tuple(np.atleast_1d(x).tolist()) for _, _, x in protocol.segments(t_end)}
    for row in sorted(rows):
        sub = model.with_x(np.asarray(row))
        if np.any(sub.x == 0.0):
            continue
        mass = float(masses[0]) if model.n_species == 1 else tuple(float(m) for m in masses)
        try:
            profile = stationary_profile(sub, mass)
        except (ValueError, RuntimeError):  # no grains, a full column, no root
            continue
        top = float(model.volume_fraction(profile)[-1])
        if worst is None or top > worst:
            worst, worst_x = top, sub.x
    return worst, worst_x


def check_column(
    model: Model,
    protocol: Protocol,
    initial: np.ndarray,
    times: np.ndarray,
    density: np.ndarray,
    top_tolerance: float,
    stacklevel: int = 3,
) -> None:
    """Warn (:class:`ColumnTooShortWarning`) if the top plane matters; see the module docstring.

    ``times`` and ``density`` (shape (n_times, n_species, n_planes)) are the observed part of
    the run; ``initial`` its state at t = 0 (it fixes the masses).
    """
    if top_tolerance >= 1.0 or not len(times):  # a volume fraction never exceeds 1
        return
    top = model.volume_fraction(density)[:, -1]
    peak_at = int(np.argmax(top))
    peak, final, t_end = float(top[peak_at]), float(top[-1]), float(times[-1])
    if peak <= top_tolerance:
        return
    stationary, x = stationary_top(model, protocol, initial.sum(axis=-1), t_end)
    if stationary is not None and stationary > top_tolerance:
        message = (
            f"the stationary state at x = {_format_x(x)} holds volume fraction {stationary:.3g} "
            f"on the top plane, {stationary / top_tolerance:.3g} times top_tolerance = "
            f"{top_tolerance:g} (the run's top plane reached {peak:.3g} at t = "
            f"{float(times[peak_at]):g}): the column is too short, add planes"
        )
    elif final > top_tolerance:
        message = (
            f"at the last observation time t = {t_end:g} the top plane holds volume fraction "
            f"{final:.3g}, {final / top_tolerance:.3g} times top_tolerance = {top_tolerance:g}"
        )
        if stationary is None:
            message += ": the column is too short, add planes"
        else:
            message += (
                f" (its stationary value is {stationary:.3g}): the lid still holds mass back "
                "at the end of the run; observe longer, or add planes"
            )
    else:
        return  # a transient through the top plane, gone by the end, in a tall enough column
    warnings.warn(message, ColumnTooShortWarning, stacklevel=stacklevel)


def _format_x(x: np.ndarray) -> str:
    values = np.unique(x)
    if values.size == 1:
        return f"{values[0]:g}"
    return "(" + ", ".join(f"{v:g}" for v in x) + ")"
