"""ColumnTooShortWarning only where a filled top plane means something (issue 13, part 3)."""

import warnings

import numpy as np
import pytest
from helpers import loose

from kinetic import ColumnTooShortWarning, Model, Protocol, solve_master, stationary_profile


def _column_warnings(*args, **kwargs) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        solve_master(*args, **kwargs)
    found = [w for w in caught if issubclass(w.category, ColumnTooShortWarning)]
    assert all(w.filename == __file__ for w in found)  # points at the caller
    return [str(w.message) for w in found]


def test_a_uniform_start_whose_stationary_top_is_tiny_does_not_warn():
    """K = 40, x = 0.6, density 0.2 everywhere: the stationary top plane holds 4.2e-7, below
    top_tolerance = 1e-6, but the start fills it (0.2) and it takes t ~ 1e4 to empty.  The
    early times used to raise the warning."""
    model = Model.monodisperse(40, 0.6)
    rho0 = np.full(40, 0.2)
    stationary_top = stationary_profile(model, rho0.sum())[0, -1]
    assert 1e-7 < stationary_top < 1e-6
    traj = solve_master(model, rho0, np.logspace(-3, 6, 28))  # filterwarnings = error
    assert traj.density[:10, 0, -1].min() > 0.1  # the top plane is full early on
    assert traj.final[0, -1] == pytest.approx(stationary_top, rel=1e-3)
    assert _column_warnings(model, rho0, np.logspace(-3, 6, 28)) == []


def test_a_too_short_column_warns_and_says_by_how_much():
    model = Model.monodisperse(6, 0.9, 1.0)
    rho0 = loose(6, 5, 0.8)
    top = stationary_profile(model, rho0.sum())[0, -1]
    assert top > 0.1
    (message,) = _column_warnings(model, rho0, [1.0, 1e4])
    assert message.startswith(f"the stationary state at x = 0.9 holds volume fraction {top:.3g}")
    assert f"{top / 1e-6:.3g} times top_tolerance = 1e-06" in message
    assert message.endswith("the column is too short, add planes")
    # the warning is the same with a uniform start: its top plane never empties
    (message,) = _column_warnings(model, np.full(6, rho0.sum() / 6), [0.0, 1.0])
    assert f"holds volume fraction {top:.3g}" in message and "reached 0.667 at t = 0" in message


def test_a_bidisperse_column_reports_the_volume_of_its_top_plane():
    model = Model.bidisperse(5, 0.9)
    rho0 = np.zeros((2, 5))
    rho0[:, :4] = [[0.3], [0.15]]
    stationary = stationary_profile(model, tuple(rho0.sum(axis=1)))
    volume = model.volume_fraction(stationary)[-1]
    assert volume > stationary[:, -1].sum()  # big grains fill alpha = 2 sites
    (message,) = _column_warnings(model, rho0, [1e3])
    assert f"holds volume fraction {volume:.3g} on the top plane" in message


def test_a_run_that_ends_with_the_top_plane_still_filled_warns():
    """A tall enough column observed only during the transient of a uniform start."""
    model = Model.monodisperse(40, 0.6)
    rho0 = np.full(40, 0.2)
    top = solve_master(model, rho0, [1.0], top_tolerance=1.0).final[0, -1]
    (message,) = _column_warnings(model, rho0, [1e-3, 1.0])
    assert message.startswith("at the last observation time t = 1 the top plane holds")
    assert f"volume fraction {top:.3g}, {top / 1e-6:.3g} times top_tolerance = 1e-06" in message
    assert "(its stationary value is 4.2e-07)" in message and "observe longer" in message


def test_a_short_column_the_run_has_not_filled_yet_is_silent():
    """The stationary top plane is above the threshold, but the grains never reach it in
    the observed window: the lid has played no part yet."""
    model = Model.monodisperse(15, 0.5, 1.0)
    rho0 = loose(15, 5, 0.6)
    assert stationary_profile(model, rho0.sum())[0, -1] > 1e-6
    traj = solve_master(model, rho0, [1.0, 10.0])  # filterwarnings = error
    assert traj.density[:, 0, -1].max() < 1e-6
    with pytest.warns(ColumnTooShortWarning, match=r"^the stationary state at x = 0\.5"):
        solve_master(model, rho0, [1.0, 1e6])  # later, the grains get there


def test_a_protocol_level_that_fills_the_top_plane_is_reported_after_it_ends():
    """Ramp x = 0.1 -> 0.9 -> 0.1: at 0.9 the grains reach the lid, back at 0.1 they leave it."""
    model = Model.monodisperse(20, 0.1)
    rho0 = loose(20, 10, 0.6)
    protocol = Protocol.ramp([0.1, 0.9], dwell=1e4)
    times = [1e4, 2e4, 3e5]
    traj = solve_master(model, rho0, times, protocol=protocol, top_tolerance=1.0)
    assert traj.density[1, 0, -1] > 1e-3 and traj.final[0, -1] < 1e-6
    (message,) = _column_warnings(model, rho0, times, protocol=protocol)
    assert message.startswith("the stationary state at x = 0.9")
    assert f"reached {traj.density[1, 0, -1]:.3g} at t = 20000" in message


def test_without_a_stationary_state_the_last_time_decides():
    """x = 0: no stationary profile; a full column keeps its top plane filled."""
    model = Model.monodisperse(5, 0.0)
    (message,) = _column_warnings(model, np.array([1.0, 1.0, 1.0, 1.0, 0.5]), [1.0, 10.0])
    assert message.startswith("at the last observation time t = 10 the top plane holds")
    assert "volume fraction 0.5, 5e+05 times top_tolerance = 1e-06" in message
    assert message.endswith(": the column is too short, add planes")
    # a top plane that drains under x = 0 is a transient
    assert _column_warnings(model, np.full(5, 0.3), [1.0, 1e6]) == []


def test_top_tolerance_of_one_disables_the_check():
    model = Model.monodisperse(6, 0.9, 1.0)
    assert _column_warnings(model, loose(6, 5, 0.8), [1e4], top_tolerance=1.0) == []
