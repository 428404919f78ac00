"""The segregation study end to end (smoke size) and the physics in its CSV files.

Smoke parameters: bidisperse, alpha = 2, K = 30 planes, x = 0.5 for both species, a mixed
block (rho^s = 0.3, rho^b = 0.1 on planes 0-8: masses 2.7 and 0.9); KMC L = 60, 24 replicas
to t = 2e5; gravity grid x_small, x_big in {0.2, 0.5, 0.8} on 40 planes.  Measured: stationary
index 0.302 (centres of mass 2.52 small, 5.13 big; rho_0 = 0.697, h0 = 5.90, constant over
planes to 2e-14), the ODE at t = 1e8 equal to it to 2e-15, KMC 0.298 +- 0.009 (its mean sits
~0.7/L below the ODE over seeds: the O(1/L) bias); grid indices from -0.63 (x_s = 0.8,
x_b = 0.2) to +0.68 (x_s = 0.2, x_b = 0.8).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

ALPHA = 2.0


@pytest.fixture(scope="module")
def outdir(smoke_run):
    return smoke_run("segregation")


@pytest.fixture(scope="module")
def summary(outdir):
    return pd.read_csv(outdir / "summary.csv").iloc[0]


@pytest.fixture(scope="module")
def profiles(outdir):
    return pd.read_csv(outdir / "profiles.csv")


def test_big_grains_end_on_top_at_equal_gravity(summary):
    # x_big = x_small: the Brazil-nut effect of paper Fig. 1.
    assert summary["stationary_index"] > 0.1
    assert summary["stationary_centre_big"] > summary["stationary_centre_small"] + 1.0
    # The master equation's long-time state is the stationary profile (F has one minimum).
    assert summary["ode_max_abs_deviation"] < 1e-8
    assert summary["ode_final_index"] == pytest.approx(summary["stationary_index"], abs=1e-8)


def test_stationary_profile_is_eq_solution(profiles, summary):
    # rho^b_k / rho^s_k = h0 h(rho_k), h = (1-rho)^(alpha-1) exp(-(alpha-1)/(1-rho)): one h0
    # for every plane (written here independently of the package).
    st = profiles[profiles["source"] == "stationary"]
    st = st[(st["rho_small"] > 1e-200) & (st["rho_big"] > 1e-200)]
    rho = st["rho_total"].to_numpy()
    h = (1 - rho) ** (ALPHA - 1) * np.exp(-(ALPHA - 1) / (1 - rho))
    ratio = st["rho_big"].to_numpy() / st["rho_small"].to_numpy() / h
    np.testing.assert_allclose(ratio, summary["h0"], rtol=1e-8)
    np.testing.assert_allclose(rho, st["rho_small"] + ALPHA * st["rho_big"], rtol=1e-12)
    # Small grains fill the dense bottom, big grains the dilute top.
    bottom, top = st.iloc[0], st[st["rho_total"] > 1e-3].iloc[-1]
    assert bottom["rho_small"] > ALPHA * bottom["rho_big"]
    assert ALPHA * top["rho_big"] > top["rho_small"]
    # The curve of paper Eq. (12) passes through the plane values.
    curve = profiles[profiles["source"] == "solution"].sort_values("rho_total")
    inside = rho > curve["rho_total"].min()
    np.testing.assert_allclose(
        np.interp(rho[inside], curve["rho_total"], curve["rho_big"]),
        st["rho_big"].to_numpy()[inside],
        atol=2e-4,
    )


def test_kmc_profile_matches_master_equation(profiles, summary):
    capacity = summary["kmc_capacity"]
    ode = profiles[profiles["source"] == "ode"].set_index("plane")
    kmc = profiles[profiles["source"] == "kmc"].set_index("plane")
    # Integer grains: both species' masses are conserved exactly.
    assert kmc["rho_small"].sum() == pytest.approx(summary["m_small"], abs=1e-9)
    assert kmc["rho_big"].sum() == pytest.approx(summary["m_big"], abs=1e-9)
    for column in ("rho_total", "rho_small", "rho_big"):
        sem = kmc[f"{column}_sem"]
        diff = (kmc[column] - ode[column]).abs()
        # 4 sem of noise plus the O(1/L) bias of the mean.
        assert np.all(diff <= 4.0 * sem + 1.0 / capacity), column
        z = diff[sem > 0] / sem[sem > 0]
        assert np.sqrt(np.mean(z**2)) < 2.0, column  # ~1 expected


def test_index_in_time(outdir, summary):
    series = pd.read_csv(outdir / "segregation_time.csv")
    ode = series[series["source"] == "ode"].set_index("time")["segregation_index"]
    kmc = series[series["source"] == "kmc"].set_index("time")
    assert abs(ode.iloc[0]) < 0.01  # a mixed start
    assert ode.iloc[-1] == pytest.approx(summary["stationary_index"], abs=1e-8)
    reference = ode.loc[kmc.index]
    tolerance = 4.0 * kmc["sem"] + 1.0 / summary["kmc_capacity"]
    assert np.all((kmc["segregation_index"] - reference).abs() <= tolerance)
    assert kmc["segregation_index"].iloc[-1] > 0.5 * summary["stationary_index"]


def test_gravity_grid_has_both_signs(outdir):
    grid = pd.read_csv(outdir / "gravity_grid.csv")
    assert (grid["segregation_index"] > 0).any() and (grid["segregation_index"] < 0).any()
    assert (grid["big_on_top"] == (grid["segregation_index"] > 0)).all()
    equal = grid[np.isclose(grid["x_small"], grid["x_big"])]
    assert len(equal) >= 2 and (equal["segregation_index"] > 0).all()
    # Hotter big grains rise, hotter small grains rise and push the big ones down.
    table = grid.pivot(index="x_small", columns="x_big", values="segregation_index")
    assert np.all(np.diff(table.to_numpy(), axis=1) > 0)
    assert np.all(np.diff(table.to_numpy(), axis=0) < 0)
    assert (grid["top_volume"] < 1e-3).all()  # the lid is irrelevant


def test_kmc_z_is_the_discrepancy_from_the_ode_in_standard_errors(outdir, summary):
    """segregation_time.csv's z (KMC rows) is (KMC - ODE at that time) / sem, and the
    summary's kmc_final_index_z is its last value; the smoke KMC is consistent with the ODE
    within its O(1/L) bias."""
    series = pd.read_csv(outdir / "segregation_time.csv")
    ode = series[series["source"] == "ode"].set_index("time")["segregation_index"]
    kmc = series[series["source"] == "kmc"].set_index("time")
    assert series.loc[series["source"] == "ode", "z"].isna().all()
    expected = (kmc["segregation_index"] - ode.loc[kmc.index]) / kmc["sem"]
    moved = kmc["sem"] > 0
    np.testing.assert_allclose(kmc.loc[moved, "z"], expected[moved], rtol=1e-12)
    assert summary["kmc_final_index_z"] == pytest.approx(kmc["z"].iloc[-1], rel=1e-12)
    bias = 1.0 / (summary["kmc_capacity"] * kmc["sem"][moved])  # 1/L in standard errors
    assert np.all(kmc.loc[moved, "z"].abs() <= 4.0 + bias)
