import os
import signal

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
os.environ.setdefault("MPLBACKEND", "Agg")

# A job started in the background by a non-interactive shell (as a CI runner may do) inherits
# SIGINT *ignored*; Python then installs no KeyboardInterrupt handler, and neither do the
# processes it starts, so every Ctrl-C test would silently test nothing.  Restore Python's
# handler here: children then start with SIGINT at its default and get it too.
signal.signal(signal.SIGINT, signal.default_int_handler)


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
    from kinetic.workflow.cli import main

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
