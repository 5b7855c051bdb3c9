"""Each problem-file default is written once, in the section dataclasses of snocp/problem/schema.py: a file
that sets no optional field loads as exactly those defaults, the consumers' keyword defaults for
the problem's settings are the same values, and the field table of docs/pipeline.md states them."""

from __future__ import annotations

import dataclasses
import inspect
import re
from pathlib import Path

import pytest
import yaml

from snocp.control.estimator import OffsetFreeOptions
from snocp.control.mppi import MPPIController
from snocp.control.ocp import OCPSpec
from snocp.control.plan import EpisodePlanner
from snocp.control.sqp import SQPOptions
from snocp.data import collect as data_mod
from snocp.model import export
from snocp.model.net import EnsembleDynamics, StructuredDynamics
from snocp.problem import load_problem
from snocp.problem import schema as C

ROOT = Path(__file__).resolve().parents[1]

# The sections as the file names them, and their dataclasses.
SECTIONS = {
    "env": C.EnvConfig,
    "data": C.DataConfig,
    "data.aggregation": C.AggregationConfig,
    "data.probes": C.ProbeConfig,
    "model": C.ModelConfig,
    "train": C.TrainConfig,
    "ocp": C.OCPConfig,
    "ocp.plan": C.PlanConfig,
    "structured": C.StructuredConfig,
    "task": C.TaskConfig,
    "evaluation": C.EvaluationConfig,
    "evaluation.success": C.SuccessConfig,
    "mppi": C.MPPIConfig,
}
FILE_KEY = {"lambda_": "lambda", "imports": "import"}  # fields whose file key is not their name

# A problem file with the required fields only (and the optional sub-sections present and empty,
# so that their fields take their defaults too).
MINIMAL = {
    "env": {"id": "MountainCarContinuous-v0"},
    "task": {"goal_state": [0.0, 0.0]},
    "ocp": {
        "horizon": 5,
        "Q": [1.0, 1.0],
        "R": [1.0],
        "Q_terminal": [1.0, 1.0],
        "x_lower": [-1.0, -1.0],
        "x_upper": [1.0, 1.0],
        "u_lower": [-1.0],
        "u_upper": [1.0],
    },
    "evaluation": {"episodes": 1, "steps": 5, "success": {"kind": "final_state", "tolerance": [0.1, 0.1]}},
}
SUBSECTIONS = {
    "data": {"aggregation": {}, "probes": {"samples": 1, "state_low": [0.0, 0.0], "state_high": [0.0, 0.0]}},
    "ocp": {"plan": {}},
}
# Fields without a default in the dataclass that a file need not give: resolved from the plant.
RESOLVED = {"env.dt"}


def _load(tmp_path: Path, doc: dict) -> C.Problem:
    path = tmp_path / "minimal.yaml"
    path.write_text(yaml.safe_dump(doc))
    return load_problem(path, resolve=False)


def _given(doc: dict, section: str) -> dict:
    node = doc
    for key in section.split("."):
        node = node.get(key) or {}
    return node


def _section(problem: C.Problem, section: str):
    obj = problem
    for key in section.split("."):
        obj = getattr(obj, key)
    return obj


def _with_subsections() -> dict:
    doc = {k: dict(v) for k, v in MINIMAL.items()}
    for section, subs in SUBSECTIONS.items():
        doc[section] = {**doc.get(section, {}), **subs}
    return doc


@pytest.mark.parametrize("with_subsections", [False, True], ids=["sections", "subsections"])
def test_a_minimal_file_loads_as_the_dataclass_defaults(tmp_path, with_subsections):
    doc = _with_subsections() if with_subsections else MINIMAL
    problem = _load(tmp_path, doc)
    checked = 0
    for section, cls in SECTIONS.items():
        obj = _section(problem, section.split(".")[0])
        if "." in section:
            obj = getattr(obj, section.split(".")[1])
            if obj is None:  # absent: the parent's default (checked with the parent)
                assert not with_subsections, section
                continue
        assert type(obj) is cls, section
        given = _given(doc, section)
        for f in dataclasses.fields(cls):
            key = FILE_KEY.get(f.name, f.name)
            name = f"{section}.{key}"
            if key in given:
                continue
            default = C.default(cls, f.name)
            if default is ...:
                assert name in RESOLVED, f"{name}: no default in {cls.__name__}, and the minimal file does not set it"
                continue
            assert getattr(obj, f.name) == default, (
                f"{name}: loaded {getattr(obj, f.name)!r}, the schema says {default!r}"
            )
            assert type(getattr(obj, f.name)) is type(default), name
            checked += 1
    assert checked > 60


