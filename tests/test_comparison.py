"""kinetic.z_score, kinetic.compare and kinetic.standard_error: z defined on every plane."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pandas as pd
import pytest

import kinetic
from kinetic import compare, experiments, standard_error, z_score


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


def test_compare_reads_the_ensembles_size_from_its_typed_stats_not_its_metadata():
    """capacity and replicas come from the run's KMCStats: a trajectory whose metadata lacks
    them (or holds other values) compares exactly as the run does, without a warning."""
    model = kinetic.Model.monodisperse(8, 0.5)
    rho0 = np.array([0.5] * 4 + [0.0] * 4)
    times = [0.0, 1.0, 5.0]
    kmc = kinetic.simulate_kmc(model, rho0, times, capacity=20, replicas=8, seed=4)
    ode = kinetic.solve_master(model, rho0, times, top_tolerance=1.0)
    assert (kmc.stats.capacity, kmc.stats.replicas) == (20, 8)
    frame = compare(kmc, ode)
    assert (frame["sem"] == 0).any() and np.isfinite(frame["z"]).all()  # the resolution is used
    for metadata in (
        {k: v for k, v in kmc.metadata.items() if k not in ("capacity", "replicas")},
        {**kmc.metadata, "capacity": 1, "replicas": 2},  # a count the stats contradict
    ):
        stripped = dataclasses.replace(kmc, metadata=metadata)
        pd.testing.assert_frame_equal(compare(stripped, ode), frame)
    # given explicitly, they are used instead (here: too few replicas, z NaN)
    assert compare(kmc, ode, replicas=4)["z"].isna().all()
    for name in ("capacity", "replicas"):
        with pytest.raises(ValueError, match=f"{name} must be an integer >= 1"):
            compare(kmc, ode, **{name: 0})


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


# ------------------------------------------------------------- round-off and few replicas
def _replicas_equal_to_round_off(values, replicas=16):
    """``replicas`` copies of ``values`` (last axis), every third one a last bit higher: what
    an observable computed from equal states can look like (observed: sem 1.1e-16 at 0.965)."""
    out = np.tile(np.asarray(values, dtype=float), (replicas, 1))
    out[::3] = np.nextafter(out[::3], np.inf)
    return out


def test_replicas_equal_to_round_off_have_a_standard_error_of_exactly_zero():
    samples = _replicas_equal_to_round_off([0.965, 0.37, 101.5475, 1.0, 0.0])
    naive = samples.std(axis=0, ddof=1) / 4.0
    assert np.all(naive[:4] > 0) and np.all(naive[:4] < 1e-13)  # the case: ~1e-17, not 0
    np.testing.assert_array_equal(standard_error(samples), 0.0)

    from kinetic.comparison import ROUND_OFF, standard_error_of_moments
    from kinetic.workflow.sweep.results import Moments

    # the sweep's moments, combined block by block, give 0 too
    blocks = [Moments.of(samples[i : i + 4]) for i in range(0, 16, 4)]
    total = blocks[0]
    for block in blocks[1:]:
        total = total.combine(block)
    np.testing.assert_array_equal(total.sem, 0.0)
    np.testing.assert_array_equal(standard_error_of_moments(16, total.m2, total.mean), 0.0)
    # the bound sits far below one grain: a spread of one grain in one replica is kept,
    # even at L R = 1e11 (one grain of capacity 1e6 in one of 1e5 replicas)
    L, R = 10**6, 10**5
    one_grain = np.full(R, 0.5)
    one_grain[0] += 1.0 / L
    sem = standard_error(one_grain)
    assert sem == pytest.approx(1.0 / (L * R), rel=1e-3) and sem > ROUND_OFF * 0.5


def test_z_of_replicas_equal_to_round_off_uses_the_resolution_not_the_round_off():
    """The issue: kinetic.compare on a 16-replica run gave z = 1.2e12 where every replica held
    the same value.  Now sem = 0 and the one-grain resolution 1/(L R) applies."""
    L, R = 100, 16
    values = np.array([0.37, 1.0, 0.0])
    samples = _replicas_equal_to_round_off(values, R)[:, None, None, :]  # (R, T, S, K)
    kmc = kinetic.Trajectory(
        times=np.array([1.0]), density=samples.mean(axis=0), species=("grain",),
        sem=standard_error(samples), replicas=samples,
    )  # fmt: skip
    reference = values + np.array([0.5, 0.0, 0.0]) / L  # half a grain more in plane 0
    frame = compare(kmc, reference[None, None, :], capacity=L, replicas=R)
    expected = -0.5 / L / np.sqrt(reference[0] / (L * R))  # the Poisson error of 1/(L R)
    np.testing.assert_allclose(frame["z"], [expected, 0.0, 0.0], atol=1e-12)
    # a hand-made ensemble that keeps its size in metadata (before the typed stats): the same
    # frame, with a DeprecationWarning
    old = dataclasses.replace(kmc, metadata={"capacity": L, "replicas": R})
    with pytest.warns(DeprecationWarning, match="capacity and replicas from the ensemble"):
        pd.testing.assert_frame_equal(compare(old, reference[None, None, :]), frame)
    # neither: an unknown count, z NaN (the rule of too few replicas)
    assert compare(kmc, reference[None, None, :])["z"].isna().all()


def test_z_is_nan_from_fewer_than_the_minimum_number_of_replicas():
    from kinetic.comparison import MIN_REPLICAS_FOR_Z

    assert MIN_REPLICAS_FOR_Z == 8
    z = z_score([1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0.5, 0.5, 0.5], replicas=[2, 7, 8])
    assert np.isnan(z[0]) and np.isnan(z[1]) and z[2] == pytest.approx(2.0)
    assert z_score(1.0, 0.0, 0.5) == pytest.approx(2.0)  # replicas not given: not checked
    # compare reads the count from the run's metadata
    model = kinetic.Model.monodisperse(6, 0.5)
    rho0 = np.array([0.5, 0.5, 0.5, 0.0, 0.0, 0.0])
    few = kinetic.simulate_kmc(model, rho0, [1.0], capacity=10, replicas=4, seed=1)
    ode = kinetic.solve_master(model, rho0, [1.0], top_tolerance=1.0)
    frame = compare(few, ode)
    assert frame["z"].isna().all() and (frame["sem"] > 0).any()
    for bad in (-1, 2.5, np.nan):
        with pytest.raises(ValueError, match="replicas must be"):
            z_score(1.0, 0.0, 0.5, replicas=bad)


def _z_columns(frame: pd.DataFrame) -> list[str]:
    """``z``, ``<name>_z``, ``z_<name>`` and ``<a>_z_<b>`` (max_abs_z_std, rms_z, ...)."""
    return [c for c in frame.columns if re.search(r"(^|_)z($|_)", c)]


@pytest.mark.parametrize("study", experiments.STUDIES)
def test_no_round_off_z_in_any_csv_of_a_smoke_run(smoke_run, study):
    """The issue: the compaction smoke run's lowest_planes_density_z reached 1.8e13, a sem of
    1e-16 where every replica held the same value.  No z column of any CSV a study writes
    (parts included) may exceed 1e3: with >= 8 replicas chance does not reach it (3e-19)."""
    worst = {}
    for path in sorted(smoke_run(study).rglob("*.csv")):
        frame = pd.read_csv(path)
        for column in _z_columns(frame):
            values = pd.to_numeric(frame[column], errors="coerce").abs()
            worst[f"{path.name}:{column}"] = values.max()
            assert not (values > 1e3).any(), (path, column, frame.loc[values > 1e3])
    if study in {"kmc_vs_ode", "compaction", "segregation", "sweep"}:  # they write z columns
        assert worst and any(np.isfinite(list(worst.values()))), worst


def _sem_columns(frame: pd.DataFrame) -> list[tuple[str, str]]:
    """(standard error, its mean) column pairs: ``<name>_sem`` and ``<name>_se`` with ``<name>``,
    ``sem`` with ``mean``."""
    pairs = []
    for column in frame.columns:
        match = re.fullmatch(r"(.*?)_?(sem|se)", column)
        if match:
            mean = match.group(1) or "mean"
            if mean in frame.columns:
                pairs.append((column, mean))
    return pairs


@pytest.mark.parametrize("study", experiments.STUDIES)
def test_no_standard_error_of_round_off_in_any_csv_of_a_smoke_run(smoke_run, study):
    """Where every replica holds the same value a written standard error is exactly 0, never
    a few ulps: no ``sem`` of any CSV lies in (0, 2^-30 |mean|].  One grain in one of R
    replicas at capacity L gives a standard error of about 1/(L R), above 2^-30 of a density
    <= 1 for every L R below 1e9, so a standard error there is round-off.  (The z test above
    sees round-off only through rows of >= 8 replicas; this one sees every row, the smoke
    runs' 2-replica rows included.)"""
    checked = 0
    for path in sorted(smoke_run(study).rglob("*.csv")):
        frame = pd.read_csv(path)
        for sem_column, mean_column in _sem_columns(frame):
            sem = pd.to_numeric(frame[sem_column], errors="coerce")
            mean = pd.to_numeric(frame[mean_column], errors="coerce").abs()
            tiny = (sem > 0) & (sem <= 2.0**-30 * mean)
            assert not tiny.any(), (path, sem_column, frame.loc[tiny, [mean_column, sem_column]])
            checked += int(sem.notna().sum())
    if study in {"kmc_vs_ode", "compaction", "segregation", "sweep"}:  # they write sem columns
        assert checked > 0
