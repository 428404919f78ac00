"""The scaling-error estimate of bond-scaling runs (kinetic.scaling_error).

What is checked, and against what:

* calibration against the exact chain (seeded, 64 replicas each of the exact and the
  accelerated chain, independent seeds; tolerances from the replicas' standard errors): the
  accelerated ensemble's difference from the exact one, per observation time and observable
  (1 - <rho_0..9>, bulk density, energy, centre of mass), is within twice the estimate plus
  two standard errors (the issue's criterion; the few comparisons a 2-sigma band misses by
  chance are allowed, counted against a binomial bound), always within twice the estimate
  plus a Bonferroni bound, and the estimate agrees with it to within half its size plus that
  bound.  The cases where the rule is made too aggressive (the per-bond rule alone at
  margin 10, errors of 5-40 standard errors) give the checks their power: an estimate of 0,
  or one that misses the collective rule's allowances, fails them;
* what it reports: exactly 0 before the first scaled stage, > 0 once bonds are scaled,
  NaN on the rows a budget-stopped run did not reach, and the warning, which fires for a too
  aggressive run, names the times and a margin whose estimate meets the tolerance;
* checkpoint and resume stay bit for bit, the estimate included; the tolerance does not
  change the run.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from helpers import loose
from scipy import stats

import kinetic
from kinetic import BondScaling, Model, ScalingErrorWarning, simulate_kmc
from kinetic import kmc as kmc_module

FAMILY_ALPHA = 1e-3
REPLICAS = 64
#: chance that one comparison leaves a 2-sigma band by noise alone
OUTSIDE_TWO_SIGMA = float(2.0 * stats.norm.sf(2.0))
AGGRESSIVE = BondScaling(margin=10.0, collective=False)  # the per-bond rule, 10x too fast


def z_threshold(n_comparisons: int) -> float:
    """Bonferroni |z| bound for a family-wise level FAMILY_ALPHA (never below 4)."""
    return max(4.0, float(stats.norm.isf(FAMILY_ALPHA / (2 * max(n_comparisons, 1)))))


def observables(model, density) -> dict[str, np.ndarray]:
    """The estimate's observables on replica densities (R, T, S, K): name -> (R, T, ...)."""
    return {
        "lowest_planes_density": kinetic.lowest_planes_density(model, density, 10),
        "bulk_density": kinetic.bulk_density(model, density),
        "energy": kinetic.energy(model, density),
        "centre_of_mass": kinetic.centre_of_mass(model, density),
    }


#: in a one-species column of fixed mass the bulk density and the energy are functions of
#: the centre of mass: one comparison, not three, when counting the misses of a 2-sigma band
DISTINCT = ("lowest_planes_density", "centre_of_mass")


def calibration(model, fast, exact) -> dict:
    """Per comparison (time x observable x species) the measured difference d = mean(fast) -
    mean(exact), its standard error and the estimate, as excesses in standard errors."""
    a, b = observables(model, fast.replicas), observables(model, exact.replicas)
    out = {"bound": [], "agreement": [], "distinct": [], "resolved": 0.0}
    for name in a:
        d = (a[name].mean(axis=0) - b[name].mean(axis=0)).ravel()
        se = np.sqrt(
            a[name].var(axis=0, ddof=1) / a[name].shape[0]
            + b[name].var(axis=0, ddof=1) / b[name].shape[0]
        ).ravel()
        est = np.asarray(fast.stats[f"scaling_error_{name}"]).ravel()
        moved = se > 0  # t = 0 rows: every replica still at the start
        d, se, est = d[moved], se[moved], est[moved]
        bound = (np.abs(d) - 2.0 * np.abs(est)) / se  # the criterion: <= 2
        out["bound"].append(bound)
        out["agreement"].append((np.abs(d - est) - 0.5 * np.abs(est)) / se)
        if name in DISTINCT:
            out["distinct"].append(bound)
        out["resolved"] = max(out["resolved"], float(np.max(np.abs(est) / se)))
    for key in ("bound", "agreement", "distinct"):
        out[key] = np.concatenate(out[key])
    return out


