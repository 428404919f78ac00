"""Checkpoints and study runs are identified by content: a model's every parameter, user
functions by their code and captured values (never their names), the package version and the
kernel sources; a mismatch is refused with a message naming what changed."""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
import threading

import numpy as np
import pytest

import kinetic
import kinetic._version
from kinetic import Model, UserFunction, simulate_kmc
from kinetic._identity import changes, content_digest
from kinetic._kernels import _cache
from kinetic.workflow.runs import RunContext, run_fingerprint

RHO = np.full(20, 0.4)  # whole grains at the capacities used (10, 50, 60)
TIMES = [1.0, 1e9]


def f(r):
    return r


def g1(r):
    return (1 - r) ** 2


g_one = lambda r: (1 - r) ** 2  # noqa: E731 - the point: two lambdas, one name
g_two = lambda r: (1 - r) ** 3  # noqa: E731
g_one_again = lambda r: (1 - r) ** 2  # noqa: E731 - same code as g_one, another object


def power_mobility(p):
    return lambda r: (1 - r) ** p


TABLE = {"scale": np.array([1.0, 2.0]), "powers": (2, 3), "names": {"a", "b", "c", "d"}}


SCALE = np.array([1.0])
helper = g_one


def scaled_globally(r):
    return SCALE[0] * (1 - r)


def calls_helper(r):
    return helper(r)


def tabled(r):
    """Reads a global dict holding an array, a tuple and a set (whose order varies with
    PYTHONHASHSEED)."""
    return TABLE["scale"][0] * (1 - r) ** TABLE["powers"][len(TABLE["names"]) - 4]


def _checkpoint(tmp_path, model, **kwargs):
    """A checkpoint of ``model`` written before any event: the budget (0 s) stops the run at
    its first pause point."""
    path = tmp_path / "run.pkl"
    options = dict(capacity=50, replicas=2, workers=1, seed=1)
    options.update(kwargs)
    run = simulate_kmc(model, RHO, TIMES, checkpoint=path, max_wall_time=0.0, **options)
    assert run.status.startswith("budget") and path.is_file()
    return path, options


def _resume(model, path, options, **changed):
    return simulate_kmc(
        model, RHO, TIMES, checkpoint=path, max_wall_time=0.0, **{**options, **changed}
    )


# ------------------------------------------------------------------ content digests
def test_two_lambdas_of_one_name_have_different_digests():
    assert g_one.__name__ == g_two.__name__ == "<lambda>"
    assert content_digest(g_one) != content_digest(g_two)
    assert content_digest(g_one) == content_digest(g_one_again)  # by content, not identity


def test_captured_values_enter_the_digest():
    assert content_digest(power_mobility(2)) != content_digest(power_mobility(3))
    assert content_digest(power_mobility(2)) == content_digest(power_mobility(2))
    table = np.array([1.0, 2.0])

    def scaled(r):
        return table[0] * (1 - r)

    before = content_digest(scaled)
    table[0] = 3.0  # a global array the function reads, changed in place
    assert content_digest(scaled) != before

    def with_default(r, p=2.0):
        return (1 - r) ** p

    def with_other_default(r, p=3.0):
        return (1 - r) ** p

    assert content_digest(with_default) != content_digest(with_other_default)


def test_the_globals_a_function_reads_enter_the_digest(monkeypatch):
    before = content_digest(scaled_globally)
    SCALE[0] = 2.0  # a module-level array, changed in place
    try:
        assert content_digest(scaled_globally) != before
    finally:
        SCALE[0] = 1.0
    assert content_digest(scaled_globally) == before
    calling_one = content_digest(calls_helper)
    monkeypatch.setitem(globals(), "helper", g_two)  # the same name, other code
    assert content_digest(calls_helper) != calling_one


def test_nested_code_and_called_functions_enter_the_digest():
    def outer_two(r):
        inner = lambda u: (1 - u) ** 2  # noqa: E731
        return inner(r)

    def outer_three(r):
        inner = lambda u: (1 - u) ** 3  # noqa: E731
        return inner(r)

    assert content_digest(outer_two) != content_digest(outer_three)

    def calls_one(r):
        return g_one(r)

    def calls_two(r):
        return g_two(r)

    assert content_digest(calls_one) != content_digest(calls_two)


def test_a_callable_object_is_identified_by_its_attributes():
    class Power:
        def __init__(self, p):
            self.p = p

        def __call__(self, r):
            return (1 - r) ** self.p

    assert content_digest(Power(2)) != content_digest(Power(3))
    assert content_digest(Power(2)) == content_digest(Power(2))
    assert UserFunction(Power(2)).describe()["fn"] == Power.__qualname__  # no address in it


def test_the_digest_is_the_same_in_another_process():
    """No addresses, no hash randomisation: a checkpoint written by one process is checked
    by another (here with another PYTHONHASHSEED)."""
    code = (
        "import sys; sys.path.insert(0, sys.argv[1]); import test_fingerprint as t; "
        "from kinetic._identity import content_digest as d; "
        "print(d(t.g_one), d(t.power_mobility(2)), d(t.tabled))"
    )
    here = os.path.dirname(__file__)
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    out = subprocess.run(
        [sys.executable, "-c", code, here], capture_output=True, text=True, env=env, check=True
    )
    expected = [
        content_digest(g_one),
        content_digest(power_mobility(2)),
        content_digest(tabled),
    ]
    assert out.stdout.split() == expected


