"""Loading a problem: a YAML file (:func:`read_yaml`, :func:`load_problem`) or a mapping of its
sections (:func:`problem_from_dict`), each section parsed and checked in turn. Every error is a
:class:`ConfigError` whose message is one line naming the file and the field, e.g.
``problems/x.yaml: ocp.horizon: expected a positive integer, got -3``."""

from __future__ import annotations

import copy
import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path

import yaml

from snocp.problem.control_sections import parse_evaluation, parse_mppi, parse_ocp, parse_structured, parse_task
from snocp.problem.learning_sections import check_aggregation, parse_data, parse_env, parse_model, parse_train
from snocp.problem.reader import _Reader, _show
from snocp.problem.resolve import check_cost, resolve_plant
from snocp.problem.schema import DataConfig, Problem, RoundsController, TaskConfig
from snocp.util.errors import ConfigError

SECTIONS = ("name", "env", "data", "model", "train", "ocp", "structured", "task", "evaluation", "mppi")


def read_yaml(path: str | os.PathLike) -> tuple[str, dict]:
    """Read a problem file into a mapping; every failure is a one-line ConfigError."""
    shown = str(path)
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"{shown}: no such file")
    if p.is_dir():
        raise ConfigError(f"{shown}: is a directory, expected a YAML problem file")
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{shown}: cannot read: {exc.strerror}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{shown}: not a text file (invalid UTF-8), expected YAML") from None
    if "\x00" in text:
        raise ConfigError(f"{shown}: not a text file (binary data), expected YAML")
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or "syntax error"
        raise ConfigError(f"{shown}: invalid YAML{where}: {problem}") from None
    if doc is None:
        raise ConfigError(f"{shown}: file is empty, expected a mapping of problem sections")
    if not isinstance(doc, dict):
        raise ConfigError(f"{shown}: expected a mapping of problem sections, got {type(doc).__name__}")
    return shown, doc


def load_problem(
    source: str | os.PathLike | dict,
    resolve: bool = True,
    *,
    name: str | None = None,
    base_dir: str | os.PathLike | None = None,
    settings: Sequence[str] = (),
) -> Problem:
    """Load and validate a problem: a YAML file, or a mapping with the file's sections (in Python,
    ``ocp.stage_cost`` / ``ocp.terminal_cost`` may be functions of CasADi symbols and
    ``env.entry_point`` an env class). With ``resolve``, also make its plant once (the env id,
    kwargs, time step and dimensions are checked before any work). Every error is one line naming
    the source and the field. ``settings`` (``FIELD=VALUE``, a dotted field and a YAML value, as
    ``snocp sweep --set``) change fields before the checks."""
    if isinstance(source, dict):
        doc = with_settings(source, settings)
        return problem_from_dict(doc, "<python>", base_dir or ".", name or "problem", resolve=resolve)
    shown, doc = read_yaml(source)
    doc = with_settings(doc, settings)
    base = Path(source).resolve().parent if base_dir is None else Path(base_dir)
    return problem_from_dict(doc, shown, base, name or Path(source).stem, resolve=resolve)


def with_settings(doc: dict, settings: Sequence[str]) -> dict:
    """A copy of the problem mapping ``doc`` with each ``FIELD=VALUE`` setting applied."""
    if not settings:
        return doc
    doc = copy.deepcopy(doc)
    for setting in settings:
        field, sep, value = setting.partition("=")
        if not sep or not field:
            raise ConfigError(f"--set: expected FIELD=VALUE such as structured.disturbance_gain=0.3, got {setting!r}")
        *parents, leaf = field.split(".")
        node = doc
        for key in parents:
            node = node.setdefault(key, {})
            if not isinstance(node, dict):
                raise ConfigError(f"--set {setting}: {key} is not a section")
        node[leaf] = yaml.safe_load(value)
    return doc


def problem_from_dict(
    doc: dict,
    shown: str = "<problem>",
    base_dir: str | os.PathLike = ".",
    default_name: str = "problem",
    resolve: bool = True,
) -> Problem:
    """The problem of a mapping with the problem file's sections: the same schema, checks and
    messages as a YAML file (``shown`` names the source in errors). In Python, ``ocp.stage_cost``,
    ``ocp.terminal_cost`` and ``env.entry_point`` may also be the objects themselves.

    The sections are read in the order their checks depend on each other: the task's goal gives
    the state's size, the ocp's control bounds the control's."""
    if not isinstance(doc, dict):
        raise ConfigError(f"{shown}: expected a mapping of problem sections, got {type(doc).__name__}")
    top = _Reader(shown, "", doc, SECTIONS)
    name = top.str("name", default_name)
    env = parse_env(top)
    task = parse_task(top)
    ocp = parse_ocp(top, task)
    nx, nu = len(task.goal_state), len(ocp.u_lower)
    data = parse_data(top, env, nx, nu, base_dir)
    model = parse_model(top, task, ocp)
    train = parse_train(top, nx, nu)
    structured = parse_structured(top, nx)
    evaluation = parse_evaluation(top, env, task)
    check_aggregation(top, data.aggregation, evaluation, train)
    data = parse_rounds_controller(top, doc, data, task, nu)
    mppi = parse_mppi(top, nu, ocp.horizon)
    problem = Problem(
        name=name,
        path=shown,
        env=env,
        data=data,
        model=model,
        train=train,
        ocp=ocp,
        structured=structured,
        task=task,
        evaluation=evaluation,
        mppi=mppi,
        base_dir=str(base_dir),
    )
    check_cost(problem)
    rounds = data.aggregation.controller if data.aggregation is not None else None
    if rounds is not None and rounds.ocp is not None:
        check_cost(dataclasses.replace(problem, ocp=rounds.ocp), prefix="data.aggregation.controller.")
    return resolve_plant(problem) if resolve else problem


def parse_rounds_controller(top: _Reader, doc: dict, data: DataConfig, task: TaskConfig, nu: int) -> DataConfig:
    """``data.aggregation.controller``: the file's ``ocp`` and ``structured`` sections with the
    fields given there replaced, read with the same checks (errors name
    ``data.aggregation.controller.ocp.FIELD``); the rounds' episodes run them."""
    agg = data.aggregation
    raw = ((doc.get("data") or {}).get("aggregation") or {}).get("controller") if agg is not None else None
    if agg is None or raw is None:
        return data
    prefix = "data.aggregation.controller"
    given = _Reader(top.file, prefix, raw, ("ocp", "structured"))
    merged = dict(doc)
    for key in ("ocp", "structured"):
        if given.has(key):
            fields = given.get(key)
            if not isinstance(fields, dict):
                raise given.error(
                    key, f"expected a mapping of the {key} fields the rounds run with, got {_show(fields)}"
                )
            for bound in ("u_lower", "u_upper") if key == "ocp" else ():
                if isinstance(fields.get(bound), (list, tuple)) and len(fields[bound]) != nu:
                    raise given.error(
                        f"ocp.{bound}",
                        f"expected {nu} entries (the control's size, as the file's ocp.{bound}), "
                        f"got {len(fields[bound])}",
                    )
            merged[key] = {**(doc.get(key) or {}), **fields}
    over = _Reader(top.file, prefix, merged, SECTIONS)
    ocp = parse_ocp(over, task) if given.has("ocp") else None
    structured = parse_structured(over, len(task.goal_state)) if given.has("structured") else None
    controller = RoundsController(ocp=ocp, structured=structured)
    return dataclasses.replace(data, aggregation=dataclasses.replace(agg, controller=controller))
