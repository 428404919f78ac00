"""The exact stationary law of the one-species particle chain at finite plane capacity L.

The chain simulated by :func:`kinetic.simulate_kmc` (plane k holds ``n_k`` of its L sites; a
grain leaves plane j at rate ``act(n_j) p`` with ``act(n) = L f(n/L)`` (= n for the rate-1
clock of the identity activity) and is accepted with probability ``g(n_target/L)``, the
target's occupancy before the move) is reversible.  Detailed balance on bond (k, k+1),

    pi(n) act(n_k) p_up g(n_{k+1}/L) = pi(n') act(n_{k+1} + 1) p_down g((n_k - 1)/L),

with ``p_up = x p_down``, is solved by the product measure

    pi(n) ∝ prod_k w_k(n_k),   w_k(n) = x^(k n) prod_{m=1..n} g((m-1)/L) / act(m),

conditioned on the grain count ``N = sum_k n_k`` (canonical law).  For ``f = rho`` this is
``w_k(n) = x^(k n) / n! prod_{m<n} g(m/L)``: the finite-L counterpart of the mean-field
stationary profile ``phi(rho_k) = phi(rho_0) x^k`` (after paper Eq. (4)), which it
approaches as L -> infinity with O(1/L) corrections to the mean and variances
``Var rho_k ~ Sigma_kk / L`` (see :func:`kinetic.linear_noise_stationary`).

The canonical law is computed exactly by convolving the planes' weights (forward and backward
partial sums over planes, :mod:`kinetic._kernels.product_law`); the grand-canonical law (one
fugacity z fixing the mean grain count, independent planes) is the large-system approximation.
The bidisperse chain is reversible only up to O(1/L) and has no product form: it is refused.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import _validate
from .._kernels import product_law as _kernel
from .._moved import keyword_only
from ..activity_mobility import Identity
from ..model import Model

__all__ = ["StationaryLaw", "stationary_law"]

_ENSEMBLES = ("canonical", "grand")


@dataclass(frozen=True, eq=False)
class StationaryLaw:
    """Moments of the stationary law of the particle chain (densities: counts / L).

    Attributes
    ----------
    mean : ndarray, shape (n_species, n_planes)
        ``E[n_k] / L``.
    var : ndarray, shape (n_species, n_planes)
        ``Var[n_k] / L^2``.
    neighbour_cov : ndarray, shape (n_species, n_planes - 1)
        ``Cov[n_k, n_{k+1}] / L^2``.
    occupancy : ndarray or None, shape (n_species, n_planes, capacity + 1)
        ``P(n_k = n)`` (only when requested).
    grains : int
        The grain count N.
    capacity : int
        Sites per plane L.
    ensemble : str
        ``"canonical"`` (exact, fixed N) or ``"grand"`` (see :func:`stationary_law`).
    log_fugacity : float
        ``log z`` of the grand-canonical law whose mean grain count is N (for the canonical
        law: the tilt used in the computation, which does not change the law).
    """

    mean: np.ndarray
    var: np.ndarray
    neighbour_cov: np.ndarray
    occupancy: np.ndarray | None
    grains: int
    capacity: int
    ensemble: str
    log_fugacity: float

    @property
    def mass(self) -> float:
        """The mass ``grains / capacity`` (densities summed over planes)."""
        return self.grains / self.capacity

    @property
    def std(self) -> np.ndarray:
        """``sqrt(var)``, shape (n_species, n_planes)."""
        return np.sqrt(self.var)

    @property
    def neighbour_corr(self) -> np.ndarray:
        """Correlation coefficient of neighbouring planes' occupancies (NaN where a variance
        vanishes), shape (n_species, n_planes - 1)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return self.neighbour_cov / np.sqrt(self.var[:, :-1] * self.var[:, 1:])

    def to_xarray(self):
        """An :class:`xarray.Dataset`: ``mean``, ``var`` (species, plane), ``neighbour_cov``
        (species, bond), ``occupancy`` (species, plane, grains_in_plane) where computed;
        :func:`kinetic.save` writes it, :meth:`from_xarray` inverts it
        (:mod:`kinetic.labelled`)."""
        from .._labelled_codec import stationary_law_to_xarray

        return stationary_law_to_xarray(self)

    @classmethod
    def from_xarray(cls, dataset) -> StationaryLaw:
        """The StationaryLaw a Dataset of :meth:`to_xarray` holds, bit for bit."""
        from .._labelled_codec import check_kind, stationary_law_from_xarray

        check_kind(dataset, "StationaryLaw")
        return stationary_law_from_xarray(dataset, cls)


