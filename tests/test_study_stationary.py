"""The stationary study end to end (smoke size): exact profiles, asymptotics, tail ratio, figure.

The checks use formulas written out here from docs/physics.md ("Stationary states"), not the study's
helpers: ``phi(s) = s / ((1-s) D0 exp(-alpha/(1-s)))`` with ``alpha = 1, D0 = 1`` (the config's).
"""

import numpy as np
import pandas as pd
import pytest

ALPHA, D0 = 1.0, 1.0


@pytest.fixture(scope="module")
def out(smoke_run):
    return smoke_run("stationary")


@pytest.fixture(scope="module")
def profiles(out):
    return pd.read_csv(out / "profiles.csv")


def _log_phi(rho):
    return np.log(rho) - np.log1p(-rho) - np.log(D0) + ALPHA / (1.0 - rho)


def test_outputs_exist(out):
    for name in ("profiles.csv", "tail_ratio.csv", "summary.csv", "meta.json"):
        assert (out / name).is_file(), name
    summary = pd.read_csv(out / "summary.csv")
    assert summary["x"].max() == pytest.approx(0.9)
    assert summary["x"].min() == pytest.approx(1e-16)


def test_exact_mass(profiles):
    for _, group in profiles.groupby("x"):
        mass = group["step"].sum()
        assert mass == pytest.approx(20.5)
        assert abs(group["exact"].sum() - mass) <= 1e-10 * mass


def test_profiles_solve_the_implicit_equation(profiles):
    # log phi(rho_k) + gamma k is the same multiplier lambda on every plane (detailed balance).
    for x, group in profiles.groupby("x"):
        rho = group["exact"].to_numpy()
        k = group["plane"].to_numpy()
        ok = (rho > 1e-250) & (rho < 1.0 - 1e-12)
        lam = _log_phi(rho[ok]) + np.log(1.0 / x) * k[ok]
        assert np.ptp(lam) <= 1e-9 * np.abs(lam).max(), x


def test_tail_ratio_tends_to_x(out):
    ratios = pd.read_csv(out / "tail_ratio.csv")
    assert ratios["reference"].sum() == ratios["x"].nunique()
    dev = ratios["ratio_over_x"] - 1.0
    rho = ratios["density"]
    # Stated tolerance: |rho_{k+1}/(x rho_k) - 1| <= 2 (1 + alpha) rho_k (+ round-off), and the
    # first-order term (1 + alpha)(rho_k - rho_{k+1}) is right up to O(rho_k^2).
    assert np.all(dev.abs() <= 2.0 * (1.0 + ALPHA) * rho + 1e-11)
    assert np.all((dev - ratios["first_order"]).abs() <= 4.0 * rho**2 + 1e-11)
    deep_tail = ratios[rho < 1e-12]
    assert len(deep_tail) > 0
    assert np.all(np.abs(deep_tail["ratio"] / deep_tail["x"] - 1.0) <= 1e-11)


def test_profile_tends_to_the_step(out):
    summary = pd.read_csv(out / "summary.csv").sort_values("x", ascending=False)
    l1 = summary["l1_from_step"].to_numpy()
    assert np.all(np.diff(l1) < 0)  # closer to theta(M - k) at every smaller x
    small = summary[summary["x"] <= 1e-4]
    # The approach is slow, ~ 1/log(1/x): deep planes lack alpha/((M* - k) gamma) each.
    assert np.all((small["gamma"] * small["l1_from_step"]).between(5.0, 9.0))
    assert l1[-1] < 0.25
    assert summary["max_from_step"].iloc[-1] < 0.11


def test_asymptotic_forms_use_the_corrected_m_star(profiles, out):
    summary = pd.read_csv(out / "summary.csv").set_index("x")
    group = profiles[profiles["x"] == 1e-16]
    m_star = summary.loc[1e-16, "m_star"]
    assert 20.0 < m_star < 20.5  # M* = lambda / gamma, not the mass M = 20.5
    k, rho = group["plane"].to_numpy(), group["exact"].to_numpy()
    deep = (k < m_star - 2) & (k >= 0)
    ratio = (1.0 - group["deep_asymptotic"].to_numpy()[deep]) / (1.0 - rho[deep])
    assert np.all(np.abs(ratio - 1.0) < 0.1)
    tail = (k > m_star + 1) & (rho > 1e-250)
    assert tail.sum() >= 3
    # With the prefactor D0 e^{-alpha} the tail form is exact up to O(rho_k).
    np.testing.assert_allclose(group["tail_asymptotic"].to_numpy()[tail], rho[tail], rtol=1e-9)
    assert np.all(np.isnan(group["tail_asymptotic"].to_numpy()[k < m_star]))


