"""Comparing an ensemble with a reference: standard errors and z-scores defined everywhere.

``z = (mean - reference) / sem`` is the discrepancy in standard errors, but an ensemble's
sample standard error can be 0 where every replica shows the same value: an empty plane, a
frozen one, the exact starting state.  Dividing there gives infinities that say nothing (the
ODE puts 1e-12 of a grain in a plane the replicas left empty).  :func:`z_score` defines z
there from the ensemble's *resolution*, the smallest change of the mean it can show: one grain
in one of R replicas at capacity L moves a mean density by ``r = 1/(L R)``.  At ``sem = 0``
the standard error used is ``sqrt(r max(|mean|, |reference|))``, that of a Poisson count
of grains summed over the replicas, i.e. the noise an ensemble of that size must show at
that density:

* a plane the ODE fills with 1e-12 of a grain and every replica leaves empty has
  ``z = sqrt(L R 1e-12) ~ 0``;
* a plane where the ODE expects 100 grains in all but none was seen has ``z = -10``.

With ``resolution = 0`` (unknown) z is 0 where ``mean == reference`` (to round-off, a relative
1e-12) and ``+-inf`` where they differ.  A NaN standard error (fewer than two replicas)
gives NaN.  No warning is raised.

Two rules keep z to what it can mean:

* **A spread below round-off is no spread.**  Replicas that all hold the same value give a
  computed standard error of a few ulps, not 0 (the mean of n equal floats is rounded, and
  an observable computed from equal states can differ in its last bit): ~1e-17, and z of
  1e13.  :func:`standard_error` and :func:`standard_error_of_moments` return exactly 0 where
  the standard error is at most :data:`ROUND_OFF` ``= 2^-40 ~ 9.1e-13`` times ``|mean|``.
  That bound is 4096 ulps: above the rounding of a pairwise-summed mean of any number of
  replicas, and far below the smallest spread grains can make -- one grain in one of R
  replicas at capacity L moves a density by 1/L and gives a standard error ``1/(L R)``,
  at least ``2^-40`` of a density <= 1 unless ``L R > 1.1e12``.  The sem = 0 rule then
  applies.
* **Too few replicas, no z.**  ``(mean - reference) / sem`` from R replicas follows
  Student's t with R - 1 degrees of freedom, not a normal law (for normal replicas; grain
  counts are worse).  Its tails (two-sided, under the null)::

      R            2      3      4      6      8     12     16     24    normal
      P(|t| > 3)  0.20  0.095  0.058  0.030  0.020  0.012  0.009  0.006  0.0027
      P(|t| > 4)  0.16  0.057  0.028  0.010  0.0052 0.0021 0.0012 0.0006 6.3e-5
      P(|t| > 1e3) 6e-4  1e-6   2e-9  2e-14  3e-19  1e-28  1e-37  8e-55    0
      Var(t)       inf    inf    3.0   1.67   1.40   1.22   1.15   1.10   1

  At R = 2 a ``|z|`` of 1000 happens once in 1600 values (the exact chain's 2-replica runs
  showed 4665), and below R = 4 the variance of z is infinite.  :func:`z_score` given
  ``replicas`` returns NaN below :data:`MIN_REPLICAS_FOR_Z` ``= 8``: the first R at which
  the variance of z, ``(R - 1)/(R - 3)``, is at most 1.4 (an rms z at most 1.18), where
  ``|z|`` > 4 comes once in 190 values and a ``|z|`` above 1e3 is impossible in practice (3e-19)
  -- so a large z means a discrepancy.
  :func:`compare` and every study pass their replica counts.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

from . import _validate
from .trajectory import Trajectory

__all__ = [
    "MIN_REPLICAS_FOR_Z",
    "ROUND_OFF",
    "compare",
    "standard_error",
    "standard_error_of_moments",
    "z_score",
]

#: a standard error at most this fraction of ``|mean|`` is round-off: exactly 0 (2^-40)
ROUND_OFF = 2.0**-40
#: fewer replicas than this give z = NaN (Student's t tails; see the module docstring)
MIN_REPLICAS_FOR_Z = 8


def standard_error(samples: ArrayLike, axis: int = 0) -> np.ndarray:
    """Standard error of the mean of ``samples`` over ``axis``.

    Parameters
    ----------
    samples : array_like
        Independent samples (e.g. replicas) along ``axis``.
    axis : int
        The samples' axis.

    Returns
    -------
    ndarray
        ``std(ddof=1) / sqrt(n)``, the shape of ``samples`` without ``axis``; exactly 0 where
        it is at most :data:`ROUND_OFF` times ``|mean|`` (samples equal to round-off); NaN if
        n < 2.
    """
    samples = np.asarray(samples, dtype=float)
    n = samples.shape[axis]
    if n < 2:
        return np.full(np.delete(samples.shape, axis), np.nan)
    sem = samples.std(axis=axis, ddof=1) / np.sqrt(n)
    return _round_off_is_zero(sem, samples.mean(axis=axis))


def _round_off_is_zero(sem: np.ndarray, mean: np.ndarray) -> np.ndarray:
    return np.where(sem <= ROUND_OFF * np.abs(mean), 0.0, sem)


def standard_error_of_moments(n: int, m2: ArrayLike, mean: ArrayLike) -> np.ndarray:
    """Standard error of the mean of ``n`` samples from their sum of squared deviations.

    The same quantity as :func:`standard_error`, from the moments that blocks of replicas
    computed apart and combined exactly (the sweep's ``Moments``): ``sqrt(m2 / (n - 1) / n)``
    with ``m2 = sum (sample - mean)^2``, exactly 0 where it is at most :data:`ROUND_OFF`
    times ``|mean|`` (``mean``: the samples' mean, broadcastable); NaN where n < 2.
    """
    m2 = np.asarray(m2, dtype=float)
    if n < 2:
        return np.full(np.shape(m2), np.nan)
    return _round_off_is_zero(np.sqrt(m2 / (n - 1) / n), np.asarray(mean, dtype=float))


def z_score(
    mean: ArrayLike | pd.Series,
    reference: ArrayLike | pd.Series,
    sem: ArrayLike | pd.Series,
    *,
    resolution: ArrayLike = 0.0,
    replicas: ArrayLike | None = None,
) -> np.ndarray | pd.Series:
    """``(mean - reference) / sem``, with ``sem = 0`` defined by the ensemble's resolution.

    Parameters
    ----------
    mean, reference, sem : array_like
        Broadcastable arrays (or pandas Series: the result is then a Series on their index).
    resolution : float or array_like
        The smallest change of the mean the ensemble can show, >= 0 (``1 / (L R)`` for the
        mean density of R replicas at capacity L; see the module docstring); broadcastable.
    replicas : int or array_like, optional
        The number of replicas behind each ``mean`` (broadcastable): z is NaN where it is
        below :data:`MIN_REPLICAS_FOR_Z` (see the module docstring).  None: not checked.

    Returns
    -------
    ndarray or Series
        z everywhere: finite where ``sem > 0``, or where ``sem = 0`` and ``resolution > 0``;
        0 / ``+-inf`` where ``sem = 0``, ``resolution = 0`` and the values agree / differ;
        NaN where ``sem`` is NaN or there are fewer than ``MIN_REPLICAS_FOR_Z`` replicas.
    """
    r = np.asarray(resolution, dtype=float)
    if not np.all(np.isfinite(r) & (r >= 0)):
        raise ValueError(f"resolution must be finite numbers >= 0, got {resolution!r}")
    if replicas is not None:
        counts = np.asarray(replicas, dtype=float)
        if not np.all(np.isfinite(counts) & (counts >= 0) & (counts == np.round(counts))):
            raise ValueError(f"replicas must be whole numbers >= 0, got {replicas!r}")
    index = mean.index if isinstance(mean, pd.Series) else None
    m, ref, s = (np.asarray(a, dtype=float) for a in (mean, reference, sem))
    s = _round_off_is_zero(s, m)  # whoever computed it
    diff = m - ref
    floor = np.sqrt(r * np.maximum(np.abs(m), np.abs(ref)))
    scale = np.where(s > 0, s, floor)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(scale > 0, diff / np.where(scale > 0, scale, 1.0), np.sign(diff) * np.inf)
    # equal to round-off (the same start computed two ways): no discrepancy at all
    z = np.where(np.abs(diff) <= 1e-12 * np.maximum(np.abs(m), np.abs(ref)), 0.0, z)
    z = np.where(np.isnan(s) | np.isnan(diff), np.nan, z)
    if replicas is not None:
        z = np.where(counts < MIN_REPLICAS_FOR_Z, np.nan, z)
    return pd.Series(z, index=index) if index is not None else z


def compare(
    ensemble: Trajectory,
    reference: Trajectory | ArrayLike,
    *,
    capacity: int | None = None,
    replicas: int | None = None,
) -> pd.DataFrame:
    """One tidy frame comparing a KMC ensemble with a reference, plane by plane.

    Parameters
    ----------
    ensemble : Trajectory
        From :func:`kinetic.simulate_kmc` or a sweep's point: its ``sem``, and the
        ``capacity`` and ``replicas`` of its ``stats`` (a :class:`kinetic.KMCStats` or
        :class:`kinetic.SweepPointStats`), which give the resolution and the replica count of
        :func:`z_score`.
    reference : Trajectory or array_like
        A reference at the same times (e.g. :func:`kinetic.solve_master`), or densities of
        shape ``ensemble.density.shape``.
    capacity, replicas : int, optional
        Plane capacity L >= 1 and number of replicas >= 1 behind ``ensemble``, for a
        trajectory whose ``stats`` do not hold them (a hand-made one); given, they are used
        instead of the stats' fields.  Where neither gives them the count is unknown:
        resolution 0 and z NaN.  (A trajectory that keeps them only in ``metadata``, the
        spelling before typed stats, still gives them, with a ``DeprecationWarning``.)

    Returns
    -------
    DataFrame
        ``time, plane, species, mean, sem, reference, z`` (densities in occupied fraction,
        z in standard errors; NaN from fewer than :data:`MIN_REPLICAS_FOR_Z` replicas, or
        an unknown count), the row order of :meth:`Trajectory.to_frame`.
    """
    if ensemble.sem is None:
        raise ValueError("ensemble must be a KMC Trajectory with a standard error (sem)")
    values = reference.density if isinstance(reference, Trajectory) else np.asarray(reference)
    if isinstance(reference, Trajectory) and not np.array_equal(reference.times, ensemble.times):
        raise ValueError("reference must be observed at the ensemble's times")
    if values.shape != ensemble.density.shape:
        raise ValueError(
            f"reference must have the ensemble's shape {ensemble.density.shape}, got {values.shape}"
        )
    capacity, replicas = _ensemble_size(ensemble, capacity, replicas)
    resolution = 1.0 / (capacity * replicas) if capacity and replicas else 0.0
    frame = ensemble.to_frame().rename(columns={"density": "mean"})
    frame["reference"] = np.transpose(values, (1, 0, 2)).ravel()
    frame["z"] = z_score(
        frame["mean"], frame["reference"], frame["sem"], resolution=resolution,
        replicas=replicas if replicas else 0,
    )  # fmt: skip
    return frame


def _ensemble_size(
    ensemble: Trajectory, capacity: int | None, replicas: int | None
) -> tuple[int | None, int | None]:
    """The plane capacity and replica count behind ``ensemble``: given, else its typed stats'
    fields, else (deprecated) its metadata's keys; None where unknown."""
    given = {"capacity": capacity, "replicas": replicas}
    sizes = {}
    for name, value in given.items():
        if value is not None:
            sizes[name] = _validate.integer(name, value, minimum=1)
        else:
            sizes[name] = getattr(ensemble.stats, name, None)  # a typed field, not a free key
    metadata = ensemble.metadata if isinstance(ensemble.metadata, Mapping) else {}
    old = [name for name, value in sizes.items() if value is None and metadata.get(name)]
    if old:
        warnings.warn(
            f"compare: reading {' and '.join(old)} from the ensemble's metadata is deprecated "
            "(its stats hold no such field); pass "
            f"{', '.join(f'{name}=' for name in old)} to compare",
            DeprecationWarning,
            stacklevel=3,
        )
        sizes.update({name: metadata[name] for name in old})
    return sizes["capacity"], sizes["replicas"]