@keyword_only("capacity")
def stationary_law(
    model: Model,
    grains: int | None = None,
    *,
    capacity: int,
    mass: float | None = None,
    ensemble: str = "canonical",
    occupancy: bool = False,
) -> StationaryLaw:
    """The stationary law of ``grains`` grains in the chain of ``model`` at capacity L.

    ``stationary_law(model, grains, capacity=L)`` or, in the densities x planes of
    :func:`kinetic.stationary_profile`, ``stationary_law(model, mass=M, capacity=L)`` with
    ``N = M L``.

    Parameters
    ----------
    model : Model
        A one-species model (:meth:`Model.monodisperse` or :meth:`Model.general`) with x > 0.
    grains : int, optional
        Number of grains N, ``0 <= N <= K n_max`` where ``n_max`` (= L for the built-in
        models) is the largest occupancy a plane can reach (``g((n-1)/L) > 0``).
    capacity : int
        Sites per plane L >= 1, keyword-only (by position it still works, with a
        ``DeprecationWarning``, for one release).
    mass : float, optional
        Instead of ``grains``: the mass M = N / L (densities summed over planes, as in
        :func:`kinetic.stationary_profile`); ``M L`` must be a whole number of grains.
    ensemble : {"canonical", "grand"}
        ``"canonical"`` (default): the exact law at fixed N.  Cost: two passes of cumulative
        convolutions over planes plus the marginals and the neighbour pairs, at most
        ``~5 K N L`` multiply-adds (in practice less: only occupancies within ~1e-280 of the
        most probable ones are visited), memory ``2 K (N + 1)`` floats; the cost rises with x,
        most at x = 1, where every plane's law is broad (timings on the Performance page).
        ``"grand"``: independent planes ``P_k(n) ∝ w_k(n) z^n`` with z fixing the mean grain
        count at N; cost K L per Newton step.  The variances are then corrected for the fixed
        grain count to leading order (Gaussian conditioning on the total):
        ``Var_N = v_k - v_k^2 / V``, ``Cov_N(k, k+1) = -v_k v_{k+1} / V`` with ``v_k`` the
        open-plane variances and ``V = sum_k v_k``; ``occupancy`` returns the open planes'
        laws.  Both errors are O(1/L) in density, and smaller than the finite-size effect
        itself: at x = 0.5, alpha = 1, ``L max_k |mean_grand - mean_exact| = 0.023`` against
        ``L max_k |mean_exact - mean field| = 0.18`` (K = 10, N = 3L) and 0.020 against 0.37
        (K = 100, N = 10L); the variances differ by about 0.3/L relative (1.7 % at L = 20;
        measured by the test suite).
    occupancy : bool
        Also return ``P(n_k = n)`` for every plane (shape (1, K, L + 1)).

    Returns
    -------
    StationaryLaw

    Raises
    ------
    ValueError
        For a bidisperse model (its chain has no product form), x = 0, a non-integer or
        negative grain count, both or neither of ``grains`` and ``mass``, a ``mass`` that is
        not whole grains at the capacity, more grains than the planes can hold, or an
        activity that vanishes at a positive occupancy.
    """
    if not isinstance(model, Model):
        raise ValueError("model must be a kinetic.Model")
    if model.n_species != 1 or model.sizes[0] != 1.0:
        raise ValueError(
            f"stationary_law needs a one-species model (monodisperse or general), got the "
            f"{model.kind} model: its chain is reversible only up to O(1/L) and has no exact "
            f"product form; use kinetic.linear_noise_stationary for its Gaussian limit"
        )
    capacity = _validate.integer("capacity", capacity, minimum=1)
    grains = _grain_count(grains, mass, capacity)
    if ensemble not in _ENSEMBLES:
        raise ValueError(f"ensemble must be one of {_ENSEMBLES}, got {ensemble!r}")
    x = float(model.x[0])
    if x <= 0.0:
        raise ValueError("x must be in (0, 1] for a stationary law (x = 0 has no stationary law)")
    base = _log_base_weights(model, capacity)
    finite = np.flatnonzero(np.isfinite(base))
    n_max = int(finite[-1])
    limit = model.n_planes * n_max
    if grains > limit:
        raise ValueError(
            f"grains must be an integer in [0, {limit}] (n_planes x the largest occupancy "
            f"{n_max} a plane of capacity {capacity} can reach), got {grains}"
        )
    k = np.arange(model.n_planes, dtype=float)
    gravity = k * np.log(x)
    if grains == 0 or grains == limit:
        return _point_mass(model, grains, capacity, n_max, ensemble, occupancy)
    base = base[: n_max + 1].copy()
    log_z = _grand_fugacity(base, gravity, grains)
    slope = gravity + log_z
    if ensemble == "grand":
        return _grand(model, base, slope, grains, capacity, log_z, occupancy)

    size = n_max + 1
    weights = np.empty((model.n_planes, size))
    support = np.empty((model.n_planes, 2), dtype=np.int64)
    _kernel.plane_weights(base, slope, weights, support)
    forward = np.empty((model.n_planes, grains + 1))
    backward = np.empty((model.n_planes, grains + 1))
    fsup = np.empty((model.n_planes, 2), dtype=np.int64)
    bsup = np.empty((model.n_planes, 2), dtype=np.int64)
    _kernel.partial_sums(weights, support, grains, 1, forward, fsup)
    _kernel.partial_sums(weights, support, grains, -1, backward, bsup)
    probs = np.empty((model.n_planes, size))
    moments = np.empty((model.n_planes, 2))
    _kernel.marginals(weights, support, forward, fsup, backward, bsup, grains, probs, moments)
    products = np.empty(model.n_planes - 1)
    _kernel.neighbour_products(weights, support, forward, fsup, backward, bsup, grains, products)
    mean_n = moments[:, 0]
    cov = products - mean_n[:-1] * mean_n[1:]
    occ = None
    if occupancy:
        occ = np.zeros((1, model.n_planes, capacity + 1))
        occ[0, :, :size] = probs
    scale = float(capacity)
    return StationaryLaw(
        mean=(mean_n / scale)[None, :],
        var=(moments[:, 1] / scale**2)[None, :],
        neighbour_cov=(cov / scale**2)[None, :],
        occupancy=occ,
        grains=grains,
        capacity=capacity,
        ensemble="canonical",
        log_fugacity=float(log_z),
    )


