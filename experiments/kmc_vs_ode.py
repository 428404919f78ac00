"""KMC ensembles against the mean-field master equation and its finite-L theory.

For each plane capacity L the ensemble mean of the particle chain is compared plane by plane
with the ODE started from the KMC's own whole-grain state (``counts_from_density(model,
rho0, capacity=L) / L``), ``z = (mean - ode) / sem``, and with the ODE plus its 1/L correction
from the system-size expansion (:func:`kinetic.linear_noise`, started from the KMC's own grain
counts), ``z_corrected``.  The replicas' spread is compared with the linear-noise standard
deviation (``scaled_std = sqrt(L) std`` against ``theory_scaled_std``).  The ODE's discrepancy
shrinks with L (noise ~ L^{-1/2}, bias ~ L^{-1}); its fitted exponent is written to
``scaling.csv``.  A ``[fluctuations]`` part samples the stationary state and compares its
variances and neighbour covariances with the exact finite-L law (:func:`kinetic.stationary_law`)
and the closed-form Gaussian limit (:func:`kinetic.linear_noise_stationary`).

Outputs: ``profiles.csv`` (time, plane, species, capacity, mean, sem, std, ode, z,
mean_field, correction, corrected, z_corrected, scaled_std, theory_scaled_std, scaled_bias,
scaled_bias_sem, scaled_correction); ``summary.csv`` (per L: max |z|, rms z, rms discrepancy,
the same against the corrected mean, the largest |z| of the replicas' standard deviations
against linear noise with a Gaussian standard error on planes holding >= 2 grains on average,
events, wall time); ``scaling.csv`` (fitted exponents of the rms discrepancies); with
``[fluctuations]``, ``fluctuations.csv`` (capacity, plane, quantity = var | neighbour_cov, all
times L: exact, grand, linear_noise, kmc, kmc_se).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from kinetic import (
    linear_noise,
    linear_noise_stationary,
    solve_master,
    standard_error,
    stationary_law,
    z_score,
)
from kinetic.fits import loglog_slope
from kinetic.kmc import counts_from_density
from kinetic.workflow.config import (
    Algorithm,
    EnsembleConfig,
)
from kinetic.workflow.runs import RunContext
from kinetic.workflow.schema import setting

DESCRIPTION = (
    "KMC ensembles vs the master equation, its 1/L correction and linear noise for several L; "
    "z-scores, 1/L scaling, stationary fluctuations"
)


@dataclass(frozen=True, kw_only=True)
class KmcTable:
    """``[kmc]``: the ensembles compared with the master equation."""

    capacities: tuple[int, ...] = setting((100, 400), "plane capacities L (sites)", ge=1)
    replicas: int = setting(32, "replicas per capacity", ge=2)
    algorithm: Algorithm = setting("tree", "KMC event selection (same law, different speed)")


@dataclass(frozen=True, kw_only=True)
class FluctuationsTable:
    """``[fluctuations]``: stationary variances and neighbour covariances."""

    capacities: tuple[int, ...] = setting((25, 100), "plane capacities L (sites)", ge=1)
    replicas: int = setting(200, "replicas per capacity", ge=2)
    times: tuple[float, ...] = setting(
        (2000.0, 4000.0), "sampling times, after relaxation (pooled)", gt=0.0, increasing=True
    )


@dataclass(frozen=True, kw_only=True)
class Config(EnsembleConfig):
    """The kmc_vs_ode study's config."""

    kmc: KmcTable = setting(factory=KmcTable, doc="KMC ensembles against the ODE")
    fluctuations: FluctuationsTable | None = setting(
        None, "stationary fluctuations against the exact law (monodisperse only)"
    )

    def validate(self) -> None:
        super().validate()
        if self.fluctuations is not None and self.model.kind != "monodisperse":
            raise ValueError("[fluctuations] needs a monodisperse [model]")


def _tidy(values: np.ndarray) -> np.ndarray:
    """(n_times, n_species, n_planes) -> the row order of Trajectory.to_frame()."""
    return np.transpose(values, (1, 0, 2)).ravel()


