"""`safepi schema`: the JSON Schema of problem files, generated from the parser's definitions, accepts every file
of problems/ and agrees with the strict parser on valid and invalid files."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import jsonschema
import pytest
import yaml
from typer.testing import CliRunner

from safepi_cli.cli import app
from safepi_cli.errors import InputError
from safepi_cli.schema import problem_schema, schema_text
from safepi_cli.spec import OPTION_TYPES, TOP_KEYS, parse_problem

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = sorted((ROOT / "problems").glob("*.yaml"))
HEADER = "# yaml-language-server: $schema=../docs/problem.schema.json"


@pytest.fixture(scope="module")
def validator() -> jsonschema.Draft202012Validator:
    schema = problem_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def test_schema_command_and_committed_file_are_the_generated_schema() -> None:
    r = CliRunner().invoke(app, ["schema"])
    assert r.exit_code == 0
    assert r.output == schema_text()
    assert (ROOT / "docs" / "problem.schema.json").read_text() == schema_text(), "run: safepi schema > docs/problem.schema.json"
    s = json.loads(r.output)
    assert set(s["properties"]) == TOP_KEYS and s["additionalProperties"] is False
    assert set(s["properties"]["options"]["anyOf"][0]["properties"]) == set(OPTION_TYPES)


@pytest.mark.parametrize("path", PROBLEMS, ids=lambda p: p.name)
def test_every_problem_file_names_the_schema_and_validates(path: Path, validator) -> None:
    text = path.read_text()
    assert text.splitlines()[0] == HEADER
    assert (path.parent / "../docs/problem.schema.json").resolve().is_file()
    data = yaml.safe_load(text)
    errors = [f"{'/'.join(map(str, e.absolute_path))}: {e.message}" for e in validator.iter_errors(data)]
    assert not errors, errors
    parse_problem(data, str(path), path.stem)


BASE = yaml.safe_load((ROOT / "problems" / "example1.yaml").read_text())


def _variant(path: str, value: Any) -> dict[str, Any]:
    """BASE with the field at ``path`` (dot-separated) set to value (``DELETE``: removed)."""
    d = copy.deepcopy(BASE)
    *head, last = path.split(".")
    node = d
    for k in head:
        node = node.setdefault(k, {})
    if value is DELETE:
        node.pop(last, None)
    else:
        node[last] = value
    return d


DELETE = object()
AUTONOMOUS = {"states": ["x"], "dynamics": {"x": "-x - x**3"}, "domain": [[-1, 1]]}

VALID = [
    ("base", BASE),
    ("monotone: off unquoted", _variant("options.monotone", False)),
    ("solver in capitals", _variant("options.solver", "SCS")),
    ("integer for a float option", _variant("options.K_delta", 50)),
    ("multiplier auto", _variant("degrees.multiplier", "auto")),
    ("multiplier null", _variant("degrees.multiplier", None)),
    ("multiplier 2", _variant("degrees.multiplier", 2)),
    ("null description", _variant("description", None)),
    ("no initial set", _variant("initial_set", DELETE)),
    ("null options", _variant("options", None)),
    ("seed", _variant("options.seed", 7)),
    ("plot slice", _variant("plot", {"axes": ["x2", "x1"], "fix": {}})),
    ("autonomous, no cost", AUTONOMOUS),
]

INVALID = [
    ("unknown top-level field", _variant("solver", "scs")),
    ("unknown option", _variant("options.K_delat", 1.0)),
    ("negative tolerance", _variant("options.tolerance", -1e-4)),
    ("zero eps_h", _variant("options.eps_h", 0)),
    ("negative max_iterations", _variant("options.max_iterations", -1)),
    ("float for an integer option", _variant("options.max_iterations", 2.5)),
    ("text for a number", _variant("options.tolerance", "small")),
    ("bool for a number", _variant("options.K_delta", True)),
    ("int for a bool", _variant("options.localize", 1)),
    ("unknown monotone", _variant("options.monotone", "sometimes")),
    ("unknown solver", _variant("options.solver", "gurobi")),
    ("degree too high", _variant("degrees.value", 13)),
    ("value degree below 2", _variant("degrees.value", 1)),
    ("barrier degree 0", _variant("degrees.barrier", 0)),
    ("bool degree", _variant("degrees.value", True)),
    ("unknown degree", _variant("degrees.lagrange", 2)),
    ("unknown cost field", _variant("cost.S", 1)),
    ("name with a space", _variant("name", "my problem")),
    ("state not an identifier", _variant("states", ["1x", "x2"])),
    ("no states", _variant("states", DELETE)),
    ("no dynamics", _variant("dynamics", DELETE)),
    ("inputs without cost", _variant("cost", DELETE)),
    ("zero horizon", _variant("simulate.horizon", 0)),
    ("unknown simulate field", _variant("simulate.speed", 2)),
    ("unknown plot field", _variant("plot.zoom", 2)),
    ("unsafe not a list", _variant("unsafe", "x1 >= 3")),
    ("empty unsafe set", _variant("unsafe", [[]])),
    ("domain not a matrix", _variant("domain", "box")),
    ("degrees not a mapping", _variant("degrees", [4, 2])),
    ("repeated state", _variant("states", ["x1", "x1"])),
    ("not a mapping", ["states", "dynamics"]),
]


def _parser_accepts(d: Any) -> bool:
    try:
        parse_problem(copy.deepcopy(d), "<test>", "test")
    except InputError:
        return False
    return True


@pytest.mark.parametrize(("label", "data"), VALID, ids=[v[0] for v in VALID])
def test_schema_and_parser_accept(label: str, data: Any, validator) -> None:
    assert _parser_accepts(data), label
    assert validator.is_valid(data), [e.message for e in validator.iter_errors(data)]


@pytest.mark.parametrize(("label", "data"), INVALID, ids=[v[0] for v in INVALID])
def test_schema_and_parser_reject(label: str, data: Any, validator) -> None:
    assert not _parser_accepts(data), label
    assert not validator.is_valid(data), label
