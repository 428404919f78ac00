"""The segregation study end to end (smoke size) and the physics in its CSV files.

Smoke parameters: bidisperse, alpha = 2, K = 30 planes, x = 0.5 for both species, a mixed
block (rho^s = 0.3, rho^b = 0.1 on planes 0-8: masses 2.7 and 0.9); KMC L = 60, 24 replicas
to t = 2e5; gravity grid x_small, x_big in {0.2, 0.5, 0.8} on 40 planes.  Measured: stationary
index 0.302 (centres of mass 2.52 small, 5.13 big; rho_0 = 0.697, h0 = 5.90, constant over
planes to 2e-14), the ODE at t = 1e8 equal to it to 2e-15, KMC 0.298 +- 0.009 (its mean sits
~0.7/L below the ODE over seeds: the O(1/L) bias); grid indices from -0.63 (x_s = 0.8,
x_b = 0.2) to +0.68 (x_s = 0.2, x_b = 0.8).

Long-time protocol (smoke): x = 0.15, L = 20; ODE stationary from t ~ 1e8 (index 0.425,
centres 1.38 small, 4.17 big); the chain's stationary mean at L = 20 (linear_noise_stationary)
index 0.389, centres 1.42 and 3.87; the exact chain reached t = 3e5 in its 1 s budget, the
accelerated one 1e12 (1.4e8 events, 8 replicas; its estimated scaling error at most 0.00095);
accelerated - exact there |z| <= 1.9.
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


# ---------------------------------------------------------------- the small-x protocol
# Smoke: x = 0.15 for both species, L = 20, the exact chain for 1 s of wall clock (8
# replicas), the accelerated chain (8 replicas, margin 100, collective_margin 10) to t = 1e12.
LONG_OBSERVABLES = ("segregation_index", "centre_small", "centre_big")
# The chain's mean at capacity L differs from the ODE (L -> infinity) by eps / L: at the
# smoke parameters kinetic.linear_noise gives |eps| <= 6 planes for the centres of mass
# (centre_big, t >= 1e8) and <= 0.8 for the index, independently of the KMC.
LONG_BIAS = {"segregation_index": 0.8, "centre_small": 2.0, "centre_big": 6.0}


@pytest.fixture(scope="module")
def long_time(outdir):
    return pd.read_csv(outdir / "long_time.csv")


@pytest.fixture(scope="module")
def reach(outdir):
    return pd.read_csv(outdir / "kmc_reach.csv").set_index("solver")


def test_long_protocol_columns_and_reach(long_time, reach, summary):
    assert set(long_time["source"]) == {"ode", "kmc", "kmc_accelerated"}
    ode = long_time[long_time["source"] == "ode"]
    assert ode["time"].iloc[-1] == pytest.approx(1e12)
    for source in ("kmc", "kmc_accelerated"):
        rows = long_time[long_time["source"] == source]
        columns = [*LONG_OBSERVABLES, *(f"{k}_sem" for k in LONG_OBSERVABLES)]
        assert np.isfinite(rows[columns].to_numpy(float)).all(), source
        assert (rows[[f"{k}_z" for k in LONG_OBSERVABLES]].notna().all()).all(), source
    fast, exact = reach.loc["kmc_accelerated"], reach.loc["kmc"]
    # The accelerated chain reaches t = 1e12 within the smoke budget, every time observed ...
    assert fast["status"] == "success" and fast["time_reached"] == pytest.approx(1e12)
    assert fast["acceleration"] == "bond-scaling" and fast["guard_trips"] == 0
    accelerated = long_time[long_time["source"] == "kmc_accelerated"]
    np.testing.assert_array_equal(accelerated["time"].to_numpy(), ode["time"].to_numpy())
    # ... the exact one stops where its 1 s budget runs out, decades earlier.
    assert exact["status"].startswith("budget") and exact["time_reached"] < 1e-4 * 1e12
    assert summary["long_accelerated_time_reached"] == fast["time_reached"]
    assert summary["long_kmc_time_reached"] == exact["time_reached"]
    assert exact["events"] > 0 and fast["events"] > 0


def test_long_accelerated_settings_and_scaling_error_estimate(outdir, reach):
    """The accelerated run records the settings its config gives (the smoke block keeps the
    default collective_margin 10; the full run's 400, see the study page) and its own
    scaling-error estimate stays within its tolerance at the smoke size (measured 0.00095)."""
    import json

    fast = reach.loc["kmc_accelerated"]
    assert fast["bond_scaling_margin"] == 100.0
    assert fast["bond_scaling_collective_margin"] == 10.0
    task = json.loads((outdir / "meta.json").read_text())["tasks"]["long_kmc_accelerated"]
    assert task["scaling_error_tolerance"] == fast["bond_scaling_tolerance"]
    assert 0.0 < task["scaling_error_max"] <= task["scaling_error_tolerance"]


def test_long_kmc_follows_the_ode_over_all_decades(long_time, summary):
    """Both chains sit on the ODE within 4 sem plus their O(1/L) bias, at every time reached;
    the accelerated one ends where the stationary state says."""
    capacity = summary["long_capacity"]
    ode = long_time[long_time["source"] == "ode"].set_index("time")
    for source in ("kmc", "kmc_accelerated"):
        rows = long_time[long_time["source"] == source].set_index("time")
        for key in LONG_OBSERVABLES:
            diff = (rows[key] - ode.loc[rows.index, key]).abs()
            tolerance = 4.0 * rows[f"{key}_sem"] + LONG_BIAS[key] / capacity
            assert np.all(diff <= tolerance), (source, key, (diff - tolerance).max())
    # Mixed start, segregated end: big grains rise and small ones sink, in the KMC too.
    fast = long_time[long_time["source"] == "kmc_accelerated"]
    assert abs(fast["segregation_index"].iloc[0]) < 0.02
    assert fast["segregation_index"].iloc[-1] > 0.3
    assert fast["centre_big"].iloc[-1] > fast["centre_big"].iloc[0] - 0.5
    assert fast["centre_small"].iloc[-1] < fast["centre_small"].iloc[0] - 1.0


def test_accelerated_kmc_ends_at_the_finite_l_stationary_state(long_time, summary):
    """Where the ODE has stopped changing (t >= 1e8 at the smoke size), the accelerated chain
    sits on the stationary mean at its L, ODE + correction / L of kinetic.linear_noise_stationary
    (for the centres, linear in the densities, exact to O(1/L^2)), not on the ODE: the late
    rows' average against it, with the average of their sems (an upper bound of the average's
    sem, the rows of one replica being correlated)."""
    ode = long_time[long_time["source"] == "ode"].set_index("time")
    fast = long_time[long_time["source"] == "kmc_accelerated"].set_index("time")
    settled = (ode["segregation_index"] - ode["segregation_index"].iloc[-1]).abs() < 1e-6
    late = fast.loc[settled[settled].index]
    assert len(late) >= 5
    capacity = summary["long_capacity"]
    for key in ("centre_small", "centre_big"):
        mean, sem = late[key].mean(), late[f"{key}_sem"].mean()
        theory = summary[f"long_linear_noise_{key}"]
        assert abs(mean - theory) <= 4.0 * sem, key
        # ... and the O(1/L) shift from the ODE is resolved where it is large (centre_big)
        if key == "centre_big":
            assert abs(mean - ode[key].iloc[-1]) > 3.0 * sem
            assert abs(theory - ode[key].iloc[-1]) * capacity > 3.0
    # the index is not linear in the densities: its mean differs from the index of the mean
    # by O(Var) ~ 1/L, so one more 1/L of slack
    index, sem = late["segregation_index"].mean(), late["segregation_index_sem"].mean()
    theory = summary["long_linear_noise_segregation_index"]
    assert abs(index - theory) <= 4.0 * sem + 1.0 / capacity


def test_scaling_error_is_accelerated_minus_exact_where_both_reach(outdir, long_time, summary):
    """scaling_error.csv is (accelerated - exact) at every time the exact chain reached, with
    the sem of two independent ensembles; the two agree within 4 of it at the smoke size."""
    error = pd.read_csv(outdir / "scaling_error.csv")
    exact = long_time[long_time["source"] == "kmc"].set_index("time")
    fast = long_time[long_time["source"] == "kmc_accelerated"].set_index("time")
    capacity = summary["long_capacity"]
    for key in LONG_OBSERVABLES:
        rows = error[error["observable"] == key].set_index("time")
        np.testing.assert_array_equal(rows.index.to_numpy(), exact.index.to_numpy())
        expected = fast.loc[rows.index, key] - exact[key]
        np.testing.assert_allclose(rows["difference"], expected, rtol=1e-12, atol=1e-15)
        sem = np.sqrt(fast.loc[rows.index, f"{key}_sem"] ** 2 + exact[f"{key}_sem"] ** 2)
        np.testing.assert_allclose(rows["sem"], sem, rtol=1e-12)
        np.testing.assert_allclose(rows["capacity_times_difference"], capacity * expected,
                                   rtol=1e-12, atol=1e-12)  # fmt: skip
        moved = rows["sem"] > 0
        assert np.all(rows.loc[moved, "z"].abs() <= 4.0), key
    z = error["z"].dropna()
    assert summary["long_scaling_error_max_abs_z"] == pytest.approx(z.abs().max())