def run(ctx: RunContext) -> None:
    cfg: Config = ctx.settings
    model = cfg.model.build()
    rho0 = cfg.initial.build(model)
    times = cfg.times.build()
    capacities, replicas, algorithm = cfg.kmc.capacities, cfg.kmc.replicas, cfg.kmc.algorithm
    # the KMC starts from whole grains; its references start from exactly that state (built
    # for every capacity before computing: a capacity too small is refused as bad input)
    start = {
        capacity: counts_from_density(model, rho0, capacity=capacity) for capacity in capacities
    }
    tasks = [f"kmc_L{capacity}" for capacity in capacities]
    if cfg.fluctuations is not None and model.n_species == 1:
        for capacity in cfg.fluctuations.capacities:
            counts_from_density(model, rho0, capacity=capacity)
            tasks.append(f"fluctuations_L{capacity}")
    ctx.plan(tasks)

    parts = []
    for capacity in capacities:
        counts = start[capacity]
        task, part = f"kmc_L{capacity}", f"parts/profiles_L{capacity}.csv"

        def ensemble(task=task, part=part, capacity=capacity, counts=counts):
            kmc = ctx.kmc(
                task, model, counts=counts, times=times, capacity=capacity, replicas=replicas,
                algorithm=algorithm,
            )  # fmt: skip
            frame = kmc.to_frame().rename(columns={"density": "mean"})
            frame.insert(3, "capacity", capacity)
            frame["std"] = _tidy(kmc.replicas.std(axis=0, ddof=1))
            record = {"events": kmc.stats.events, "wall_time": kmc.stats.wall_time,
                      "capacity": capacity, "replicas": replicas}  # fmt: skip
            return {part: frame}, record

        frame = ctx.task(task, ensemble)[part]
        ode = solve_master(
            model, counts / capacity, times, rtol=1e-10, atol=1e-14, top_tolerance=1.0
        )
        frame["ode"] = _tidy(ode.density)
        theory = linear_noise(model, counts=counts, times=times, capacity=capacity)
        frame["mean_field"] = _tidy(theory.mean_field)
        frame["correction"] = _tidy(theory.correction)
        frame["theory_std"] = _tidy(theory.std)
        parts.append(frame)
    profiles = pd.concat(parts, ignore_index=True)
    profiles["corrected"] = profiles["mean_field"] + profiles["correction"]
    # z defined on every plane (also where every replica agrees: kinetic.z_score), NaN from
    # fewer than kinetic.comparison.MIN_REPLICAS_FOR_Z replicas
    resolution = 1.0 / (profiles["capacity"] * replicas)
    mean, sem = profiles["mean"], profiles["sem"]
    profiles["z"] = z_score(mean, profiles["ode"], sem, resolution=resolution, replicas=replicas)
    profiles["z_corrected"] = z_score(
        mean, profiles["corrected"], sem, resolution=resolution, replicas=replicas
    )
    # standard error of a Gaussian sample's standard deviation, sigma / sqrt(2 (R - 1))
    std_se = profiles["theory_std"] / np.sqrt(2.0 * (replicas - 1))
    z_std = z_score(profiles["std"], profiles["theory_std"], std_se, replicas=replicas)
    root = np.sqrt(profiles["capacity"])
    profiles["scaled_std"] = root * profiles["std"]
    profiles["theory_scaled_std"] = root * profiles["theory_std"]
    profiles["scaled_bias"] = profiles["capacity"] * (profiles["mean"] - profiles["ode"])
    profiles["scaled_bias_sem"] = profiles["capacity"] * profiles["sem"]
    profiles["scaled_correction"] = profiles["capacity"] * (profiles["corrected"] - profiles["ode"])
    ctx.write_csv("profiles.csv", profiles.drop(columns=["theory_std"]))

    rows = []
    for capacity, group in profiles.groupby("capacity"):
        record = ctx.info["tasks"][f"kmc_L{capacity}"]
        # the spread is compared where a plane holds a few grains on average
        spread = group[group["mean_field"] * capacity >= 2.0]
        spread_z = z_std[spread.index]
        rows.append({
            "capacity": capacity,
            "max_abs_z": float(group["z"].abs().max()),
            "rms_z": float(np.sqrt(np.mean(group["z"] ** 2))),
            "rms_discrepancy": float(np.sqrt(np.mean((group["mean"] - group["ode"]) ** 2))),
            "max_abs_z_corrected": float(group["z_corrected"].abs().max()),
            "rms_z_corrected": float(np.sqrt(np.mean(group["z_corrected"] ** 2))),
            "rms_discrepancy_corrected": float(
                np.sqrt(np.mean((group["mean"] - group["corrected"]) ** 2))
            ),
            "max_abs_z_std": float(spread_z.abs().max()) if len(spread) else np.nan,
            "events": record["events"],
            "wall_time": record["wall_time"],
        })  # fmt: skip
    summary = pd.DataFrame(rows)
    ctx.write_csv("summary.csv", summary)
    if len(summary) >= 2:
        fits = []
        for quantity in ("rms_discrepancy", "rms_discrepancy_corrected"):
            slope, stderr = loglog_slope(summary["capacity"], summary[quantity])
            fits.append({"quantity": quantity, "exponent": slope, "exponent_sem": stderr})
        ctx.write_csv("scaling.csv", pd.DataFrame(fits))

    if cfg.fluctuations is not None and model.n_species == 1:
        _fluctuations(ctx, model, rho0, cfg.fluctuations, algorithm)


