"""The KMC and its references start from the same whole-grain state (issue: densities that do
not map to whole grains were rounded silently)."""

from __future__ import annotations

import re
import warnings

import numpy as np
import pandas as pd
import pytest

import kinetic
from kinetic import FractionalGrainsWarning, Model, counts_from_density, simulate_kmc
from kinetic.cli import main
from kinetic.workflow.sweep import kmc_inputs

MODEL = Model.monodisperse(6, 0.5)
HALF = np.array([0.5] * 5 + [0.0])  # 2.5 planes' worth of grains


def test_fractional_densities_warn_naming_the_grains_used():
    with pytest.warns(FractionalGrainsWarning) as record:
        run = simulate_kmc(MODEL, HALF, [0.0], capacity=3, seed=1)
    (warning,) = record
    message = str(warning.message)
    # 3 x 0.5 x 5 = 7.5 grains asked for, 8 used (cumulative rounding)
    assert "starts from 8 grains (capacity x density: 7.5)" in message, message
    assert "on 5 plane(s)" in message and "capacity 3" in message
    used = counts_from_density(MODEL, HALF, capacity=3)
    assert used.sum() == 8
    np.testing.assert_array_equal(run.density[0], used / 3)  # it says what it did


def test_strict_grains_refuses_instead():
    with pytest.raises(ValueError, match=re.escape("(strict_grains=True)")):
        simulate_kmc(MODEL, HALF, [0.0], capacity=3, seed=1, strict_grains=True)


@pytest.mark.parametrize(
    ("start", "capacity"),
    [
        ({"counts": counts_from_density(MODEL, HALF, capacity=3)}, 3),  # grain counts
        ({"initial": counts_from_density(MODEL, HALF, capacity=3) / 3}, 3),  # floats, round-off
        ({"initial": HALF}, 4),  # whole grains at L = 4
    ],
)
def test_whole_grains_do_not_warn(start, capacity):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        simulate_kmc(MODEL, times=[0.0], capacity=capacity, seed=1, strict_grains=True, **start)


def test_bidisperse_warning_names_each_species():
    model = Model.bidisperse(6, 0.5, alpha=2.0)
    rho = np.zeros((2, 6))
    rho[0, :3], rho[1, :3] = 0.3, 0.1
    with pytest.warns(FractionalGrainsWarning, match=r"\d+ small grains .* and \d+ big grains"):
        simulate_kmc(model, rho, [0.0], capacity=5, seed=1)


def test_kmc_vs_ode_references_start_from_the_kmc_state(tmp_path):
    """At t = 0 the KMC mean, the ODE and the mean field are the same whole-grain state, at
    a capacity where the configured densities are not whole grains (L rho = 1.5)."""
    config = tmp_path / "c.toml"
    config.write_text(
        'study = "kmc_vs_ode"\n[model]\nn_planes = 6\nx = 0.5\n'
        "[initial]\ndensity = 0.5\nfill = 0.5\n[times]\nvalues = [0.0, 1.0]\n"
        "[kmc]\ncapacities = [3, 5]\nreplicas = 8\n"  # z needs >= 8 replicas
    )
    out = tmp_path / "out"
    assert main(["run", str(config), "-o", str(out), "--no-plot", "--no-progress"]) == 0
    profiles = pd.read_csv(out / "profiles.csv")
    start = profiles[profiles["time"] == 0.0]
    assert len(start) == 2 * 6
    for capacity, group in start.groupby("capacity"):
        expected = counts_from_density(MODEL, np.array([0.5] * 3 + [0.0] * 3), capacity=capacity)[0]
        np.testing.assert_allclose(group["mean"], expected / capacity, rtol=0, atol=1e-15)
        np.testing.assert_allclose(group["ode"], expected / capacity, rtol=0, atol=1e-15)
        np.testing.assert_allclose(group["mean_field"], expected / capacity, atol=1e-15)
        assert np.all(group["z"] == 0.0)


def test_sweep_points_start_from_whole_grains():
    config = {
        "model": {"n_planes": 6, "x": 0.5},
        "initial": {"density": 0.5, "fill": 0.5},
        "times": {"values": [0.0]},
        "kmc": {"capacity": 3},
    }
    model, start, times, protocol, kwargs = kmc_inputs(config)
    np.testing.assert_allclose(start * 3, np.rint(start * 3), atol=1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        run = simulate_kmc(model, start, times, seed=0, protocol=protocol, **kwargs)
    np.testing.assert_allclose(run.density[0], start, atol=1e-15)
    assert kinetic.solve_master(model, start, times).density[0] == pytest.approx(start)