def assert_calibrated(model, fast, exact, label) -> None:
    """|d| <= 2 |estimate| + 2 se but for as many comparisons as a 2-sigma band misses by
    chance (binomial, level FAMILY_ALPHA); |d| <= 2 |estimate| + z se and |d - estimate| <=
    |estimate| / 2 + z se everywhere (z: Bonferroni over the comparisons)."""
    c = calibration(model, fast, exact)
    limit = z_threshold(c["bound"].size)
    outside = int(np.count_nonzero(c["distinct"] > 2.0))
    allowed = int(stats.binom.isf(FAMILY_ALPHA, c["distinct"].size, OUTSIDE_TWO_SIGMA))
    assert outside <= allowed, (label, outside, allowed, np.sort(c["distinct"])[-5:])
    assert c["bound"].max() <= limit, (label, c["bound"].max(), limit)
    assert c["agreement"].max() <= limit, (label, c["agreement"].max(), limit)


def _ensembles(x, acceleration, *, start=None, n_planes=40, capacity=10, t_end=1e3):
    model = Model.monodisperse(n_planes, x)
    rho = np.full(n_planes, 0.4) if start is None else start
    counts = kmc_module.counts_from_density(model, rho, capacity=capacity)
    times = np.logspace(0, np.log10(t_end), 8)
    kwargs = dict(capacity=capacity, replicas=REPLICAS)
    exact = simulate_kmc(model, counts=counts, times=times, seed=121, **kwargs)
    runs = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScalingErrorWarning)  # the aggressive runs warn
        for label, settings in acceleration.items():
            runs[label] = simulate_kmc(model, counts=counts, times=times, seed=122,
                                       acceleration=settings, **kwargs)  # fmt: skip
    return model, exact, runs


# ============================================================================ calibration
@pytest.mark.parametrize("x", [0.8, 0.3])
def test_the_estimate_is_calibrated_against_the_exact_chain(x):
    """Large x (0.8: a loose column collapsing) and small x (0.3: slow compaction), K = 40,
    L = 10, t = 1 .. 1e3: at the defaults (errors within the noise) and with the per-bond
    rule at margin 10 (errors of tens of standard errors, the estimate must follow them)."""
    model, exact, runs = _ensembles(x, {"default": "bond-scaling", "aggressive": AGGRESSIVE})
    for label, fast in runs.items():
        assert_calibrated(model, fast, exact, (x, label))
    aggressive = calibration(model, runs["aggressive"], exact)
    assert aggressive["resolved"] > 10.0  # the power of the check: a real, resolved error
    assert np.nanmax(runs["aggressive"].stats["scaling_error"]) > 0.05


_GRID = {  # the part-1 grid of tests/test_acceleration.py, and too aggressive variants
    **{f"x={x}": (x, "bond-scaling") for x in (0.05, 0.1, 0.3, 0.5, 0.7, 0.9, 0.95)},
    **{f"x={x} per-bond margin 10": (x, AGGRESSIVE) for x in (0.1, 0.5, 0.9)},
    **{
        f"x={x} margin 3, collective_margin 1": (x, BondScaling(margin=3.0, collective_margin=1.0))
        for x in (0.1, 0.8)
    },
}


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(_GRID))
def test_the_estimate_is_calibrated_on_the_grid(case):
    """The part-1 grid at small size (K = 40, L = 10, t = 1 .. 1e3, 64 replicas each) at the
    defaults, and with the rule made too aggressive in two ways."""
    x, settings = _GRID[case]
    model, exact, runs = _ensembles(x, {case: settings})
    assert_calibrated(model, runs[case], exact, case)