def _grain_count(grains: object, mass: object, capacity: int) -> int:
    if (grains is None) == (mass is None):
        raise ValueError(
            "give the grain count N as grains, or the mass M = N / capacity as mass=: exactly "
            f"one of the two (got grains={grains!r}, mass={mass!r})"
        )
    if mass is not None:
        mass = _validate.real("mass", mass, low=0.0)
        grains = round(mass * capacity)
        if abs(mass * capacity - grains) > 1e-9 * max(1.0, mass * capacity):
            raise ValueError(
                f"mass x capacity must be a whole number of grains, got mass = {mass!r} at "
                f"capacity {capacity} ({mass * capacity!r} grains); pass grains= instead"
            )
    if isinstance(grains, float | np.floating) and float(grains).is_integer():
        grains = int(grains)
    if isinstance(grains, bool) or not isinstance(grains, int | np.integer):
        raise ValueError(f"grains must be an integer number of grains >= 0, got {grains!r}")
    grains = int(grains)
    if grains < 0:
        raise ValueError(f"grains must be an integer number of grains >= 0, got {grains}")
    return grains


def _log_base_weights(model: Model, capacity: int) -> np.ndarray:
    """``base[n] = sum_{m=1..n} [log g((m-1)/L) - log act(m)]``, the chain's own rates
    (the activity exactly n for the identity; -inf where a plane cannot reach n)."""
    sp = model.species[0]
    occupancy = np.arange(capacity + 1)
    if isinstance(sp.activity, Identity):
        act = occupancy.astype(float)
    else:
        act = capacity * np.asarray(sp.activity(occupancy / capacity), dtype=float)
    if np.any(act[1:] <= 0.0):
        m = int(np.flatnonzero(act[1:] <= 0.0)[0]) + 1
        raise ValueError(
            f"the activity must be > 0 at every positive occupancy for a stationary law: "
            f"L f(n/L) = 0 at n = {m} (grains there could never leave)"
        )
    with np.errstate(divide="ignore"):
        log_g = np.asarray(sp.mobility.log(occupancy[:-1] / capacity), dtype=float)
        log_act = np.log(act[1:])
    steps = log_g - log_act
    steps[~np.isfinite(log_g)] = -np.inf
    return np.concatenate([[0.0], np.cumsum(steps)])


