"""The lyapunov study end to end (smoke size) and the physics in its CSV files.

Smoke parameters: bidisperse, alpha = 2, K = 40, x = 0.5, a mixed block (masses 3 and 1);
KMC at L = 40 and 160, 12 replicas to t = 1e5; dS/dE at x = 0.3, 0.5, 0.7 on 60 planes.
Measured: F falls from 11.02 to F_inf = 8.808; the late excess L (<F> - F_ode) is 14.9 +- 0.9
(L = 40) and 16.9 +- 1.2 (L = 160) against the equipartition estimate 14.9 and 16.6; dS/dE
equals log(1/x) for both species to 1.4e-13 on 20-55 bonds.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest


@pytest.fixture(scope="module")
def outdir(smoke_run):
    return smoke_run("lyapunov")


@pytest.fixture(scope="module")
def frame(outdir):
    return pd.read_csv(outdir / "free_energy.csv")


@pytest.fixture(scope="module")
def summary(outdir):
    return pd.read_csv(outdir / "summary.csv")


def test_free_energy_decreases_along_the_ode(frame, summary):
    ode = frame[frame["source"] == "ode"]
    f, rate, t = ode["F"].to_numpy(), ode["dF_dt"].to_numpy(), ode["time"].to_numpy()
    scale = abs(f[0] - f[-1])
    assert scale > 1.0
    assert np.all(np.diff(f) <= 1e-12 * abs(f[0]))
    assert np.all(rate <= 1e-12)
    # The exact rate integrates to the change of F: trapezoid rule in log t (8 per decade).
    g = t * rate  # dF/d(log t)
    integral = np.concatenate([[0.0], np.cumsum(0.5 * np.diff(np.log(t)) * (g[1:] + g[:-1]))])
    np.testing.assert_allclose(f - f[0], integral, atol=0.02 * scale)
    # F ends at its minimum, the stationary profile's value.
    assert f[-1] == pytest.approx(summary["F_stationary"].iloc[0], abs=1e-9)


def test_kmc_free_energy_follows_the_ode(frame, summary):
    ode = frame[frame["source"] == "ode"].set_index("time")["F"]
    f_inf = summary["F_stationary"].iloc[0]
    kmc = frame[frame["source"] == "kmc"]
    assert sorted(kmc["capacity"].unique()) == sorted(summary["capacity"])
    for capacity, group in kmc.groupby("capacity"):
        reference = ode.loc[group["time"]].to_numpy()
        # F of the ensemble mean: within 4 jackknife sem plus a 5/L allowance for the O(1/L)
        # bias of the mean and the second-order noise term (<F> - F_ode)/replicas.
        tolerance = 4.0 * group["F_of_mean_sem"] + 5.0 / capacity
        assert np.all(np.abs(group["F_of_mean"] - reference) <= tolerance), capacity
        # Every replica conserves both masses, so F >= F_stationary; Jensen: <F> >= F(<rho>).
        assert np.all(group["F_of_mean"] >= f_inf - 1e-9)
        assert np.all(group["F"] >= group["F_of_mean"] - 1e-12)


def test_fluctuation_excess_is_equipartition_over_L(summary):
    # L (<F> - F_ode) at stationarity: ~1/2 per occupied (plane, species) mode.
    for _, row in summary.iterrows():
        measured, predicted = row["excess_mean_F"], row["excess_predicted"]
        assert predicted > 5.0
        assert abs(measured - predicted) <= 3.0 * row["excess_mean_F_sem"] + 0.1 * predicted
    assert summary["excess_predicted"].is_monotonic_increasing  # more tail planes at larger L


def test_entropy_slope_is_log_inverse_x(outdir):
    slopes = pd.read_csv(outdir / "entropy_slope.csv")
    assert set(slopes["species"]) == {"small", "big"}
    assert set(slopes["source"]) == {"stationary", "ode"}
    assert slopes["x"].nunique() >= 2
    np.testing.assert_allclose(slopes["log_inv_x"], np.log(1.0 / slopes["x"]), rtol=1e-12)
    for column in ("dS_dE_mean", "dS_dE_min", "dS_dE_max"):
        np.testing.assert_allclose(slopes[column], slopes["log_inv_x"], atol=1e-9)
    assert (slopes["n_bonds"] >= 10).all()


def test_entropy_slope_becomes_uniform_in_time(outdir):
    series = pd.read_csv(outdir / "entropy_slope_time.csv")
    for _, rows in series.groupby("species"):
        spread = (rows["dS_dE_max"] - rows["dS_dE_min"]).to_numpy()
        assert spread[0] > 1.0  # the initial block is far from equilibrium
        assert spread[-1] < 1e-6
        assert rows["dS_dE_mean"].iloc[-1] == pytest.approx(rows["log_inv_x"].iloc[-1], abs=1e-6)
