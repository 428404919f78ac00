import os
import signal

import matplotlib
import numpy as np
import pytest
from hypothesis import settings

matplotlib.use("Agg")
os.environ.setdefault("MPLBACKEND", "Agg")

# Property tests draw the same examples on every run (a seed fixed by each test's name), like
# every other statistical test here: a random draw that makes an integration grind must not
# turn one CI run in many red, or make its duration a lottery.  The per-test @settings leave
# this field alone, so they inherit it.
settings.register_profile("kinetic", derandomize=True)
settings.load_profile("kinetic")

# A job started in the background by a non-interactive shell (as a CI runner may do) inherits
# SIGINT *ignored*; Python then installs no KeyboardInterrupt handler, and neither do the
# processes it starts, so every Ctrl-C test would silently test nothing.  Restore Python's
# handler here: children then start with SIGINT at its default and get it too.
signal.signal(signal.SIGINT, signal.default_int_handler)


# Parametrized variants that take several seconds each: a sibling variant of the same test
# keeps its claim in the default suite, and CI runs these too (``-m slow``).  Whole tests
# that are long carry ``@pytest.mark.slow`` where they are defined.
SLOW_VARIANTS = {
    "test_master.py::test_default_tolerance_is_accurate_from_1e_minus_3_to_1e14[rodas4-strong]",
    "test_master.py::test_default_tolerance_is_accurate_from_1e_minus_3_to_1e14[rodas4-bi]",
    "test_master.py::test_mass_is_conserved_and_densities_stay_physical[bi-Radau-taps]",
    "test_master.py::test_mass_is_conserved_and_densities_stay_physical[bi-Radau-ramp]",
    "test_master.py::test_scipy_methods_survive_late_protocol_switches[100000000.0-Radau]",
    "test_master.py::test_scipy_methods_survive_late_protocol_switches[10000000000.0-Radau]",
    "test_acceleration.py::test_the_exact_finite_L_stationary_law_is_kept[monodisperse]",
    "test_resume.py::test_interrupted_run_resumes_bit_for_bit[15]",
    "test_resume.py::test_interrupted_run_resumes_bit_for_bit[2]",
    "test_kmc_composition.py::test_matches_exact_law_of_the_chain[taps]",
    "test_kmc_composition.py::test_matches_exact_law_of_the_chain[general]",
    "test_kmc_composition.py::test_matches_exact_law_of_the_chain[bidisperse]",
    "test_kmc_composition.py::test_same_law_as_tree[taps]",
    "test_kmc_oracle.py::test_reference_long_time_law_matches_product_form[general]",
    "test_kmc_oracle.py::test_reference_long_time_law_matches_product_form[mono_alpha0]",
    "test_kmc_oracle.py::test_reference_matches_exact_transient_law[taps]",
    "test_kmc_oracle.py::test_reference_matches_exact_transient_law[bidisperse_steps]",
    "test_kmc_oracle.py::test_reference_matches_exact_transient_law[custom_overfill]",
    "test_kmc_oracle.py::test_engine_matches_exact_law_and_reference[taps-tree]",
    "test_kmc_oracle.py::test_engine_matches_exact_law_and_reference[taps-rejection]",
    "test_kmc_oracle.py::test_engine_matches_exact_law_and_reference[bidisperse_steps-tree]",
    "test_kmc_oracle.py::test_engine_matches_exact_law_and_reference[bidisperse_steps-rejection]",
    "test_kmc_oracle.py::test_engine_matches_exact_law_and_reference[custom_overfill-rejection]",
    "test_kmc_oracle.py::test_engine_matches_exact_law_and_reference[mono_alpha0-tree]",
    "test_kmc_oracle.py::test_engine_matches_exact_law_and_reference[mono_alpha0-rejection]",
    "test_kmc_oracle.py::test_engine_matches_exact_law_and_reference[mono_alpha1-rejection]",
    "test_kmc_oracle.py::test_engine_matches_exact_law_and_reference[bidisperse-rejection]",
    "test_linear_noise.py::test_exact_transient_law_approaches_the_expansion_like_one_over_l[bidisperse]",
    "test_master.py::test_default_tolerance_is_accurate_from_1e_minus_3_to_1e14[rodas4-mono]",
    "test_master.py::test_scipy_steps_are_the_integrators_accepted_steps[Radau]",
}


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    """Mark :data:`SLOW_VARIANTS` slow (before ``-m`` selects); a listed variant that its
    file no longer has is an error, so the list cannot silently go stale."""
    ids = {item.nodeid.rsplit("/", 1)[-1]: item for item in items}
    functions = {name.split("[")[0] for name in ids}
    whole = not any("::" in arg for arg in config.args)  # no single tests asked for by id
    missing = sorted(v for v in SLOW_VARIANTS if v.split("[")[0] in functions and v not in ids)
    if whole and missing:
        raise pytest.UsageError(f"conftest SLOW_VARIANTS names tests that do not exist: {missing}")
    for name in SLOW_VARIANTS & set(ids):
        ids[name].add_marker(pytest.mark.slow)
    # under pytest-xdist (--dist loadgroup) every test reading a shared smoke run goes to the
    # same process, so each study's smoke run is made once per session, not once per process
    for item in items:
        if {"smoke_run", "smoke_figures"} & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.xdist_group("smoke"))


@pytest.fixture
def rng():
    """A seeded generator: tests draw their randomness from it, never from global state."""
    return np.random.default_rng(20261213)


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory):
    """``smoke_run(study)``: the folder of the study's smoke-size run, run once per session.

    Shared by every test that reads a study's outputs (study tests, figure tests, the CLI's
    end-to-end checks).  Treat it as read-only: a test that resumes, overwrites or deletes
    copies it first (:func:`shutil.copytree`).
    """
    from kinetic.cli import main

    cache: dict[str, object] = {}

    def run(study: str):
        if study not in cache:
            outdir = tmp_path_factory.mktemp(f"smoke_{study}")
            args = ["run", study, "--smoke", "-o", str(outdir), "--no-progress", "--no-plot"]
            assert main(args) == 0
            cache[study] = outdir
        return cache[study]

    return run


@pytest.fixture(scope="session")
def smoke_figures(smoke_run):
    """``smoke_figures(study)``: (the figures drawn, the files written) from the study's
    smoke run, drawn once per session by the study's analysis module."""
    import importlib

    cache: dict[str, tuple] = {}

    def draw(study: str):
        if study not in cache:
            outdir = smoke_run(study)
            module = importlib.import_module(f"kinetic.analysis.{study}")
            drawn = []
            original = module.save

            def capture(fig, stem):
                drawn.append(fig)
                return original(fig, stem)

            module.save = capture
            try:
                files = module.plot(outdir)
            finally:
                module.save = original
            cache[study] = (drawn, files)
        return cache[study]

    return draw
