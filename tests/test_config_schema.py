"""The declared config schema: every built-in config, misspelt keys, wrong types, missing
tables, ``kinetic run --check`` and ``kinetic show``."""

from __future__ import annotations

import copy
import dataclasses
import re
import tomllib
from pathlib import Path
from typing import Literal

import pytest

from kinetic import experiments
from kinetic.cli import main
from kinetic.kmc import ALGORITHMS
from kinetic.workflow.config import Algorithm, ConfigError, load_settings, merge
from kinetic.workflow.schema import parse, setting, to_dict, toml_key, toml_value

STUDIES = experiments.STUDIES


def builtin(name: str) -> dict:
    with experiments.config_path(name).open("rb") as handle:
        return tomllib.load(handle)


def schema_of(name: str):
    return experiments.study_module(name).Config


def write(path: Path, config: dict) -> Path:
    """A TOML file of ``config`` (tables after keys, nested tables dotted)."""
    lines: list[str] = []

    def emit(prefix: str, table: dict) -> None:
        scalars = {k: v for k, v in table.items() if not isinstance(v, dict)}
        if prefix:
            lines.append(f"[{prefix}]")
        lines.extend(f"{toml_key(k)} = {toml_value(v)}" for k, v in scalars.items())
        for key, value in table.items():
            if isinstance(value, dict):
                emit(f"{prefix}.{toml_key(key)}" if prefix else toml_key(key), value)

    emit("", config)
    path.write_text("\n".join(lines) + "\n")
    return path


def leaves(table: dict, prefix: tuple = ()):
    """Every (path, value) of a nested mapping, tables included."""
    for key, value in table.items():
        yield (*prefix, key), value
        if isinstance(value, dict):
            yield from leaves(value, (*prefix, key))


def replaced(config: dict, path: tuple, new_key=None, new_value=None, *, delete=False) -> dict:
    out = copy.deepcopy(config)
    node = out
    for part in path[:-1]:
        node = node[part]
    value = node.pop(path[-1])
    if not delete:
        node[new_key if new_key is not None else path[-1]] = (
            value if new_value is None else new_value
        )
    return out


def misspelt(key: str) -> str:
    return key[:-1] if len(key) > 3 else key + "q"


def where(path: tuple) -> str:
    table = ".".join(path[:-1])
    return f"in [{table}]" if table else "at the top level"


CASES = [(name, path) for name in STUDIES for path, _ in leaves(builtin(name))]


# ------------------------------------------------------------------ built-in configs
@pytest.mark.parametrize("name", STUDIES)
@pytest.mark.parametrize("smoke", [False, True])
def test_builtin_configs_are_valid_and_round_trip(name, smoke):
    settings = load_settings(experiments.config_path(name), schema_of(name), smoke=smoke)
    assert settings.study == name
    assert parse(schema_of(name), to_dict(settings)) == settings


def test_algorithm_choices_are_the_engines():
    assert Algorithm.__args__ == ALGORITHMS


# ------------------------------------------------------------------ the fuzz test
@pytest.mark.parametrize(("name", "path"), CASES, ids=[f"{n}:{'.'.join(p)}" for n, p in CASES])
def test_misspelt_key_is_refused_naming_key_table_file_and_suggestion(tmp_path, name, path):
    grid = len(path) > 1 and path[-2] == "grid"
    if grid:  # a dotted grid key: misspell the key it names
        table, _, leaf = path[-1].rpartition(".")
        bad_key = f"{table}.{misspelt(leaf)}"
        expected = f"\"{bad_key}\": unknown key '{misspelt(leaf)}' in [{table}]"
        suggestion = f"did you mean '{leaf}'?"
    else:
        bad_key = misspelt(path[-1])
        dotted = ".".join((*path[:-1], bad_key))
        is_table = isinstance(_value(builtin(name), path), dict)
        expected = f"[{dotted}]" if is_table else f"'{bad_key}' {where(path)}"
        suggestion = (
            f"did you mean [{'.'.join(path)}]?" if is_table else f"did you mean '{path[-1]}'?"
        )
    file = write(tmp_path / "bad.toml", replaced(builtin(name), path, new_key=bad_key))
    with pytest.raises(ConfigError) as info:
        load_settings(file, schema_of(name), smoke=path[0] == "smoke")
    message = str(info.value)
    assert message.startswith(f"{file}: "), message
    assert expected in message and suggestion in message, message
    assert "\n" not in message


def _value(config: dict, path: tuple):
    for part in path:
        config = config[part]
    return config


def wrong_value(value):
    """A value of the wrong type for ``value``'s key."""
    if isinstance(value, dict):
        return "not a table"
    if isinstance(value, list):
        return {"a": 1}
    if isinstance(value, bool | int | float):
        return "12"  # a number written as a string
    return 3  # a string written as a number


# the study key picks the schema itself (a wrong one: test_cli_check_validates_without_running)
TYPED = [(n, p) for n, p in CASES if p != ("study",)]