def test_default_names_a_field():
    assert C.default(C.StructuredConfig, "fallback_hold") == 5
    assert C.default(C.OCPConfig, "fd_ipopt") == C.FD_IPOPT
    assert C.default(C.OCPConfig, "horizon") is ...
    with pytest.raises(KeyError):
        C.default(C.StructuredConfig, "fallback_holds")


# ----------------------------------------------------------------------------- consumers
def _keyword_defaults(fn) -> dict:
    if dataclasses.is_dataclass(fn):
        return {f.name: C.default(fn, f.name) for f in dataclasses.fields(fn) if C.default(fn, f.name) is not ...}
    return {
        name: p.default
        for name, p in inspect.signature(fn).parameters.items()
        if p.default is not inspect.Parameter.empty
    }


CONSUMERS = [
    (SQPOptions, (C.StructuredConfig, C.ModelConfig)),
    (OffsetFreeOptions, (C.StructuredConfig,)),
    (MPPIController.__init__, (C.MPPIConfig,)),
    (OCPSpec, (C.OCPConfig, C.StructuredConfig)),
    (StructuredDynamics.__init__, (C.ModelConfig,)),
    (EnsembleDynamics.__init__, (C.ModelConfig,)),
    (EpisodePlanner.__init__, (C.PlanConfig,)),
    (export.dynamics_function, (C.OCPConfig,)),
    (export.export_all, (C.OCPConfig,)),
]


@pytest.mark.parametrize("fn, schemas", CONSUMERS, ids=lambda v: getattr(v, "__qualname__", ""))
def test_consumer_defaults_are_the_schemas(fn, schemas):
    """A keyword default of a setting the problem passes is the schema's default (None for an
    options mapping that defaults to none)."""
    matched = 0
    for name, value in _keyword_defaults(fn).items():
        cls = next((c for c in schemas if name in {f.name for f in dataclasses.fields(c)}), None)
        if cls is None:
            continue
        default = C.default(cls, name)
        assert value == default or (value is None and default == {}), (
            f"{fn.__qualname__}({name}={value!r}): the schema's {cls.__name__}.{name} is {default!r}"
        )
        matched += 1
    assert matched


# The SQP's options that no problem file sets (not fields of the schema: SQPOptions states their defaults).
SQP_OWN_OPTIONS = {"exact_trials", "certify", "gap_retry"}


def test_the_sqp_options_are_the_problems_settings():
    """``SQPOptions.from_config`` (the factory's) reads each of the SQP's settings from the field of
    the same name of the problem's ``structured`` or ``model`` section: an option it forgets, or
    reads from another field, fails; so does an option that is no field of either. A problem at the
    schema's defaults gives the options' defaults."""
    assert SQPOptions.from_config(C.StructuredConfig(), C.ModelConfig()) == SQPOptions()
    sections = (C.StructuredConfig, C.ModelConfig)
    checked = 0
    for cls, part in ((SQPOptions, None), (OffsetFreeOptions, "offset_free")):
        for f in dataclasses.fields(cls):
            if f.name in SQP_OWN_OPTIONS or f.name == "offset_free":
                assert not any(f.name in {g.name for g in dataclasses.fields(c)} for c in sections), f.name
                continue
            section = next((c for c in sections if f.name in {g.name for g in dataclasses.fields(c)}), None)
            assert section is not None, f"{cls.__name__}.{f.name}: no field of the structured or model section"
            marker = object()
            st, model = C.StructuredConfig(), C.ModelConfig()
            if section is C.StructuredConfig:
                st = dataclasses.replace(st, **{f.name: marker})
            else:
                model = dataclasses.replace(model, **{f.name: marker})
            options = SQPOptions.from_config(st, model)
            assert getattr(getattr(options, part) if part else options, f.name) is marker, f.name
            checked += 1
    assert checked >= 15


@pytest.mark.parametrize("fn", [data_mod.collect, data_mod.probe], ids=lambda f: f.__name__)
def test_data_collection_restates_no_default(fn):
    """Collection takes every setting from the problem's data section: no keyword default to drift."""
    assert _keyword_defaults(fn) == {}


