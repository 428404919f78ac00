"""kinetic.z_score, kinetic.compare and kinetic.standard_error: z defined on every plane."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import kinetic
from kinetic import compare, standard_error, z_score


def test_z_is_the_ratio_where_the_standard_error_is_positive():
    z = z_score([1.0, 2.0], [0.5, 2.5], [0.25, 0.5])
    np.testing.assert_allclose(z, [2.0, -1.0])


def test_sem_zero_without_resolution_is_zero_or_infinite_never_a_warning():
    z = z_score([0.0, 0.3, 0.3, 0.1], [0.0, 0.3 + 1e-17, 0.2, 0.2], [0.0, 0.0, 0.0, 0.0])
    assert z[0] == 0.0 and z[1] == 0.0  # equal, to round-off
    assert z[2] == np.inf and z[3] == -np.inf  # a discrepancy no sampling noise explains


def test_sem_zero_uses_the_poisson_error_of_the_ensembles_resolution():
    L, R = 1000, 8
    r = 1.0 / (L * R)
    # the ODE puts 1e-12 of a density in a plane every replica left empty: z ~ 0
    tiny = z_score(0.0, 1e-12, 0.0, resolution=r)
    assert tiny == pytest.approx(-np.sqrt(1e-12 / r)) and abs(tiny) < 1e-3
    # 100 grains expected over all replicas and none seen: ten standard errors
    assert z_score(0.0, 100 * r, 0.0, resolution=r) == pytest.approx(-10.0)
    # one grain expected over all replicas and none seen: one standard error
    assert z_score(0.0, r, 0.0, resolution=r) == pytest.approx(-1.0)
    # a positive sem is used as it is, whatever the resolution
    assert z_score(0.5, 0.4, 0.05, resolution=r) == pytest.approx(2.0)


def test_nan_sem_gives_nan_and_series_keep_their_index():
    assert np.isnan(z_score(1.0, 0.0, np.nan))
    mean = pd.Series([1.0, 2.0], index=[5, 7])
    z = z_score(mean, pd.Series([0.0, 2.0], index=[5, 7]), pd.Series([0.5, 0.0], index=[5, 7]))
    assert isinstance(z, pd.Series) and list(z.index) == [5, 7]
    assert z.tolist() == [2.0, 0.0]


@pytest.mark.parametrize("bad", [-1.0, np.inf, np.nan])
def test_bad_resolution_is_refused(bad):
    with pytest.raises(ValueError, match="resolution must be"):
        z_score(0.0, 0.0, 0.0, resolution=bad)


def test_standard_error():
    samples = np.array([[1.0, 2.0], [3.0, 2.0], [5.0, 2.0]])
    np.testing.assert_allclose(standard_error(samples), [2.0 / np.sqrt(3), 0.0])
    assert np.isnan(standard_error(samples[:1])).all()


def test_compare_defines_z_on_every_plane_of_a_real_run():
    """The README's comparison: empty planes and the exact start have sem = 0."""
    model = kinetic.Model.monodisperse(20, 0.5)
    rho0 = np.zeros(20)
    rho0[:10] = 0.5
    times = [0.0, 1.0, 10.0, 100.0]
    kmc = kinetic.simulate_kmc(model, rho0, times, capacity=200, replicas=32, seed=3)
    ode = kinetic.solve_master(model, rho0, times, top_tolerance=1.0)
    frame = compare(kmc, ode)
    assert list(frame.columns) == ["time", "plane", "species", "mean", "sem", "reference", "z"]
    assert (frame["sem"] == 0).any()  # the case the helper exists for
    assert np.isfinite(frame["z"]).all()
    assert (frame.loc[frame["time"] == 0.0, "z"] == 0.0).all()  # the same start
    busy = frame["sem"] > 0
    np.testing.assert_allclose(
        frame.loc[busy, "z"], ((frame["mean"] - frame["reference"]) / frame["sem"])[busy]
    )
    assert frame["z"].abs().max() < 6.0  # no gross outlier among 80 planes and times


def test_compare_refuses_a_mismatched_reference():
    model = kinetic.Model.monodisperse(6, 0.5)
    rho0 = np.array([0.5, 0.5, 0.5, 0.0, 0.0, 0.0])
    kmc = kinetic.simulate_kmc(model, rho0, [1.0], capacity=10, replicas=2, seed=1)
    with pytest.raises(ValueError, match="shape"):
        compare(kmc, np.zeros((1, 1, 5)))
    ode = kinetic.solve_master(model, rho0, [2.0], top_tolerance=1.0)
    with pytest.raises(ValueError, match="times"):
        compare(kmc, ode)
    with pytest.raises(ValueError, match="sem"):
        compare(ode, ode)
