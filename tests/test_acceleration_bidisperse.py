"""Bond scaling in columns of several species: the collective allowances of
``kinetic.acceleration.ScalingPlan`` and the accelerated bidisperse chain against the exact one.

The allowance of a bond is the largest of the species' ladders' allowances on the reference
column, over the species that can relax on the reference bond (a positive rate at its occupied
sites).  A species that cannot (a big grain of 2 sites on a bond holding one occupied site) has
no ladder there: before, its "not scaled" (inf) outvoted the others and the top bond of a
packing, which big grains visit, stayed unscaled for the whole run (91 % of the events of the
segregation study's long run in the decade 1e9-1e10).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

import kinetic
from kinetic import BondScaling, Model, simulate_kmc
from kinetic._kernels import bond_scaling as scaling_kernels
from kinetic.acceleration import ScalingPlan
from kinetic.rates import rate_tables

CAPACITY = 20
#: a packing with a dilute top: the bonds hold 34, 28, 18, 7 and 1 occupied sites
PACKING = np.array([0.9, 0.8, 0.6, 0.3, 0.05, 0.0])


def _plan(model: Model, capacity: int = CAPACITY) -> ScalingPlan:
    reference = (np.array([0.0, 1e30]), np.stack([PACKING, PACKING]))
    return ScalingPlan(BondScaling(), rate_tables(model, capacity), capacity, reference)


def _hop_probabilities(model: Model) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(model.x, dtype=float) * np.ones(model.n_species)
    return x / (1 + x), 1 / (1 + x)


def _species_allowances(plan: ScalingPlan, model: Model, age: float) -> np.ndarray:
    """(S, K-1): each species' own ladder allowances on the reference bonds, from the kernel."""
    p_up, p_down = _hop_probabilities(model)
    rate, fire, cap = plan._tables(p_up, p_down)
    bonds = np.rint(CAPACITY * (PACKING[:-1] + PACKING[1:])).astype(int)
    out = np.empty((model.n_species, bonds.size))
    for i in range(model.n_species):
        scaling_kernels.stretch_allowances(
            rate[i, bonds], fire[i, bonds], cap[i, bonds], age, plan.settings.margin,
            plan.settings.collective_margin, out[i],
        )  # fmt: skip
    return out, rate[:, bonds]


def test_a_species_that_cannot_relax_on_a_bond_does_not_veto_its_scaling():
    """The top bond of the packing holds one occupied site: a big grain (2 sites) has no rate
    there, the small grains' ladder scales it.  Its allowance is the small grains' (finite),
    not inf (never scaled: the rule before, which this test fails on); on every bond where
    both species relax it is the larger of the two, as before."""
    model = Model.bidisperse(PACKING.size, 0.15, alpha=2.0)
    plan = _plan(model)
    age = 1e9
    per_species, rates = _species_allowances(plan, model, age)
    assert rates[1, -1] == 0.0 and rates[0, -1] > 0.0  # the big grain cannot relax on top
    assert np.isinf(per_species[1, -1]) and np.isfinite(per_species[0, -1])
    p_up, p_down = _hop_probabilities(model)
    allow = plan.allowances(p_up, p_down, 1.0, age, PACKING.size)
    assert allow[-1] == per_species[0, -1]
    both = (rates > 0).all(axis=0)
    assert both[:-1].all()
    np.testing.assert_array_equal(allow[both], per_species[:, both].max(axis=0))
    # the factor of the top bond holding one big grain (2 sites) is now below 1
    sigma_big = plan.settings.margin / (age * plan.rates(p_up, p_down)[1, 2])
    assert allow[-1] * sigma_big < 1.0