def _fluctuations(ctx: RunContext, model, rho0, table: FluctuationsTable, algorithm) -> None:
    """Stationary variances and neighbour covariances: exact law, linear noise, KMC."""
    capacities, replicas = table.capacities, table.replicas
    times = np.asarray(table.times, dtype=float)
    parts = []
    for capacity in capacities:
        counts = counts_from_density(model, rho0, capacity=capacity)
        grains = int(counts.sum())
        task, part = f"fluctuations_L{capacity}", f"parts/fluctuations_L{capacity}.csv"

        def sample(task=task, part=part, capacity=capacity, counts=counts):
            kmc = ctx.kmc(
                task, model, counts=counts, times=times, capacity=capacity, replicas=replicas,
                algorithm=algorithm,
            )  # fmt: skip
            # the observation times are far apart against the relaxation time: pool them
            samples = kmc.replicas[:, :, 0, :].reshape(-1, model.n_planes)
            dev = samples - samples.mean(axis=0)
            frames = []
            for quantity, values in (("var", dev**2), ("neighbour_cov", dev[:, :-1] * dev[:, 1:])):
                frames.append(pd.DataFrame({
                    "capacity": capacity,
                    "plane": np.arange(values.shape[1]),
                    "quantity": quantity,
                    "kmc": capacity * values.sum(axis=0) / (len(values) - 1),
                    "kmc_se": capacity * standard_error(values),
                }))  # fmt: skip
            record = {"events": kmc.stats.events, "wall_time": kmc.stats.wall_time}
            return {part: pd.concat(frames, ignore_index=True)}, record

        frame = ctx.task(task, sample)[part]
        exact = stationary_law(model, grains, capacity=capacity)
        grand = stationary_law(model, grains, capacity=capacity, ensemble="grand")
        gauss = linear_noise_stationary(model, grains / capacity, capacity=capacity)
        is_var = frame["quantity"] == "var"
        planes = frame["plane"].to_numpy()
        for column, var, cov in (
            ("exact", exact.var[0], exact.neighbour_cov[0]),
            ("grand", grand.var[0], grand.neighbour_cov[0]),
            ("linear_noise", gauss.var[0], gauss.neighbour_cov[0]),
        ):
            frame[column] = capacity * np.where(is_var, var[planes], np.append(cov, np.nan)[planes])
        parts.append(frame)
    columns = ["capacity", "plane", "quantity", "exact", "grand", "linear_noise", "kmc", "kmc_se"]
    ctx.write_csv("fluctuations.csv", pd.concat(parts, ignore_index=True)[columns])
