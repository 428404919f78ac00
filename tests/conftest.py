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
