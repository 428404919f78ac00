"""Every study's figure, drawn from its smoke-size CSVs: it builds without warnings, every axes
has labels in words, no title or label cites a LaTeX label of the paper ("Eq. temp2",
"segfig") or a raw config key ("model.x"), no legend repeats a label, no line is drawn in a
pale colour, and each figure has the panel that shows its study's claim."""

from __future__ import annotations

import re

import matplotlib
import numpy as np
import pytest
from matplotlib.colors import to_rgb
from matplotlib.image import AxesImage

matplotlib.use("Agg")

STUDIES = [
    "annealing",
    "compaction",
    "continuum",
    "kmc_vs_ode",
    "lyapunov",
    "segregation",
    "stationary",
    "sweep",
]
# The paper's LaTeX labels (\label{...}) and how a figure would cite them.
LATEX_LABEL = re.compile(
    r"\b(Eqs?|Fig)\.\s*[A-Za-z]|segfig|temp2|funcmono|dymo|cahn|drho|n-plan|continuum[12]"
)
RAW_KEY = re.compile(r"\b(model|kmc|initial|sweep|times)\.[a-z_]+")
PALE = 0.75  # sRGB luminance above which a line is hard to see on white


def _luminance(colour) -> float:
    r, g, b = to_rgb(colour)
    return 0.2126 * r + 0.7152 * g + 0.0722 * b


@pytest.fixture
def figures(smoke_figures):
    """study -> (list of figures drawn, files written), from the session's smoke runs."""
    return smoke_figures


def _plot_axes(fig):
    """The data axes of a figure (colour bars left out)."""
    return [ax for ax in fig.axes if ax.axison and not hasattr(ax, "_colorbar")]


def _texts(fig) -> list[str]:
    texts = [t.get_text() for t in fig.texts]
    for ax in fig.axes:
        texts += [ax.get_title(), ax.get_xlabel(), ax.get_ylabel()]
        texts += [t.get_text() for t in ax.texts]
        if ax.get_legend() is not None:
            texts += [t.get_text() for t in ax.get_legend().get_texts()]
    return texts


@pytest.mark.parametrize("study", STUDIES)
def test_figure_builds_and_reads(figures, study):
    drawn, files = figures(study)
    assert len(drawn) >= 1
    # one PNG and one PDF per figure drawn
    assert sorted(p.suffix for p in files) == [".pdf"] * len(drawn) + [".png"] * len(drawn)
    assert len({p.stem for p in files}) == len(drawn)
    assert all(p.stat().st_size > 0 for p in files)
    for fig in drawn:
        for ax in _plot_axes(fig):
            twin = any(
                other is not ax and other.get_position().bounds == ax.get_position().bounds
                for other in fig.axes
            )
            assert ax.get_ylabel().strip(), f"{study}: axes without a y label"
            assert twin or ax.get_xlabel().strip(), f"{study}: axes without an x label"
        for text in _texts(fig):
            assert not LATEX_LABEL.search(text), f"{study}: LaTeX label in {text!r}"
            assert not RAW_KEY.search(text), f"{study}: raw config key in {text!r}"


@pytest.mark.parametrize("study", STUDIES)
def test_png_and_pdf_are_written_beside_the_csvs(figures, smoke_run, study):
    _, files = figures(study)
    for ext in ("png", "pdf"):
        path = smoke_run(study) / f"{study}.{ext}"
        assert path in files and path.is_file() and path.stat().st_size > 10_000


@pytest.mark.parametrize("study", STUDIES)
def test_no_legend_repeats_a_label(figures, study):
    for fig in figures(study)[0]:
        legends = [ax.get_legend() for ax in fig.axes] + list(fig.legends)
        for legend in filter(None, legends):
            labels = [t.get_text() for t in legend.get_texts()]
            assert len(labels) == len(set(labels)), f"{study}: repeated legend label {labels}"
        entries = [
            tuple(t.get_text() for t in legend.get_texts()) for legend in filter(None, legends)
        ]
        assert len(entries) == len(set(entries)), f"{study}: one legend drawn twice"


@pytest.mark.parametrize("study", STUDIES)
def test_no_pale_lines_or_colour_maps(figures, study):
    for fig in figures(study)[0]:
        for ax in _plot_axes(fig):
            for line in ax.get_lines():
                visible = line.get_linestyle() not in ("None", "") or line.get_marker() not in (
                    "None", "", None,
                )  # fmt: skip
                if visible:
                    assert _luminance(line.get_color()) < PALE, (
                        f"{study}: pale line {line.get_label()!r} ({line.get_color()})"
                    )
            for mappable in ax.collections + ax.images:
                if mappable.get_array() is not None and mappable.cmap.name != "RdBu_r":
                    assert _luminance(mappable.cmap(1.0)) < PALE, f"{study}: pale colour map"


def _axes_with(fig, word: str):
    return [ax for ax in _plot_axes(fig) if word in ax.get_ylabel() or word in ax.get_title()]


def test_kmc_vs_ode_has_a_z_panel_with_two_sigma_lines(figures):
    (fig,), _ = figures("kmc_vs_ode")
    panels = [ax for ax in _plot_axes(fig) if ax.get_ylabel().startswith("z = ")]
    assert panels
    for ax in panels:
        flat = [np.ravel(line.get_ydata()) for line in ax.get_lines()]
        levels = {round(float(y[0]), 6) for y in flat if y.size and np.all(y == y[0])}
        assert {-2.0, 2.0} <= levels