@pytest.mark.parametrize(("name", "path"), TYPED, ids=[f"{n}:{'.'.join(p)}" for n, p in TYPED])
def test_wrong_type_is_refused_naming_the_key(tmp_path, name, path):
    config = builtin(name)
    value = _value(config, path)
    bad = replaced(config, path, new_value=wrong_value(value))
    file = write(tmp_path / "bad.toml", bad)
    with pytest.raises(ConfigError) as info:
        load_settings(file, schema_of(name), smoke=path[0] == "smoke")
    message = str(info.value)
    table = ".".join(path[:-1])
    if isinstance(value, dict):
        assert f"[{'.'.join(path)}] must be a table" in message, message
    elif len(path) > 1 and path[-2] == "grid":  # a grid holds arrays of a swept key's values
        assert path[-1] in message and "array" in message, message
    else:
        assert f"{f'[{table}] ' if table else 'the top level '}{path[-1]} must be" in message


@pytest.mark.parametrize("name", STUDIES)
def test_missing_required_tables_are_refused(name):
    schema = schema_of(name)
    config = builtin(name)
    config.pop("smoke", None)
    required = [
        f.name
        for f in dataclasses.fields(schema)
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    assert required, "every study needs at least its model"
    for table in required:
        bad = {k: v for k, v in config.items() if k != table}
        with pytest.raises(ConfigError, match=rf"missing key '{table}' at the top level"):
            parse(schema, bad)


def test_issue_examples_are_refused():
    base = builtin("kmc_vs_ode")
    examples = {
        ("model", "aplha"): "unknown key 'aplha' in [model]; did you mean 'alpha'?",
        ("kmc", "algoritm"): "unknown key 'algoritm' in [kmc]; did you mean 'algorithm'?",
        ("sead",): "unknown key 'sead' at the top level; did you mean 'seed'?",
    }
    for path, message in examples.items():
        bad = merge(base, {path[0]: {path[1]: 1}} if len(path) == 2 else {path[0]: 1})
        bad.pop("smoke")
        with pytest.raises(ConfigError, match=re.escape(message)):
            parse(schema_of("kmc_vs_ode"), bad)
    bad = merge(base, {"kmc": {"replicas": "64"}})
    bad.pop("smoke")
    with pytest.raises(
        ConfigError, match=re.escape("[kmc] replicas must be an integer >= 2, got '64'")
    ):
        parse(schema_of("kmc_vs_ode"), bad)


def test_misspelt_smoke_table_is_refused_even_without_smoke(tmp_path):
    config = builtin("kmc_vs_ode")
    config["smoke"]["kcm"] = config["smoke"].pop("kmc")
    file = write(tmp_path / "c.toml", config)
    for smoke in (False, True):
        with pytest.raises(
            ConfigError, match=re.escape("unknown table [smoke.kcm]; did you mean [smoke.kmc]?")
        ):
            load_settings(file, schema_of("kmc_vs_ode"), smoke=smoke)


# ------------------------------------------------------------------ the schema machinery
@dataclasses.dataclass(frozen=True, kw_only=True)
class _Inner:
    ratio: float = setting(0.5, "a ratio", gt=0.0, le=1.0)


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Outer:
    count: int = setting(doc="a count", ge=1)
    flag: bool = setting(False, "a flag")
    mode: Literal["fast", "slow"] = setting("fast", "a mode")
    values: tuple[float, ...] | None = setting(None, "times", ge=0.0, increasing=True)
    inner: _Inner = setting(factory=_Inner, doc="a sub-table")


@pytest.mark.parametrize(
    ("raw", "message"),
    [
        ({}, "missing key 'count' at the top level: a count"),
        ({"count": True}, "count must be an integer >= 1, got True (a boolean)"),
        ({"count": 2.0}, "count must be an integer >= 1, got 2.0 (a number)"),
        ({"count": 0}, "count must be an integer >= 1, got 0"),
        ({"count": 1, "flag": 1}, "flag must be true or false, got 1 (an integer)"),
        ({"count": 1, "mode": "fats"}, "got 'fats' (a string); did you mean 'fast'?"),
        ({"count": 1, "values": 1.0}, "values must be an array, got 1.0"),
        ({"count": 1, "values": []}, "values must be a non-empty array"),
        ({"count": 1, "values": [2.0, 1.0]}, "values must be strictly increasing"),
        ({"count": 1, "values": [1.0, -1.0]}, "values[1] must be a number >= 0, got -1.0"),
        ({"count": 1, "values": [1.0, "2"]}, "values[1] must be a number >= 0, got '2'"),
        ({"count": 1, "inner": {"ratio": 0.0}}, "[inner] ratio must be a number > 0 and <= 1"),
        ({"count": 1, "inner": {"ratio": float("nan")}}, "[inner] ratio must be a number"),
        ({"count": 1, "inner": 3}, "[inner] must be a table, got 3"),
        ({"count": 1, "iner": {}}, "unknown table [iner]; did you mean [inner]?"),
        (
            {"count": 1, "inner": {"ratoi": 1}},
            "unknown key 'ratoi' in [inner]; did you mean 'ratio'?",
        ),
        ({"count": 1, "zzz": 1}, "unknown key 'zzz' at the top level; allowed: count, flag"),
    ],
)
def test_parse_refuses_in_one_line(raw, message):
    with pytest.raises(ConfigError) as info:
        parse(_Outer, raw)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_parse_accepts_integers_for_floats_and_fills_defaults():
    table = parse(_Outer, {"count": 3, "values": [0, 1], "inner": {"ratio": 1}})
    assert table == _Outer(count=3, values=(0.0, 1.0), inner=_Inner(ratio=1.0))
    assert isinstance(table.values[0], float) and isinstance(table.inner.ratio, float)
    assert to_dict(table) == {
        "count": 3, "flag": False, "mode": "fast", "values": [0.0, 1.0], "inner": {"ratio": 1.0}
    }  # fmt: skip


def test_partial_parse_checks_only_what_is_given():
    assert parse(_Outer, {"inner": {"ratio": 0.2}}, "smoke", partial=True) == {
        "inner": {"ratio": 0.2}
    }
    with pytest.raises(ConfigError, match=re.escape("unknown key 'cnt' in [smoke]")):
        parse(_Outer, {"cnt": 1}, "smoke", partial=True)


# ------------------------------------------------------------------ the command line
def test_cli_check_validates_without_running(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", "compaction", "--check", "--smoke", "-o", str(out)]) == 0
    assert "valid 'compaction' config" in capsys.readouterr().out
    assert not out.exists()
    config = builtin("compaction")
    config["kmc"]["budjet"] = 5.0
    file = write(tmp_path / "bad.toml", config)
    assert main(["run", str(file), "--check", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "did you mean 'budget'?" in err and str(file) in err
    assert not out.exists()
    config = builtin("compaction")
    config["study"] = "compactoin"
    file = write(tmp_path / "study.toml", config)
    assert main(["run", str(file), "--check"]) == 2
    assert "unknown study 'compactoin'; did you mean 'compaction'?" in capsys.readouterr().err


@pytest.mark.parametrize("name", STUDIES)
def test_show_prints_a_complete_commented_config_that_round_trips(tmp_path, capsys, name):
    assert main(["show", name]) == 0
    text = capsys.readouterr().out
    shown = tomllib.loads(text)  # valid TOML
    file = tmp_path / f"{name}.toml"
    file.write_text(text)
    assert main(["run", str(file), "--check", "--smoke"]) == 0
    capsys.readouterr()
    for smoke in (False, True):
        assert load_settings(file, schema_of(name), smoke=smoke) == load_settings(
            experiments.config_path(name), schema_of(name), smoke=smoke
        )
    assert shown.get("smoke", {}) == builtin(name).get("smoke", {})
    # every key of the full config is there, documented by the comment line above it
    lines = text.splitlines()
    full = to_dict(load_settings(file, schema_of(name)))
    for path, value in leaves(full):
        if isinstance(value, dict) or path[-2:-1] == ("grid",):
            continue
        key = f"{path[-1]} = "
        index = next(
            i
            for i, line in enumerate(lines)
            if line.startswith(key) and i > _table_line(lines, path)
        )
        assert lines[index - 1].startswith("# ") and len(lines[index - 1]) > 4, (path, text)


def _table_line(lines: list[str], path: tuple) -> int:
    if len(path) == 1:
        return -1
    header = f"[{'.'.join(path[:-1])}]"
    return next(i for i, line in enumerate(lines) if line.split("   #")[0].strip() == header)


def test_show_unknown_study_is_one_line(capsys):
    assert main(["show", "compactoin"]) == 2
    assert "unknown study 'compactoin'; did you mean 'compaction'?" in capsys.readouterr().err


def test_an_unknown_study_name_gets_the_nearest_built_in_one(capsys, tmp_path):
    assert main(["run", "kmc_vs_od", "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "did you mean 'kmc_vs_ode'?" in err
    assert not (tmp_path / "out").exists()
    assert main(["run", "zzzz", "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "did you mean" not in err and "built-in studies: kmc_vs_ode, compaction" in err


def test_the_bond_scaling_table_is_made_from_bond_scaling_itself():
    """One definition: every field of kinetic.BondScaling (but ``collective``) is a key of
    [kmc.bond_scaling] with the same default, doc and range."""
    from kinetic import BondScaling
    from kinetic.workflow.config import BondScalingTable

    library = {f.name: f for f in dataclasses.fields(BondScaling)}
    table = {f.name: f for f in dataclasses.fields(BondScalingTable)}
    assert set(table) == set(library) - {"collective"}
    for name, field in table.items():
        assert field.default == library[name].default, name
        assert dict(field.metadata) == dict(library[name].metadata), name
    assert BondScalingTable(margin=30.0).build() == BondScaling(margin=30.0)
    with pytest.raises(ConfigError, match="margin"):
        parse(BondScalingTable, {"margin": 0.0}, "kmc.bond_scaling")