def test_one_species_allowances_are_its_ladder_allowances():
    """One species: the allowances are its own ladder's, inf where it cannot relax (the
    full bottom bond here), exactly as before the several-species rule."""
    packing = PACKING.copy()
    packing[:2] = 1.0  # the bottom bond is full: no hop across it
    model = Model.monodisperse(packing.size, 0.3)
    reference = (np.array([0.0, 1e30]), np.stack([packing, packing]))
    plan = ScalingPlan(BondScaling(), rate_tables(model, CAPACITY), CAPACITY, reference)
    p_up, p_down = _hop_probabilities(model)
    rate, fire, cap = plan._tables(p_up, p_down)
    bonds = np.rint(CAPACITY * (packing[:-1] + packing[1:])).astype(int)
    assert rate[0, bonds[0]] == 0.0
    age = 1e9
    expected = np.empty(bonds.size)
    scaling_kernels.stretch_allowances(
        rate[0, bonds], fire[0, bonds], cap[0, bonds], age, 100.0, 10.0, expected
    )
    allow = plan.allowances(p_up, p_down, 1.0, age, packing.size)
    np.testing.assert_array_equal(allow, expected)
    assert np.isinf(allow[0])


def _observables(model: Model, replicas: np.ndarray) -> dict[str, np.ndarray]:
    centre = kinetic.centre_of_mass(model, replicas)
    return {
        "segregation_index": kinetic.segregation_index(model, replicas),
        "centre_small": centre[..., 0],
        "centre_big": centre[..., 1],
        "bulk_density": kinetic.bulk_density(model, replicas),
    }


def _worst_z(model: Model, fast, exact) -> tuple[float, int]:
    worst, n = 0.0, 0
    a, b = _observables(model, fast.replicas), _observables(model, exact.replicas)
    for key in a:
        se = np.sqrt(a[key].var(axis=0, ddof=1) / a[key].shape[0]
                     + b[key].var(axis=0, ddof=1) / b[key].shape[0])  # fmt: skip
        diff = a[key].mean(axis=0) - b[key].mean(axis=0)
        ok = se > 0
        assert np.all(diff[~ok] == 0), key  # both ensembles identical where no spread
        worst = max(worst, float(np.abs(diff[ok] / se[ok]).max(initial=0.0)))
        n += int(ok.sum())
    return worst, n


def _z_limit(n: int) -> float:
    """Bonferroni |z| bound, family-wise level 1e-3, never below 4."""
    return max(4.0, float(stats.norm.isf(1e-3 / (2 * max(n, 1)))))


def _compacting_block(n_planes: int, fill: int):
    model = Model.bidisperse(n_planes, 0.15, alpha=2.0)
    rho = np.zeros((2, n_planes))
    rho[0, :fill], rho[1, :fill] = 0.3, 0.15
    return model, kinetic.counts_from_density(model, rho, capacity=CAPACITY)


@pytest.mark.parametrize(
    ("n_planes", "fill", "t_end", "replicas"),
    [
        pytest.param(10, 4, 1e6, 64, id="fast"),
        pytest.param(20, 6, 3e6, 128, id="long", marks=pytest.mark.slow),
    ],
)
def test_bidisperse_compaction_matches_the_exact_chain(n_planes, fill, t_end, replicas):
    """The segregation study's long-time protocol in small (a mixed block compacting and
    segregating at x = 0.15, L = 20, big grains rattling on the packing's top bond):
    accelerated and exact ensembles (independent seeds) agree on the segregation index, both
    centres of mass and the bulk density at every time (Bonferroni over all comparisons),
    and the accelerated run makes fewer events."""
    model, counts = _compacting_block(n_planes, fill)
    times = np.logspace(0, np.log10(t_end), 9)
    kwargs = dict(counts=counts, times=times, capacity=CAPACITY, replicas=replicas)
    exact = simulate_kmc(model, seed=7, **kwargs)
    fast = simulate_kmc(model, seed=8, acceleration="bond-scaling", **kwargs)
    worst, n = _worst_z(model, fast, exact)
    assert worst < _z_limit(n), worst
    assert fast.stats["events"] < exact.stats["events"] / 2