def test_sweep_shows_z_over_the_grid_in_words(figures):
    (fig,), _ = figures("sweep")
    heat = [ax for ax in _plot_axes(fig) if any(isinstance(i, AxesImage) for i in ax.images)]
    assert heat, "no z heat map"
    assert "gravity ratio" in heat[0].get_xlabel()
    assert "frustration" in heat[0].get_ylabel()


def test_lyapunov_identity_is_a_residual_on_a_log_axis(figures):
    (fig,), _ = figures("lyapunov")
    panels = _axes_with(fig, "dS/dE")
    assert len(panels) == 2
    assert all(ax.get_yscale() == "log" for ax in panels)


def test_annealing_branches_are_distinguishable(figures):
    from kinetic.analysis.annealing import branch_style

    styles = [branch_style(c, d, 3) for c in (1, 2, 3) for d in ("up", "down")]
    keys = {(s["color"], s["ls"], round(s["lw"], 3)) for s in styles}
    assert len(keys) == len(styles)
    assert len({s["label"] for s in styles}) == len(styles)
    (fig,), _ = figures("annealing")
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    for cycle in (1, 2, 3):
        for direction in ("up", "down"):
            assert any(label.startswith(f"cycle {cycle} {direction}") for label in labels)


# --------------------------------------------------------------------------- kmc_vs_ode panels
def _kmc_vs_ode_profiles(n_planes=24, busy=16, capacities=(25, 100), times=(3.0, 300.0)):
    """A profiles.csv-shaped frame: the upper planes empty (sem = 0), as in a real run."""
    import pandas as pd

    rows = []
    rng = np.random.default_rng(7)
    for capacity in capacities:
        for time in times:
            for k in range(n_planes):
                ode = 0.8 * np.exp(-k / 4) if k < busy else 0.0
                sem = 0.01 if k < busy else 0.0
                std = np.sqrt(ode * (1 - ode) / capacity)
                rows.append({
                    "time": time, "plane": k, "capacity": capacity, "ode": ode,
                    "mean": ode + sem * rng.normal(), "sem": sem, "corrected": ode + 0.1 / capacity,
                    "scaled_std": np.sqrt(capacity) * std * (1 + 0.05 * rng.normal()),
                    "theory_scaled_std": np.sqrt(capacity) * std,
                })  # fmt: skip
    return pd.DataFrame(rows)


def test_kmc_vs_ode_plane_panels_span_the_column_with_integer_ticks():
    import matplotlib.pyplot as plt
    from kinetic.analysis import kmc_vs_ode

    profiles = _kmc_vs_ode_profiles()
    fig, axes = plt.subplots(1, 3)
    kmc_vs_ode.deviation_axes(axes[0], profiles, 25)  # only planes 0..15 have sem > 0
    kmc_vs_ode.spread_axes(axes[1], profiles)
    kmc_vs_ode.z_axes(axes[2], profiles.assign(z=0.5))
    for ax in axes:
        low, high = ax.get_xlim()
        assert low <= 0 and high >= 23, f"{ax.get_title()}: planes shown {low}..{high}"
        ticks = [t for t in ax.get_xticks() if low <= t <= high]
        assert len(ticks) >= 3 and all(float(t).is_integer() for t in ticks), ticks
    plt.close(fig)


def test_kmc_vs_ode_spread_legend_shows_each_capacity_in_its_lines_colour():
    import matplotlib.pyplot as plt
    from kinetic.analysis import kmc_vs_ode

    fig, ax = plt.subplots()
    kmc_vs_ode.spread_axes(ax, _kmc_vs_ode_profiles(capacities=(10, 100, 1600)))
    drawn = [line for line in ax.get_lines() if len(np.ravel(line.get_xdata()))]
    lines = [ln for ln in drawn if ln.get_marker() in ("None", "")]
    markers = [ln for ln in drawn if ln.get_linestyle() == "None"]
    theory = {(to_rgb(ln.get_color()), ln.get_linestyle()) for ln in lines}
    points = {(to_rgb(ln.get_color()), ln.get_marker()) for ln in markers}
    handles = ax.get_legend().legend_handles
    for handle in handles:
        colour = to_rgb(handle.get_color())
        assert (colour, handle.get_linestyle()) in theory, f"{handle.get_label()}: no such line"
        assert (colour, handle.get_marker()) in points, f"{handle.get_label()}: no such points"
    assert len(handles) == 3
    plt.close(fig)


def test_largest_abs_z_quantile_matches_simulated_maxima():
    from kinetic.analysis.kmc_vs_ode import max_abs_z_quantile

    rng = np.random.default_rng(20261221)
    draws, n = 40_000, 79
    maxima = np.abs(rng.standard_normal((draws, n))).max(axis=1)
    for q in (0.05, 0.5, 0.95):
        m = max_abs_z_quantile(n, q)
        fraction = np.mean(maxima <= m)
        # binomial standard error of the empirical fraction below the predicted quantile
        assert abs(fraction - q) <= 4 * np.sqrt(q * (1 - q) / draws), (q, m, fraction)