# ============================================================================ what it reports
def test_the_estimate_is_zero_before_scaling_and_positive_after():
    model = Model.monodisperse(20, 0.2)
    times = [0.0, 1.0, 10.0, 1e4, 1e6]
    run = simulate_kmc(model, loose(20, 10), times, capacity=50, replicas=2, seed=3,
                       acceleration="bond-scaling")  # fmt: skip
    s = run.stats
    assert s["scaling_error"].shape == (5,)
    assert s["scaling_error_density"].shape == (5, 1, 20)
    assert s["scaling_error_centre_of_mass"].shape == (5, 1)
    for name in ("lowest_planes_density", "bulk_density", "energy"):
        assert s[f"scaling_error_{name}"].shape == (5,)
    unscaled = s["scaled_bonds"] == 0
    assert unscaled[:2].all() and not unscaled[-1]
    assert np.all(s["scaling_error"][unscaled] == 0.0)  # the same integration, exactly
    assert s["scaling_error"][-1] > 0.0
    # the largest density error is the largest |difference| of any plane (sizes 1)
    assert np.allclose(s["scaling_error"], np.abs(s["scaling_error_density"]).max(axis=(1, 2)))
    assert s["scaling_error_tolerance"] == BondScaling().tolerance
    assert s["scaling_error_margin"] == BondScaling().margin  # within the tolerance
    # what estimate_scaling_error computes without a KMC, from the same whole grains
    alone = kinetic.estimate_scaling_error(model, loose(20, 10), times, capacity=50)
    assert np.array_equal(alone["scaling_error_density"], s["scaling_error_density"])
    exact = simulate_kmc(model, loose(20, 10), times, capacity=50, replicas=2, seed=3)
    assert not any(key.startswith("scaling_error") for key in exact.stats)


def test_a_too_aggressive_run_warns_with_the_times_and_a_margin_that_meets_it():
    model = Model.monodisperse(40, 0.3)
    counts = kmc_module.counts_from_density(model, np.full(40, 0.4), capacity=10)
    times = np.logspace(0, 3, 8)
    with pytest.warns(ScalingErrorWarning, match="exceeds the tolerance 0.005") as caught:
        run = simulate_kmc(model, counts=counts, times=times, capacity=10, replicas=2, seed=5,
                           acceleration=AGGRESSIVE)  # fmt: skip
    error = run.stats["scaling_error"]
    over = times[error > 0.005]
    assert over.size > 0
    message = str(caught[0].message)
    assert f"t = {over[0]:.3g}" in message
    margin = run.stats["scaling_error_margin"]
    assert margin > AGGRESSIVE.margin and f"margin = {margin:g}" in message
    # the margin named meets the tolerance at every time, and half of it does not
    at = {m: kinetic.estimate_scaling_error(
        model, counts=counts, times=times, capacity=10,
        acceleration=BondScaling(margin=m, collective=False))
        for m in (margin, margin / 2)}  # fmt: skip
    assert np.all(at[margin]["scaling_error"] <= 0.005)
    assert np.any(at[margin / 2]["scaling_error"] > 0.005)
    # a looser tolerance: the same run, no warning
    with warnings.catch_warnings():
        warnings.simplefilter("error", ScalingErrorWarning)
        loose_run = simulate_kmc(model, counts=counts, times=times, capacity=10, replicas=2, seed=5,
                                 acceleration=BondScaling(margin=10.0, collective=False,
                                                          tolerance=1.0))  # fmt: skip
    assert np.array_equal(loose_run.replicas, run.replicas)


def test_rows_not_reached_by_every_replica_hold_nan():
    """Under a budget the per-time estimate follows the convention of every per-time stat."""
    estimate = {
        "scaling_error": np.arange(4.0),
        "scaling_error_density": np.ones((4, 1, 3)),
        "scaling_error_margin": 100.0,
    }
    out = kmc_module._reached_rows(estimate, 2, 4)
    assert np.array_equal(out["scaling_error"], [0.0, 1.0, np.nan, np.nan], equal_nan=True)
    assert np.isnan(out["scaling_error_density"][2:]).all()
    assert np.all(out["scaling_error_density"][:2] == 1.0)
    assert out["scaling_error_margin"] == 100.0
    assert np.array_equal(estimate["scaling_error"], np.arange(4.0))  # not modified