def _grand_fugacity(base: np.ndarray, gravity: np.ndarray, grains: int) -> float:
    """``log z`` with ``sum_k E_z[n_k] = grains`` (safeguarded Newton on an expanding bracket;
    the mean is increasing in log z with slope ``sum_k Var_z[n_k]``)."""
    moments = np.empty((gravity.size, 2))

    def excess(log_z: float) -> tuple[float, float]:
        _kernel.grand_moments(base, gravity + log_z, moments)
        return float(moments[:, 0].sum()) - grains, float(moments[:, 1].sum())

    # the per-plane mean crosses half filling near slope ~ -base'(n); start from the bottom
    lo, hi = -1.0, 1.0
    f_lo, _ = excess(lo)
    f_hi, _ = excess(hi)
    width = 2.0
    while f_lo > 0.0:
        lo -= width
        width *= 2.0
        f_lo, _ = excess(lo)
    width = 2.0
    while f_hi < 0.0:
        hi += width
        width *= 2.0
        f_hi, _ = excess(hi)
    log_z = 0.5 * (lo + hi)
    for _ in range(200):
        value, slope = excess(log_z)
        if value > 0.0:
            hi = log_z
        else:
            lo = log_z
        if abs(value) < 1e-10 * max(1.0, grains) or hi - lo < 1e-14 * max(1.0, abs(log_z)):
            break
        trial = log_z - value / slope if slope > 0.0 else np.nan
        log_z = trial if lo < trial < hi else 0.5 * (lo + hi)
    return log_z


def _grand(model, base, slope, grains, capacity, log_z, occupancy) -> StationaryLaw:
    moments = np.empty((model.n_planes, 2))
    _kernel.grand_moments(base, slope, moments)
    v = moments[:, 1]
    total = float(v.sum())
    var_n = v - v**2 / total
    cov_n = -v[:-1] * v[1:] / total
    occ = None
    if occupancy:
        size = base.size
        n = np.arange(size)
        log_p = base[None, :] + n[None, :] * slope[:, None]
        log_p -= log_p.max(axis=1, keepdims=True)
        with np.errstate(under="ignore"):
            p = np.exp(log_p)
        occ = np.zeros((1, model.n_planes, capacity + 1))
        occ[0, :, :size] = p / p.sum(axis=1, keepdims=True)
    scale = float(capacity)
    return StationaryLaw(
        mean=(moments[:, 0] / scale)[None, :],
        var=(var_n / scale**2)[None, :],
        neighbour_cov=(cov_n / scale**2)[None, :],
        occupancy=occ,
        grains=grains,
        capacity=capacity,
        ensemble="grand",
        log_fugacity=float(log_z),
    )


def _point_mass(model, grains, capacity, n_max, ensemble, occupancy) -> StationaryLaw:
    """No grains, or every plane at its largest occupancy: one state."""
    n = np.zeros(model.n_planes, dtype=np.int64) if grains == 0 else np.full(model.n_planes, n_max)
    occ = None
    if occupancy:
        occ = np.zeros((1, model.n_planes, capacity + 1))
        occ[0, np.arange(model.n_planes), n] = 1.0
    return StationaryLaw(
        mean=(n / capacity)[None, :].astype(float),
        var=np.zeros((1, model.n_planes)),
        neighbour_cov=np.zeros((1, model.n_planes - 1)),
        occupancy=occ,
        grains=grains,
        capacity=capacity,
        ensemble=ensemble,
        log_fugacity=-np.inf if grains == 0 else np.inf,
    )