def test_a_function_whose_state_cannot_be_identified_is_refused_by_name(tmp_path):
    lock = threading.Lock()

    def locked(r):
        with lock:
            return (1 - r) ** 2

    with pytest.raises(ValueError, match=r"captured 'lock'.*_thread.lock"):
        content_digest(locked, "mobility g")
    model = Model.general(20, 0.5, f, locked)
    assert model.describe()["g_digest"] is None  # metadata still written
    simulate_kmc(model, RHO, [1.0], capacity=10, seed=0)  # no checkpoint: nothing to check
    with pytest.raises(ValueError, match=r"checkpoint: mobility g.*captured 'lock'"):
        simulate_kmc(model, RHO, [1.0], capacity=10, seed=0, checkpoint=tmp_path / "c.pkl")


# ------------------------------------------------------------------ checkpoints
def test_a_checkpoint_refuses_a_mobility_of_the_same_name_with_other_code(tmp_path):
    """The reported fault: g2 = lambda r: (1 - r) ** 3 resumed a checkpoint of
    g1 = lambda r: (1 - r) ** 2, mixing two models in one ensemble."""
    path, options = _checkpoint(tmp_path, Model.general(20, 0.5, f, g_one))
    with pytest.raises(ValueError, match=r"belongs to a different run: mobility g changed \(code"):
        _resume(Model.general(20, 0.5, f, g_two), path, options)
    # the same code in another object resumes
    resumed = _resume(Model.general(20, 0.5, f, g_one_again), path, options)
    assert resumed.status.startswith("budget")


def test_a_checkpoint_refuses_another_captured_value(tmp_path):
    path, options = _checkpoint(tmp_path, Model.general(20, 0.5, f, power_mobility(2)))
    with pytest.raises(ValueError, match=r"mobility g changed \(code or captured values"):
        _resume(Model.general(20, 0.5, f, power_mobility(3)), path, options)


def test_a_checkpoint_refuses_another_activity(tmp_path):
    path, options = _checkpoint(tmp_path, Model.general(20, 0.5, f, g1))
    with pytest.raises(ValueError, match=r"activity f changed"):
        _resume(Model.general(20, 0.5, lambda r: r**2, g1), path, options)


@pytest.mark.parametrize(
    ("change", "named"),
    [
        ({"model": Model.monodisperse(20, 0.4)}, r"x changed \(0\.5 -> 0\.4\)"),
        ({"model": Model.monodisperse(20, 0.5, alpha=2.0)}, r"mobility g changed"),
        ({"capacity": 60}, r"capacity changed \(50 -> 60\)"),
        ({"seed": 2}, r"seed changed"),
        ({"algorithm": "composition"}, r"algorithm changed"),
    ],
)
def test_a_checkpoint_names_every_part_that_changed(tmp_path, change, named):
    path, options = _checkpoint(tmp_path, Model.monodisperse(20, 0.5))
    model = change.pop("model", Model.monodisperse(20, 0.5))
    with pytest.raises(ValueError, match=named):
        _resume(model, path, options, **change)


def test_a_checkpoint_of_other_kernels_or_another_version_is_refused(tmp_path, monkeypatch):
    model = Model.monodisperse(20, 0.5)
    path, options = _checkpoint(tmp_path, model)
    monkeypatch.setattr(_cache, "SOURCE_DIGEST", "0" * 64)
    with pytest.raises(ValueError, match=r"kernel sources changed"):
        _resume(model, path, options)
    monkeypatch.undo()
    monkeypatch.setattr(kinetic._version, "__version__", "0.0.1")  # its one definition
    with pytest.raises(ValueError, match=r"kinetic version changed \('0\.1\.0' -> '0\.0\.1'\)"):
        _resume(model, path, options)


def test_a_checkpoint_with_an_old_string_fingerprint_is_refused(tmp_path):
    model = Model.monodisperse(20, 0.5)
    path, options = _checkpoint(tmp_path, model)
    saved = pickle.loads(path.read_bytes())
    saved["fingerprint"] = "ab" * 32  # what kinetic wrote before structured fingerprints
    path.write_bytes(pickle.dumps(saved))
    with pytest.raises(ValueError, match=r"fingerprint is from an older kinetic"):
        _resume(model, path, options)


# ------------------------------------------------------------------ study runs
def test_a_study_run_names_what_changed_on_resume(tmp_path, monkeypatch):
    config = {"model": {"x": 0.3, "n_planes": 10}, "times": [1.0, 2.0]}
    RunContext("kmc_vs_ode", config, tmp_path, seed=3).finish("a", files=[])
    changed = {"model": {"x": 0.4, "n_planes": 10}, "times": [1.0, 2.0]}
    with pytest.raises(ValueError, match=r"different run \(config model\.x changed \(0\.3 -> 0\.4"):
        RunContext("kmc_vs_ode", changed, tmp_path, seed=3, resume=True)
    RunContext("kmc_vs_ode", config, tmp_path, seed=3, resume=True)  # the same run resumes
    monkeypatch.setattr("kinetic.workflow.runs.SOURCE_DIGEST", "0" * 64)
    with pytest.raises(ValueError, match=r"kernel sources changed"):
        RunContext("kmc_vs_ode", config, tmp_path, seed=3, resume=True)


def test_a_study_run_with_an_old_string_fingerprint_is_refused(tmp_path):
    config = {"model": {"x": 0.3}}
    progress = tmp_path / "progress.json"
    progress.write_text(json.dumps({"fingerprint": "ab" * 32, "tasks": {}}))
    with pytest.raises(ValueError, match=r"fingerprint is from an older kinetic"):
        RunContext("kmc_vs_ode", config, tmp_path, seed=3, resume=True)


def test_a_run_fingerprint_survives_json():
    fingerprint = run_fingerprint("sweep", {"grid": {"x": (0.1, 0.2)}, "n": np.int64(3)}, 1)
    assert json.loads(json.dumps(fingerprint)) == fingerprint
    assert changes(json.loads(json.dumps(fingerprint)), fingerprint) == []
