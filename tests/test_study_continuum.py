"""The continuum study end to end (smoke size): O(eps^2) collapse on the PDE, F(tau), figure.

Smoke parameters: beta = 2, height = 2, eps = 0.2, 0.1, 0.05 (K = 10, 20, 40 planes), the PDE
on 1200 cells; the discrete model has x = (1 - eps beta/2)/(1 + eps beta/2) and is read at
X = eps (k + 1/2) and t = 2 tau / eps^2.
"""

import numpy as np
import pandas as pd
import pytest


@pytest.fixture(scope="module")
def out(smoke_run):
    return smoke_run("continuum")


def test_profile_error_falls_at_second_order(out):
    conv = pd.read_csv(out / "convergence.csv").sort_values("eps", ascending=False)
    assert conv["eps"].to_list() == pytest.approx([0.2, 0.1, 0.05])
    err = conv["max_error"].to_numpy()
    assert np.all(np.diff(err) < 0)
    assert np.all(err[:-1] / err[1:] > 3.0)  # halving eps divides the error by ~4
    # Measured: errors 4.6e-3, 1.2e-3, 3.0e-4; slope 1.96.
    assert 1.8 < conv["slope"].iloc[0] < 2.2
    assert err[-1] < 5e-4
    np.testing.assert_allclose(np.polyfit(np.log(conv["eps"]), np.log(err), 1)[0],
                               conv["slope"].iloc[0], rtol=1e-12)  # fmt: skip


def test_profiles_start_equal_and_conserve_mass(out):
    profiles = pd.read_csv(out / "profiles.csv")
    start = profiles[profiles["tau"] == 0.0]
    # Both start from u0: point values for the planes, cell averages of a fine grid for the PDE.
    assert np.abs(start["u_discrete"] - start["u_pde"]).max() < 1e-6
    for eps, group in profiles.groupby("eps"):
        mass = group.groupby("tau")["u_discrete"].sum() * eps
        assert np.ptp(mass) <= 1e-10 * mass.iloc[0], eps
    assert profiles["u_discrete"].between(0.0, 1.0).all()


def test_free_energy_never_increases_and_maps_at_second_order(out):
    energy = pd.read_csv(out / "free_energy.csv")
    for (solver, eps), group in energy.groupby(["solver", "eps"]):
        group = group.sort_values("tau")
        F = group["F"].to_numpy()
        assert np.all(np.diff(F) <= 1e-12 * np.abs(F).max()), (solver, eps)
        assert np.all(group["dF_dtau"] <= 1e-12), (solver, eps)
    conv = pd.read_csv(out / "convergence.csv").sort_values("eps", ascending=False)
    assert np.all(np.diff(conv["f_error"]) < 0)
    assert 1.8 < conv["f_slope"].iloc[0] < 2.2
    # The time factor: dF/dtau = (2/eps) dF_K/dt of the master equation matches the PDE's
    # dissipation (paper Eq. (21)) up to O(eps^2); a wrong factor would leave an O(1) mismatch.
    pde = energy[energy["solver"] == "pde"].set_index("tau")["dF_dtau"]
    gaps = []
    for eps in conv["eps"]:
        master = energy[(energy["solver"] == "master") & (energy["eps"] == eps)]
        rate = master.set_index("tau")["dF_dtau"]
        later = rate.index >= 0.01
        gaps.append(np.max(np.abs(rate[later] - pde[later]) / np.abs(pde[later]).max()))
    assert gaps[0] < 0.1 and np.all(np.array(gaps[:-1]) / np.array(gaps[1:]) > 3.0), gaps