# --------------------------------------------------------------------------- the paper's Fig. 1
# Bidisperse mobilities written out (docs/physics.md "Bidisperse model"), alpha = 2, x = 0.82.
def _d_small(rho):
    return (1.0 - rho) * np.exp(-1.0 / (1.0 - rho))


def _d_big(rho):
    return (1.0 - rho) ** 2 * np.exp(-2.0 / (1.0 - rho))


@pytest.fixture(scope="module")
def paper(out):
    frame = pd.read_csv(out / "paper_figure.csv")
    planes = frame[frame["source"] == "stationary"].sort_values("plane")
    return frame, planes, pd.read_csv(out / "paper_figure_summary.csv").iloc[0]


def test_paper_figure_has_the_papers_bottom_plane(paper):
    # the profile was solved from the two masses alone: rho_0 and the ratio must come back
    _, planes, summary = paper
    bottom = planes.iloc[0]
    assert bottom["rho_total"] == pytest.approx(0.9, abs=1e-10)
    assert bottom["rho_big"] / bottom["rho_small"] == pytest.approx(1.5e-3, rel=1e-9)
    assert planes["rho_small"].sum() == pytest.approx(summary["m_small"], rel=1e-10)
    assert planes["rho_big"].sum() == pytest.approx(summary["m_big"], rel=1e-10)
    assert planes["rho_total"].iloc[-1] < 1e-8  # the lid does not matter


def test_paper_figure_planes_balance_every_bond_for_both_species(paper):
    # stationarity: p_up rho^i_k D^i(rho_{k+1}) = p_down rho^i_{k+1} D^i(rho_k) on every bond
    _, planes, _ = paper
    rho = planes["rho_total"].to_numpy()
    busy = rho[1:] > 1e-9
    for column, mobility in (("rho_small", _d_small), ("rho_big", _d_big)):
        n = planes[column].to_numpy()
        up = 0.82 * n[:-1] * mobility(rho[1:])
        down = n[1:] * mobility(rho[:-1])
        np.testing.assert_allclose(up[busy], down[busy], rtol=1e-8)


def test_paper_figure_h0_is_that_of_the_papers_eq13(paper):
    # paper Eq. (13) at rho_0 = 0.9, ratio 1.5e-3, alpha = 2: h0 = e^10 / 0.1 * 1.5e-3 = 330.4,
    # not the 1e3 the text quotes; every plane has rho^b/rho^s = h0 (1-rho) e^{-1/(1-rho)}
    frame, planes, summary = paper
    h0 = np.exp(10.0) / 0.1 * 1.5e-3
    assert summary["h0_eq13"] == pytest.approx(h0, rel=1e-9)
    assert summary["h0"] == pytest.approx(h0, rel=1e-9)
    busy = planes[planes["rho_total"] > 1e-9]
    rho = busy["rho_total"]
    ratio = busy["rho_big"] / busy["rho_small"]
    np.testing.assert_allclose(ratio, h0 * (1 - rho) * np.exp(-1 / (1 - rho)), rtol=1e-8)
    for source, value in (("eq12_h0_eq13", h0), ("eq12_h0_caption", 1e3)):
        curve = frame[frame["source"] == source]
        rho = curve["rho_total"]
        np.testing.assert_allclose(curve["rho_small"] + 2 * curve["rho_big"], rho, rtol=1e-12)
        weight = value * (1 - rho) * np.exp(-1 / (1 - rho))
        np.testing.assert_allclose(curve["rho_big"] / curve["rho_small"], weight, rtol=1e-10)
    assert summary["centre_big"] > summary["centre_small"] + 10  # big grains on top