def test_the_tolerance_is_validated_and_is_not_part_of_the_checkpoint():
    for bad in (0.0, -1.0, float("inf"), "0.5"):
        with pytest.raises(ValueError, match=r"BondScaling\.tolerance must be"):
            BondScaling(tolerance=bad)
    model = Model.monodisperse(12, 0.3)
    counts = kmc_module.counts_from_density(model, loose(12, 6), capacity=20)
    tables = kinetic.rates.rate_tables(model, 20)
    protocol = kinetic.Protocol.constant(0.3)
    root = np.random.SeedSequence(1)

    def fingerprint(settings):
        return kmc_module._fingerprint(model, counts, 20, 2, "tree", False, np.array([1.0]),
                                       protocol, root, settings, tables)  # fmt: skip

    assert fingerprint(BondScaling(tolerance=0.01)) == fingerprint(BondScaling(tolerance=0.5))
    assert fingerprint(BondScaling(margin=50.0)) != fingerprint(BondScaling())


@pytest.mark.parametrize("kind", ["monodisperse", "bidisperse", "general"])
def test_the_banded_jacobian_is_the_derivative_of_the_scaled_currents(kind, rng):
    """At frozen factors the compiled (built-in functions) or assembled (user functions)
    banded Jacobian equals a central difference of the scaled right-hand side."""
    from helpers import general_model

    from kinetic.scaling_error import _ScaledColumn, _Segment

    model = {
        "monodisperse": lambda: Model.monodisperse(7, 0.4),
        "bidisperse": lambda: Model.bidisperse(7, 0.4, alpha=2.0),
        "general": lambda: general_model(7, 0.4),
    }[kind]()
    segment = _Segment(0.0, 1.0, model.x.copy(), np.array([]), [], [])
    column = _ScaledColumn(model, 20, segment, scaled=True)
    frozen = rng.uniform(0.1, 1.0, model.n_planes - 1)
    column.factors = lambda t, y: frozen
    rho = rng.uniform(0.05, 0.3, (model.n_species, model.n_planes))
    y = np.ascontiguousarray(rho.T).ravel()
    band = column.band
    ab = column.jacobian(0.0, y)
    dense = np.zeros((y.size, y.size))
    for r in range(y.size):
        for c in range(max(0, r - band), min(y.size, r + band + 1)):
            dense[r, c] = ab[band + r - c, c]
    numeric = np.empty_like(dense)
    h = 1e-6
    for c in range(y.size):
        step = np.zeros(y.size)
        step[c] = h
        numeric[:, c] = (column.rhs(0.0, y + step) - column.rhs(0.0, y - step)) / (2 * h)
    assert np.allclose(dense, numeric, atol=1e-7), np.abs(dense - numeric).max()
    # and the right-hand side is the master equation's with the bonds' currents scaled
    up, down = model.currents(rho)
    net = (up - down) * frozen
    expected = np.zeros_like(rho)
    expected[:, :-1] -= net
    expected[:, 1:] += net
    assert np.allclose(column.rhs(0.0, y), np.ascontiguousarray(expected.T).ravel(), atol=1e-14)


def test_an_estimate_that_cannot_be_computed_says_so(monkeypatch):
    from kinetic import scaling_error

    monkeypatch.setattr(scaling_error, "_integrate", lambda *args: None)
    model = Model.monodisperse(12, 0.3)
    with pytest.warns(ScalingErrorWarning, match="could not be estimated"):
        run = simulate_kmc(model, loose(12, 6), [1.0, 10.0], capacity=20, replicas=2, seed=1,
                           acceleration="bond-scaling")  # fmt: skip
    assert np.isnan(run.stats["scaling_error"]).all()
    assert np.isnan(run.stats["scaling_error_margin"])


def test_bad_arguments_of_the_estimate():
    model = Model.monodisperse(6, 0.3)
    with pytest.raises(ValueError, match="acceleration must be 'bond-scaling'"):
        kinetic.estimate_scaling_error(model, loose(6, 3), [1.0], capacity=10, acceleration=None)
    with pytest.raises(ValueError, match="capacity must be"):
        kinetic.estimate_scaling_error(model, loose(6, 3), [1.0], capacity=0)
    with pytest.raises(ValueError, match=r"model must be a kinetic\.Model"):
        kinetic.estimate_scaling_error("model", loose(6, 3), [1.0], capacity=10)
