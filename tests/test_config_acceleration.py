"""One spelling of acceleration in every config table that runs a KMC ensemble.

``acceleration = "bond-scaling"`` plus an optional ``[<table>.bond_scaling]`` sub-table of
kinetic.BondScaling fields: the sweep's ``[kmc]``, compaction's ``[accelerated]`` and
segregation's ``[long.accelerated]``.  The earlier flat spelling (BondScaling fields in the
table itself) is refused naming the sub-table; mixed and unknown keys are refused.
"""

from __future__ import annotations

import copy
import re

import pytest
from kinetic.experiments import config_path, study_module

from kinetic import BondScaling
from kinetic.cli import main
from kinetic.workflow.config import ConfigError, load_settings, read_toml
from kinetic.workflow.schema import parse, render, to_dict

# (study, dotted name of the table that holds the acceleration)
TABLES = [("sweep", "kmc"), ("compaction", "accelerated"), ("segregation", "long.accelerated")]
IDS = [study for study, _ in TABLES]


def shipped(study: str) -> dict:
    raw = read_toml(config_path(study))
    raw.pop("smoke", None)
    return raw


def table_of(node, dotted: str):
    for part in dotted.split("."):
        node = node[part] if isinstance(node, dict) else getattr(node, part)
    return node


def with_table(study: str, dotted: str, keys: dict) -> dict:
    """The study's shipped config with the acceleration table's bond-scaling keys replaced."""
    raw = copy.deepcopy(shipped(study))
    table = table_of(raw, dotted)
    table.pop("bond_scaling", None)
    table.update(copy.deepcopy(keys))
    return raw


def parsed_acceleration(study: str, dotted: str, raw: dict):
    return table_of(parse(study_module(study).Config, raw), dotted).acceleration_settings()


# ------------------------------------------------------------------ the new spelling
@pytest.mark.parametrize(("study", "dotted"), TABLES, ids=IDS)
def test_new_spelling_gives_the_bond_scaling_the_api_takes(study, dotted):
    keys = {
        "acceleration": "bond-scaling",
        "bond_scaling": {"margin": 37.0, "stage_ratio": 1.5, "guard_firings": 50},
    }
    got = parsed_acceleration(study, dotted, with_table(study, dotted, keys))
    assert got == BondScaling(margin=37.0, stage_ratio=1.5, guard_firings=50)


@pytest.mark.parametrize(("study", "dotted"), TABLES, ids=IDS)
def test_without_the_sub_table_the_library_defaults_apply(study, dotted):
    got = parsed_acceleration(
        study, dotted, with_table(study, dotted, {"acceleration": "bond-scaling"})
    )
    assert got == BondScaling()


@pytest.mark.parametrize(("study", "dotted"), TABLES[1:], ids=IDS[1:])
def test_an_accelerated_table_defaults_to_bond_scaling(study, dotted):
    raw = with_table(study, dotted, {})
    del table_of(raw, dotted)["acceleration"]
    assert parsed_acceleration(study, dotted, raw) == BondScaling()


def test_the_sweep_defaults_to_the_exact_chain():
    raw = shipped("sweep")
    assert "acceleration" not in raw["kmc"]
    assert parsed_acceleration("sweep", "kmc", raw) is None


@pytest.mark.parametrize(("study", "dotted"), TABLES[1:], ids=IDS[1:])
def test_shipped_configs_use_the_new_spelling(study, dotted):
    """The shipped full and smoke configs run bond scaling at margin 100, the rest defaults
    (but the segregation study's full long run: collective_margin 400, its study page)."""
    for smoke in (False, True):
        settings = load_settings(config_path(study), study_module(study).Config, smoke=smoke)
        expected = BondScaling(margin=100.0)
        if study == "segregation" and not smoke:
            expected = BondScaling(margin=100.0, collective_margin=400.0)
        assert table_of(settings, dotted).acceleration_settings() == expected