# ----------------------------------------------------------------------------- docs/pipeline.md
HEADER = "| field | type, default | meaning |"
QUALIFIER = re.compile(r"^`variant: \w+` only$")  # mppi's per-variant fields: not a default


def _items(text: str) -> list[str]:
    """The type column's items: split at ", " and "; " outside brackets and backticks."""
    items, depth, tick, cur, i = [], 0, False, "", 0
    while i < len(text):
        ch = text[i]
        if ch == "`":
            tick = not tick
        elif not tick and ch in "([{":
            depth += 1
        elif not tick and ch in ")]}":
            depth -= 1
        if not tick and depth == 0 and text[i : i + 2] in (", ", "; "):
            items.append(cur.strip())
            cur, i = "", i + 2
            continue
        cur += ch
        i += 1
    items.append(cur.strip())
    return [it for it in items if not QUALIFIER.match(it)]


def _table() -> list[tuple[list[str], str]]:
    """(full field names, type column) of each row of the field table."""
    lines = (ROOT / "docs" / "pipeline.md").read_text().splitlines()
    rows = []
    for line in lines[lines.index(HEADER) + 2 :]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
        names = re.findall(r"`([^`]+)`", cells[0])
        prefix = names[0].rpartition(".")[0]
        rows.append(([n if "." in n or not prefix else f"{prefix}.{n}" for n in names], cells[1]))
    return rows


_NOT_STATED = object()


def _stated(item: str, default):
    """The default an item of the type column states, or _NOT_STATED for prose: a number, true,
    false, null, a list or mapping, or (for a field whose default is a string) one word."""
    text = item[1:-1] if re.fullmatch(r"`[^`]*`", item) else item
    try:
        return float(text)
    except ValueError:
        pass
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return _NOT_STATED
    if value is None and text.strip() != "null":
        return _NOT_STATED
    if isinstance(value, str):
        return value if isinstance(default, str) and re.fullmatch(r"\w+", value) else _NOT_STATED
    return value


def _field(name: str):
    section, _, key = name.rpartition(".")
    cls = SECTIONS.get(section)
    if cls is None:
        return None, None
    fields = {FILE_KEY.get(f.name, f.name): f.name for f in dataclasses.fields(cls)}
    return cls, fields.get(key)


# File keys with no field of their own (model.wrap_offset sets model.wrap_indices).
NO_FIELD = {"model.wrap_offset"}


def _optional(name: str) -> bool:
    """Whether a field takes its default in the minimal file (the required ones are set there)."""
    section, _, key = name.rpartition(".")
    return key not in _given(_with_subsections(), section)


def test_the_field_table_states_the_schemas_defaults():
    """Each row's defaults are its last items (a row of k fields: its last k): every one that
    reads as a value is the schema's default, and every optional field whose default is a
    number, a bool or a choice states it."""
    rows = _table()
    assert len(rows) > 80
    checked, problems = 0, []
    for names, text in rows:
        items = _items(text)
        for i, name in enumerate(names):
            if "." not in name:  # `name`: the file stem
                continue
            cls, field_name = _field(name)
            assert cls is not None and (field_name is not None or name in NO_FIELD), f"{name}: not in the schema"
            if field_name is None or not _optional(name):
                continue
            default = C.default(cls, field_name)
            item = items[len(items) - len(names) + i] if len(items) >= len(names) else ""
            if isinstance(default, dict) and default:  # a mapping: each entry written as `key: value`
                missing = [k for k, v in default.items() if f"`{k}: {v}`" not in text]
                if missing:
                    problems.append(f"{name}: the default's {missing} not in {text!r}")
                checked += 1
                continue
            stated = _stated(item, default)
            if stated is _NOT_STATED:
                if isinstance(default, (bool, int, float, str)):
                    problems.append(f"{name}: the default {default!r} is not stated ({text!r})")
                continue
            expected = list(default) if isinstance(default, tuple) else default
            same = (
                stated == expected
                and isinstance(stated, bool) == isinstance(expected, bool)
                and (stated is None) == (expected is None)
            )
            if not same:
                problems.append(f"{name}: the table says {item!r}, the schema {default!r}")
            checked += 1
    assert not problems, "\n".join(problems)
    assert checked > 60