@pytest.mark.parametrize(("study", "dotted"), TABLES, ids=IDS)
def test_show_documents_the_sub_table_and_round_trips(study, dotted):
    keys = {"acceleration": "bond-scaling", "bond_scaling": {"margin": 12.0}}
    settings = parse(study_module(study).Config, with_table(study, dotted, keys))
    text = render(settings)
    assert f"[{dotted}.bond_scaling]" in text and "margin = 12.0" in text
    assert parse(type(settings), to_dict(settings)) == settings


# ------------------------------------------------------------------ refused spellings
@pytest.mark.parametrize(("study", "dotted"), TABLES, ids=IDS)
@pytest.mark.parametrize(
    ("keys", "message"),
    [
        # the earlier flat spelling of [accelerated] / [long.accelerated]
        (
            {"acceleration": "bond-scaling", "margin": 100.0},
            "key 'margin' belongs in the sub-table [{t}.bond_scaling], not in [{t}]",
        ),
        # mixed: the flat key beside the sub-table
        (
            {"acceleration": "bond-scaling", "tolerance": 0.01, "bond_scaling": {"margin": 5.0}},
            "key 'tolerance' belongs in the sub-table [{t}.bond_scaling], not in [{t}]",
        ),
        (
            {"acceleraton": "bond-scaling"},
            "unknown key 'acceleraton' in [{t}]; did you mean 'acceleration'?",
        ),
        (
            {"acceleration": "bond-scaling", "bond_scaling": {"margn": 5.0}},
            "unknown key 'margn' in [{t}.bond_scaling]; did you mean 'margin'?",
        ),
        (
            {"acceleration": "bond-scaling", "bond_scaling": {"margin": -1.0}},
            "[{t}.bond_scaling] margin must be a number > 0",
        ),
        (
            {"acceleration": "bond-scaling", "bond_scaling": {"collective": False}},
            "unknown key 'collective' in [{t}.bond_scaling]",
        ),
    ],
)
def test_wrong_spellings_are_refused_naming_the_key(study, dotted, keys, message):
    with pytest.raises(ConfigError, match=re.escape(message.format(t=dotted))):
        parse(study_module(study).Config, with_table(study, dotted, keys))


@pytest.mark.parametrize(("study", "dotted"), TABLES[1:], ids=IDS[1:])
def test_an_accelerated_table_refuses_the_exact_chain(study, dotted):
    raw = with_table(study, dotted, {"acceleration": "none"})
    with pytest.raises(ConfigError, match=re.escape(f"[{dotted}] acceleration must be one of")):
        parse(study_module(study).Config, raw)


def test_the_sweep_refuses_settings_without_acceleration():
    raw = with_table("sweep", "kmc", {"bond_scaling": {"margin": 5.0}})
    with pytest.raises(ConfigError, match=re.escape("but acceleration = 'none'")):
        parse(study_module("sweep").Config, raw)


def test_the_old_spelling_in_smoke_overrides_is_refused(tmp_path):
    text = config_path("compaction").read_text()
    text = text.replace("[smoke.accelerated]\n", "[smoke.accelerated]\nmargin = 10.0\n")
    path = tmp_path / "old_smoke.toml"
    path.write_text(text)
    message = (
        f"{path}: key 'margin' belongs in the sub-table [smoke.accelerated.bond_scaling], "
        "not in [smoke.accelerated]"
    )
    with pytest.raises(ConfigError, match=re.escape(message)):
        load_settings(path, study_module("compaction").Config)


@pytest.mark.parametrize(("study", "dotted"), TABLES[1:], ids=IDS[1:])
def test_the_cli_refuses_an_old_config_in_one_line(study, dotted, tmp_path, capsys):
    """A config in the earlier spelling (margin written in the table itself): one line, exit 2."""
    text = config_path(study).read_text()
    old = text.replace(f"[{dotted}.bond_scaling]", "")  # margin now falls into [dotted]
    assert old != text
    path = tmp_path / "old.toml"
    path.write_text(old)
    assert main(["run", str(path), "--check"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        f"kinetic: error: {path}: key 'margin' belongs in the sub-table "
        f"[{dotted}.bond_scaling], not in [{dotted}]"
    )
