"""Bad input, fuzzed.

A property-based test over every shipped problem file: one or two fields anywhere in the document
tree (every section, every leaf, ``env.kwargs`` entries, IPOPT options, list entries) are mutated
-- a wrong type, NaN, +-inf, a huge or negative number, a string (for every leaf, IPOPT's
options' included, with words of IPOPT's own vocabulary among them), a list of the wrong length or
with a bad entry, a deleted key, an emptied section, an unknown key, an optional field set to a
bad value -- and the result is written to a temporary YAML file and given to
``snocp.problem.load_problem``.

The property: it loads (a :class:`~snocp.problem.Problem` whose IPOPT option sets IPOPT takes, see
:func:`ipopt_refused`), or it raises :class:`~snocp.problem.ConfigError` whose message is ONE line
``<path>: FIELD: message`` where FIELD is a field of the schema or of the mutated document (a
file-level message only when the whole document was replaced). Any other exception type, a
multi-line message, a loaded problem with options IPOPT refuses, or a file written by
``load_problem`` (it runs in an empty temporary working directory) is a failure.

CI runs a bounded, derandomized number of examples per file; ``SNOCP_FUZZ_EXAMPLES`` raises it,
and ``python benchmarks/fuzz_problems.py --examples 2000`` runs the same property (the code below,
:func:`mutations` and :func:`check_one`) with many examples and prints the counts.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import math
import os
import tempfile
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from snocp.problem import control_sections as control
from snocp.problem import learning_sections as learning
from snocp.problem import load

ROOT = Path(__file__).resolve().parents[1]

PROBLEM_FILES = (
    "problems/arm_reach.yaml",
    "problems/cartpole_swingup.yaml",
    "problems/mountain_car.yaml",
    "examples/gym_pendulum/swingup.yaml",
    "examples/own_plant/swingup.yaml",
    "examples/logged_data/lift.yaml",
    "problems/chain6_reach.yaml",
    "problems/chain8_reach.yaml",
    "problems/chain10_reach.yaml",
)

# Examples per file in CI (the whole file runs in well under 40 s on 2 cores); the arm makes a
# PyBullet client per load, so it gets a share of its own.
EXAMPLES = int(os.environ.get("SNOCP_FUZZ_EXAMPLES", "500"))
ARM_EXAMPLES = int(os.environ.get("SNOCP_FUZZ_EXAMPLES", "300"))
# The chains make a PyBullet chain per load as well; the three files share one schema, so each
# gets fewer examples than the arm.
CHAIN_EXAMPLES = int(os.environ.get("SNOCP_FUZZ_EXAMPLES", "100"))

# The problem-file schema: the keys each section's parser accepts (snocp/problem). A message may name
# one of these fields or any key of the mutated document (env.kwargs.*, ocp.ipopt.*, an unknown key).
SCHEMA: dict[str, tuple[str, ...]] = {
    "": load.SECTIONS,
    "env": learning.ENV_KEYS,
    "data": learning.DATA_KEYS,
    "data.probes": learning.PROBE_KEYS,
    "data.aggregation": learning.AGGREGATION_KEYS,
    "model": learning.MODEL_KEYS,
    "train": learning.TRAIN_KEYS,
    "ocp": control.OCP_KEYS,
    "ocp.plan": control.PLAN_KEYS,
    "structured": control.STRUCTURED_KEYS,
    "task": control.TASK_KEYS,
    "evaluation": control.EVALUATION_KEYS,
    "evaluation.success": control.SUCCESS_KEYS,
    "mppi": control.MPPI_KEYS,
}
SCHEMA_FIELDS = frozenset(
    {s for s in SCHEMA if s} | {f"{s}.{k}" if s else k for s, keys in SCHEMA.items() for k in keys}
)

# Strings a user might plausibly write, so that a mutation also reaches the checks behind a valid
# choice (another env id, success kind, mode, ...). Only harmless importable names.
STRING_POOL = (
    "snocp/TwoLinkArm-v0",
    "snocp/CartPoleSwingUp-v0",
    "snocp/ChainArm-v0",
    "MountainCarContinuous-v0",
    "Pendulum-v1",
    "CartPole-v1",
    "snocp/TwoLinkArm-v1",
    "NoSuchEnv-v0",
    "final_state",
    "hold",
    "terminated",
    "structured",
    "autodiff",
    "autodiff_sqp",
    "fd",
    "fd_sqp",
    "oracle",
    "mppi",
    "smppi",
    "kmppi",
    "ltv",
    "nlp",
    "tanh",
    "relu",
    "softplus",
    "sigmoid",
    "forward",
    "central",
    "smoothing",
    "math",
    "math:sqrt",
    "math:pi",
    "no_such_module_xyz",
    "no_such_module_xyz:f",
    "cost.py:f",
    "x.py",
    "snocp.plants.envs.cartpole_swingup:CartPoleSwingUpEnv",
    "log.csv",
    "yes",
    "no",
    "on",
    "null",
    "~",
    "",
    " ",
    "abc",
    "1e-3",
    "1.5",
    "-1",
    "nan",
    ".nan",
    "inf",
    "-inf",
    ".inf",
    "0x10",
    "1_000",
    "a: b",
    "x\ny",
)
# Strings of IPOPT's own vocabulary (settings of its enumerated options, near misses), so that a
# string drawn for an option reaches IPOPT's check of valid and invalid settings alike.
OPTION_STRINGS = (
    "exact",
    "limited-memory",
    "limited",
    "mumps",
    "ma27",
    "ma57",
    "spral",
    "adaptive",
    "monotone",
    "YES",
    "No",
    "bfgs",
    "sr1",
    "none",
    "gradient-based",
    "yes ",
    "mehrotra",
    "probing",
    "quality-function",
    "sb",
)
KEY_POOL = (
    "bogus",
    "horizn",
    "Q2",
    "extra",
    "x",
    "dt",
    "seed",
    "ipopt",
    "kwargs",
    "success",
    "tolerance",
    "id",
    "substeps",
    "max_torque",
    "max_speed",
    "max_angle",
    "max_accel",
    "x_threshold",
    "max_cart_speed",
    "start_low",
    "start_high",
    "max_episode_steps",
    "render_mode",
    "goal_velocity",
    "g",
    "joint_damping",
    "max_iter",
    "tol",
    "print_level",
    "linear_solver",
    "Horizon",
    "goal state",
    "ocp.horizon",
    # IPOPT options (unknown keys drawn in ocp.ipopt, ocp.fd_ipopt, structured.ipopt get these too)
    "warm_start_init_point",
    "hessian_approximation",
    "mu_strategy",
    "mu_init",
    "max_itr",
    "acceptable_tol",
    "limited_memory_max_history",
    "bound_frac",
    "output_file",
    "option_file_name",
    "print_options_documentation",
)
# Left out on purpose: env.kwargs.n_links (a huge chain arm would take minutes to build in PyBullet).
EXCLUDED_KEYWORDS = ("self", "n_links")


# ----------------------------------------------------------------------------- the document tree
def node_paths(node: Any, path: tuple = ()) -> list[tuple]:
    """Every node below ``node`` (dict values and list entries at any depth), as key paths."""
    out = []
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for k, v in items:
        out.append(path + (k,))
        out.extend(node_paths(v, path + (k,)))
    return out


def dict_paths(node: Any, path: tuple = ()) -> list[tuple]:
    """Every mapping in the tree (the root included): where an unknown key can be added."""
    out = [path] if isinstance(node, dict) else []
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for k, v in items:
        out.extend(dict_paths(v, path + (k,)))
    return out


def get_node(doc: Any, path: tuple) -> Any:
    for k in path:
        doc = doc[k]
    return doc


def field_name(path: tuple) -> str:
    """The dotted field of a key path (list entries belong to their list: ``ocp.Q[2]`` -> ``ocp.Q``)."""
    return ".".join(str(k) for k in path if not isinstance(k, int) or isinstance(k, bool)) if path else ""


def show_path(path: tuple, last_is_key: bool = False) -> str:
    """``ocp.Q[2]``; a key that is not a plain name shown as its repr, so the path stays on one line
    (``last_is_key``: the last entry is a mapping key even if it is an integer, as unknown keys may be)."""
    if not path:
        return "<document>"
    out = ""
    for i, k in enumerate(path):
        if isinstance(k, int) and not isinstance(k, bool) and not (last_is_key and i == len(path) - 1):
            out += f"[{k}]"
            continue
        name = k if isinstance(k, str) and k and k.isprintable() and k.isascii() and "." not in k else repr(k)
        out += f".{name}" if out else name
    return out


def doc_fields(doc: Any) -> set[str]:
    """The dotted field names of every mapping key in the document (lists collapse to their field),
    each also as a one-line message shows it (a key such as ' ' or 'a\\n' in its repr)."""
    from snocp.util.errors import key_text

    out = set()

    def walk(node, prefix):
        if isinstance(node, dict):
            for k, v in node.items():
                name = f"{prefix}.{k}" if prefix else str(k)
                out.add(name)
                out.add(f"{prefix}.{key_text(k)}" if prefix else key_text(k))
                walk(v, name)
        elif isinstance(node, list):
            for v in node:
                walk(v, prefix)

    walk(doc, "")
    return out


# ----------------------------------------------------------------------------- mutations
_ABSENT = object()


@dataclass(frozen=True)
class Mutation:
    kind: str  # wrong-type, nan, inf, huge, negative, wrong-length, bad-entry, delete, empty, ...
    path: tuple  # key path in the document; () = the whole document
    value: Any = None  # ignored for kind == "delete"

    def __str__(self) -> str:
        if self.kind == "delete":
            return f"del {show_path(self.path)}"
        return f"{self.where} = {short(self.value)}  ({self.kind})"

    @property
    def where(self) -> str:
        return show_path(self.path, last_is_key=self.kind == "unknown-key")


def short(v: Any, n: int = 60) -> str:
    text = repr(v)
    return text if len(text) <= n else text[: n - 3] + "..."


def apply(doc: Any, m: Mutation) -> Any:
    if not m.path:
        return copy.deepcopy(m.value)
    doc = copy.deepcopy(doc)
    parent = get_node(doc, m.path[:-1])
    if m.kind == "delete":
        del parent[m.path[-1]]
    else:
        parent[m.path[-1]] = copy.deepcopy(m.value)
    return doc


NAN, INF = float("nan"), float("inf")
special_floats = st.sampled_from([NAN, INF, -INF])
huge_numbers = st.sampled_from(
    [1e308, -1e308, 1.7976931348623157e308, 10**20, -(10**20), 2**63, 2**64 + 1, 10**400, 1e-320, 123456789.0]
)
negative_numbers = st.sampled_from([0, 0.0, -0.0, -1, -1.5, -1e-9, -100, -(2**31)])
scalars = st.one_of(
    st.none(),
    st.booleans(),
    special_floats,
    huge_numbers,
    negative_numbers,
    st.integers(-10, 10),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(STRING_POOL),
    st.sampled_from(OPTION_STRINGS),
    st.text(max_size=8),
)
wrong_types = st.one_of(
    st.none(),
    st.booleans(),
    st.sampled_from(STRING_POOL),
    st.text(max_size=8),
    st.just([]),
    st.just({}),
    st.lists(scalars, min_size=1, max_size=4),
    st.dictionaries(st.sampled_from(KEY_POOL), scalars, min_size=1, max_size=3),
    st.just([[1.0, 2.0]]),
    st.just({"a": {"b": 1}}),
)
keys = st.one_of(
    st.sampled_from(KEY_POOL + tuple(k for ks in SCHEMA.values() for k in ks)),
    st.text(min_size=1, max_size=8),
    st.integers(-2, 2),
    st.booleans(),
    st.none(),
)


# A string for any leaf (a number, a boolean, an option's value): the pool, IPOPT's words, any text.
strings = st.one_of(st.sampled_from(STRING_POOL), st.sampled_from(OPTION_STRINGS), st.text(max_size=8))

GENERIC = (
    wrong_types.map(lambda v: ("wrong-type", v)),
    st.just(("nan", NAN)),
    special_floats.map(lambda v: ("inf", v)),
    huge_numbers.map(lambda v: ("huge", v)),
    negative_numbers.map(lambda v: ("negative", v)),
    scalars.map(lambda v: ("scalar", v)),
)


def specific_values(original: Any) -> list[st.SearchStrategy[tuple[str, Any]]]:
    """(kind, value) replacements made for what ``original`` is: a number, a string, a list, ...;
    for every leaf (and a key not in the file) also a string."""
    options = []
    if not isinstance(original, (list, dict)):
        options.append(strings.map(lambda v: ("string", v)))
    if isinstance(original, (int, float)) and not isinstance(original, bool):
        variants = [
            v
            for v in (
                _try(lambda: -original),
                _try(lambda: original * 1e6),
                _try(lambda: original + 0.5),
                _try(lambda: float(original)),
                _try(lambda: int(original)),
                str(original),
                _try(lambda: -abs(original) - 1),
                _try(lambda: original * 1e-9),
            )
            if v is not _ABSENT
        ]
        options.append(st.sampled_from(variants).map(lambda v: ("number", v)))
    elif isinstance(original, bool):
        options.append(st.sampled_from([not original, "true", "false", 1, 0, str(original)]).map(lambda v: ("bool", v)))
    elif isinstance(original, str):
        variants = [original[:-1], original + "x", original.upper(), f" {original}", original + "\n"]
        options.append(st.sampled_from(variants).map(lambda v: ("string", v)))
    elif isinstance(original, list):
        n = len(original)
        lengths = sorted({0, 1, max(n - 1, 0), n + 1, 2 * n, 10} - {n})
        options += [st.sampled_from(lengths).map(lambda k: ("wrong-length", _resize(original, k)))] * 2
        if n:
            options += [
                st.tuples(st.integers(0, n - 1), scalars).map(
                    lambda t: ("bad-entry", original[: t[0]] + [t[1]] + original[t[0] + 1 :])
                )
            ] * 2
            options.append(
                st.sampled_from(
                    [
                        [None] * n,
                        [[x] for x in original],
                        [str(x) for x in original],
                        [-abs(x) - 1 if _num(x) else x for x in original],
                        list(reversed(original)),
                    ]
                ).map(lambda v: ("entries", v))
            )
    elif isinstance(original, dict):
        options.append(
            st.sampled_from([{}, None, [], list(original.values()), list(original)]).map(lambda v: ("empty", v))
        )
    return options


def draw_value(draw, original: Any) -> tuple[str, Any]:
    """A replacement for ``original`` (``_ABSENT``: a key not in the file): half of the time one
    made for its kind of value, else a generic bad value (a wrong type, NaN, inf, huge, negative)."""
    specific = specific_values(original)
    share = 3 if isinstance(original, list) else 1  # lists: wrong lengths and bad entries, mostly
    pool = specific if specific and draw(st.integers(0, share)) != 0 else GENERIC
    return draw(draw(st.sampled_from(pool)))


def draw_path(draw, doc: Any) -> tuple:
    """A node of the tree, drawn level by level (so every section gets its share, however many
    leaves it has): a mapping is replaced whole one time in four, a list one time in two."""
    node, path = doc, ()
    while True:
        kids = list(node) if isinstance(node, dict) else list(range(len(node))) if isinstance(node, list) else []
        if path and (not kids or draw(st.integers(0, 3)) < (1 if isinstance(node, dict) else 2)):
            return path
        if not kids:
            return path
        k = draw(st.sampled_from(kids))
        path, node = path + (k,), node[k]


def _try(f) -> Any:
    try:
        return f()
    except (OverflowError, ValueError):  # e.g. float(10 ** 400), int(nan): no such variant
        return _ABSENT


def _num(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _resize(items: list, k: int) -> list:
    if k <= len(items):
        return items[:k]
    fill = items[-1] if items else 1.0
    return items + [fill] * (k - len(items))


# How often each operation is drawn: mostly replacements, the whole document seldom.
OPS = (
    ("replace",) * 12
    + ("delete",) * 3
    + ("empty",) * 2
    + ("unknown-key",) * 3
    + ("absent-key",) * 3
    + ("kwarg",) * 3
    + ("leaf-string",) * 3
    + ("option",) * 2
    + ("root",)
)
# The mappings handed to IPOPT, and option names to set in them: IPOPT's (enumerated, integer,
# real, file-naming) and near misses.
OPTION_SECTIONS = (("ocp", "ipopt"), ("ocp", "fd_ipopt"), ("structured", "ipopt"))
IPOPT_KEYS = (
    "max_iter",
    "tol",
    "warm_start_init_point",
    "mu_init",
    "print_level",
    "linear_solver",
    "hessian_approximation",
    "mu_strategy",
    "limited_memory_update_type",
    "limited_memory_max_history",
    "bound_frac",
    "acceptable_tol",
    "max_wall_time",
    "mehrotra_algorithm",
    "nlp_scaling_method",
    "output_file",
    "option_file_name",
    "hsllib",
    "print_options_documentation",
    "sb",
    "max_itr",
    "Tol",
    "warm_start",
    "bogus",
)


def constructor_keywords(env_id: Any) -> dict:
    """The keywords (and defaults) the env's constructor takes, plus gymnasium's max_episode_steps."""
    import inspect

    import gymnasium as gym

    out = {"max_episode_steps": 500}
    try:
        entry = gym.spec(env_id).entry_point
        if isinstance(entry, str):
            module, _, name = entry.partition(":")
            entry = getattr(__import__(module, fromlist=[name]), name)
        for k, p in inspect.signature(entry).parameters.items():
            if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and k not in EXCLUDED_KEYWORDS:
                out[k] = None if p.default is p.empty else p.default
    except Exception:  # noqa: BLE001 (an id the mutation made up: no keywords to draw from)
        pass
    return out


@st.composite
def one_mutation(draw, doc: Any) -> Mutation:
    if not isinstance(doc, dict):  # the whole document was already replaced
        return Mutation("root", (), draw(st.sampled_from([None, {}, [], "abc", 1])))
    existing = node_paths(doc)
    absent = [(s,) for s in SCHEMA[""] if s not in doc]
    for section, allowed in SCHEMA.items():
        node = doc
        try:
            node = get_node(doc, tuple(section.split("."))) if section else doc
        except (KeyError, TypeError, IndexError):
            continue
        if isinstance(node, dict):
            prefix = tuple(section.split(".")) if section else ()
            absent.extend(prefix + (k,) for k in allowed if k not in node)
    op = draw(st.sampled_from(OPS))
    if op == "root":
        return Mutation("root", (), draw(st.sampled_from([None, {}, [], "abc", 1, [doc]])))
    if op == "kwarg":  # an env.kwargs entry the constructor takes (the section made if absent)
        env = doc.get("env")
        kwargs = env.get("kwargs") if isinstance(env, dict) else None
        known = constructor_keywords(env.get("id") if isinstance(env, dict) else None)
        key = draw(st.sampled_from(sorted(known)))
        kind, value = draw_value(draw, kwargs[key] if isinstance(kwargs, dict) and key in kwargs else known[key])
        if isinstance(kwargs, dict):
            return Mutation(f"kwarg:{kind}", ("env", "kwargs", key), value)
        if isinstance(env, dict):
            return Mutation(f"kwarg:{kind}", ("env", "kwargs"), {key: value})
        op = "replace"
    if op == "leaf-string":  # any leaf of the tree (list entries and option values included), uniformly
        leaves = [p for p in existing if not isinstance(get_node(doc, p), (dict, list))]
        if leaves:
            return Mutation("leaf-string", draw(st.sampled_from(leaves)), draw(strings))
        op = "replace"
    if op == "option":  # an entry of a mapping IPOPT is given (the mapping made if absent)
        section, key = draw(st.sampled_from(OPTION_SECTIONS)), draw(st.sampled_from(IPOPT_KEYS))
        parent = doc.get(section[0])
        value = draw(st.one_of(strings, scalars))
        if isinstance(parent, dict):
            opts = parent.get(section[1])
            if isinstance(opts, dict):
                return Mutation("option", section + (key,), value)
            return Mutation("option", section, {key: value})
        op = "replace"
    if op == "unknown-key":
        where = draw(st.sampled_from(dict_paths(doc)))
        return Mutation("unknown-key", where + (draw(keys),), draw(scalars))
    if op == "absent-key" and absent:
        path = draw(st.sampled_from(absent))
        kind, value = draw_value(draw, _ABSENT)
        return Mutation(f"absent:{kind}", path, value)
    if not existing:
        return Mutation("root", (), None)
    path = draw_path(draw, doc)
    if op == "delete":
        return Mutation("delete", path)
    if op == "empty":
        containers = [p for p in existing if isinstance(get_node(doc, p), (dict, list))]
        if containers:
            path = draw(st.sampled_from(containers))
            return Mutation("empty", path, draw(st.sampled_from([{}, [], None])))
    kind, value = draw_value(draw, get_node(doc, path))
    return Mutation(kind, path, value)


@st.composite
def mutations(draw, doc: dict) -> list[Mutation]:
    """One mutation (or two, drawn on the already mutated document); shrinks to one."""
    out, cur = [], doc
    for _ in range(draw(st.integers(1, 2))):
        m = draw(one_mutation(cur))
        out.append(m)
        cur = apply(cur, m)
    return out


def mutate(doc: dict, muts: list[Mutation]) -> Any:
    for m in muts:
        doc = apply(doc, m)
    return doc


@contextlib.contextmanager
def _quiet_warnings():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


# ----------------------------------------------------------------------------- the property
@dataclass
class Outcome:
    status: str  # "loaded", "rejected", or "failure"
    message: str = ""  # the ConfigError's (or other exception's) message
    field: str | None = None  # the field a ConfigError named
    problem: str = ""  # why a failure is one
    exc_type: str = ""
    traceback: str = ""
    exception: BaseException | None = dataclasses.field(default=None, repr=False)
    nonfinite: bool = False  # the document holds a NaN or an inf somewhere (informational)

    @property
    def ok(self) -> bool:
        return self.status != "failure"


def _snapshot(root: Path) -> dict:
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            st_ = p.lstat()
            out[str(p.relative_to(root))] = (st_.st_size, st_.st_mtime_ns)
    return out


def named_field(rest: str, fields: set[str]) -> str | None:
    """The longest known field that ``rest`` (the message after ``<path>: ``) starts with."""
    best = None
    for f in fields:
        if rest.startswith(f + ": ") and (best is None or len(f) > len(best)):
            best = f
    return best


def check_one(doc: Any, muts: list[Mutation], quiet: bool = False) -> Outcome:
    """Write ``doc`` to a YAML file in an empty temporary working directory, load it, and judge it."""
    import gymnasium as gym

    from snocp.problem import ConfigError, Problem, load_problem

    text = yaml.safe_dump(doc, sort_keys=False)
    seen = yaml.safe_load(text)  # what load_problem reads: its fields are the document's
    whole_document = any(not m.path for m in muts) or not isinstance(seen, dict)
    fields = set(SCHEMA_FIELDS) | doc_fields(seen)
    registry = set(gym.registry)  # an env.entry_point registers the id: undone after the call
    old_cwd = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="snocp_fuzz_") as tmp:
        path = Path(tmp) / "problem.yaml"
        path.write_text(text)
        before = _snapshot(Path(tmp))
        os.chdir(tmp)
        try:
            with _quiet_warnings() if quiet else contextlib.nullcontext():
                result = load_problem(path)
            refused = ipopt_refused(result) if isinstance(result, Problem) else None
            out = (
                Outcome("failure", problem=f"loaded, but {refused}")
                if refused
                else Outcome("loaded")
                if isinstance(result, Problem)
                else Outcome("failure", problem=f"load_problem returned {type(result).__name__}, not a Problem")
            )
        except ConfigError as exc:
            out = _judge(str(exc), str(path), fields, whole_document)
            out.exc_type, out.exception = type(exc).__name__, exc
            out.traceback = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
        except Exception as exc:  # noqa: BLE001 (what the property is about)
            out = Outcome(
                "failure",
                message=str(exc),
                problem=f"raised {type(exc).__name__}, not ConfigError",
                exc_type=type(exc).__name__,
                exception=exc,
                traceback="".join(traceback.format_exception(type(exc), exc, exc.__traceback__)),
            )
        finally:
            os.chdir(old_cwd)
            for env_id in set(gym.registry) - registry:
                del gym.registry[env_id]
        after = _snapshot(Path(tmp))
    out.nonfinite = _has_nonfinite(seen)
    if after != before and out.ok:
        changed = sorted(set(after) ^ set(before) | {k for k in after if before.get(k) != after[k]})
        out = Outcome("failure", message=out.message, problem=f"load_problem wrote files: {', '.join(changed)}")
    return out


# Options IPOPT would act on as the probe is made (a file written or read): not tried here either.
IPOPT_FILE_OPTIONS = ("output_file", "option_file_name")
_IPOPT_VERDICTS: dict[tuple, str | None] = {}


def ipopt_refused(problem) -> str | None:
    """Whether IPOPT refuses an option set of a loaded problem, as the MPC would pass it: ocp.ipopt
    (the NLP modes), ocp.ipopt under ocp.fd_ipopt (the fd mode), structured.ipopt (the LTV QPs).
    Each set is given to a one-variable NLP, made and solved (independently of snocp.problem)."""
    sets = {"ocp.ipopt": problem.ocp.ipopt, "ocp.fd_ipopt": {**problem.ocp.ipopt, **problem.ocp.fd_ipopt}}
    if problem.structured.ipopt is not None:
        sets["structured.ipopt"] = problem.structured.ipopt
    for where, opts in sets.items():
        opts = {k: v for k, v in opts.items() if k not in IPOPT_FILE_OPTIONS}
        key = tuple((k, type(v).__name__, v) for k, v in opts.items())
        if key not in _IPOPT_VERDICTS:
            _IPOPT_VERDICTS[key] = _ipopt_verdict(opts)
        if _IPOPT_VERDICTS[key]:
            return f"IPOPT refuses {where} {opts!r}: {_IPOPT_VERDICTS[key]}"
    return None


def _ipopt_verdict(opts: dict) -> str | None:
    import io

    import casadi as ca

    x = ca.MX.sym("x")
    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf):
            solver = ca.nlpsol(
                "fuzz_ipopt",
                "ipopt",
                {"x": x, "f": x**2},
                {
                    "ipopt": {"print_level": 0, "sb": "yes", "option_file_name": "", **opts},
                    "print_time": False,
                    "error_on_fail": False,
                },
            )
            solver(x0=1)
    except Exception as exc:  # noqa: BLE001 (CasADi's RuntimeError, or a value it cannot convert)
        return f"{type(exc).__name__}: {str(exc).strip().splitlines()[-1]}"
    status = solver.stats().get("return_status")
    return f"its solve ends with {status}" if status == "Invalid_Option" else None


def _has_nonfinite(node: Any) -> bool:
    if isinstance(node, float):
        return not math.isfinite(node)
    if isinstance(node, dict):
        return any(_has_nonfinite(v) for v in node.values())
    if isinstance(node, list):
        return any(_has_nonfinite(v) for v in node)
    return False


def _judge(msg: str, shown: str, fields: set[str], whole_document: bool) -> Outcome:
    def bad(problem: str) -> Outcome:
        return Outcome("failure", message=msg, problem=problem)

    if "\n" in msg or "\r" in msg:
        return bad("multi-line ConfigError message")
    prefix = f"{shown}: "
    if not msg.startswith(prefix):
        return bad(f"message does not start with '{prefix}'")
    rest = msg[len(prefix) :]
    name = named_field(rest, fields)
    if name is None:
        if whole_document and rest.strip():
            return Outcome("rejected", message=msg, field="")
        return bad("message names no field of the schema or the document")
    if not rest[len(name) + 2 :].strip():
        return bad("message is empty after the field")
    return Outcome("rejected", message=msg, field=name)


_RECORDED: dict[str, Path] = {}


def example_folder(rel: str) -> Path:
    """The folder of the shipped file; for the logged-data example a copy in a temporary folder with
    its log recorded (``record_log.py``, as its README says; the log is not in the repository)."""
    folder = (ROOT / rel).parent
    if folder.name != "logged_data":
        return folder
    if rel not in _RECORDED:
        import atexit
        import shutil
        import subprocess
        import sys

        top = tempfile.mkdtemp(prefix="snocp_fuzz_log_")
        atexit.register(shutil.rmtree, top, ignore_errors=True)
        work = Path(top) / "logged_data"
        shutil.copytree(folder, work, ignore=shutil.ignore_patterns("log.csv", "results"))
        subprocess.run([sys.executable, "record_log.py", "20"], cwd=work, check=True, capture_output=True, timeout=120)
        _RECORDED[rel] = work
    return _RECORDED[rel]


def base_doc(rel: str) -> dict:
    """The shipped file's document, with its relative file references (``env.import`` paths,
    ``data.source``) made absolute, so that the mutated copy in a temporary folder still finds them."""
    doc = yaml.safe_load((ROOT / rel).read_text())
    folder = example_folder(rel)
    env, data = doc.get("env") or {}, doc.get("data") or {}
    if isinstance(env.get("import"), (str, list)):
        imports = [env["import"]] if isinstance(env["import"], str) else env["import"]
        imports = [str(folder / m) if str(m).endswith(".py") else m for m in imports]
        env["import"] = imports[0] if isinstance(env["import"], str) else imports
    if isinstance(data.get("source"), str):
        data["source"] = str(folder / data["source"])
    return doc


def describe(muts: list[Mutation]) -> str:
    return "; ".join(str(m) for m in muts)


# ----------------------------------------------------------------------------- the test
def fuzz_settings(examples: int, derandomize: bool = True, **extra) -> settings:
    """Derandomized (the same examples every run), no example database, no deadline; without the
    explain phase, whose line tracing through gymnasium and PyBullet makes a failing run minutes long."""
    extra.setdefault("phases", [Phase.explicit, Phase.generate, Phase.shrink])
    return settings(
        max_examples=examples,
        deadline=None,
        derandomize=derandomize,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
        **extra,
    )


@pytest.mark.parametrize("rel", PROBLEM_FILES)
def test_mutated_problem_loads_or_names_the_field(rel):
    import snocp  # noqa: F401  (snocp's gymnasium ids, registered as gymnasium is imported)

    doc = base_doc(rel)
    assert check_one(doc, []).status == "loaded", f"{rel} itself does not load"
    n = CHAIN_EXAMPLES if "chain" in rel else ARM_EXAMPLES if "arm" in rel else EXAMPLES

    @fuzz_settings(n)
    @given(muts=mutations(doc))
    def prop(muts):
        out = check_one(mutate(doc, muts), muts)
        if out.status == "failure":
            if out.exception is not None and out.problem.startswith("raised"):
                raise out.exception  # the real traceback, for the report
            where = "\n".join(out.traceback.rstrip().splitlines()[-7:-1])
            raise AssertionError(
                f"{rel}: {describe(muts)}: {out.problem}: {out.message!r}" + (f"\nraised at:\n{where}" if where else "")
            )

    prop()


def test_the_harness_sees_a_bad_message(tmp_path):
    """The judge itself: a second line, a foreign field or a missing file prefix fail it, and a
    file written in the working directory is seen."""
    before = _snapshot(tmp_path)
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "data.npz").write_bytes(b"x")
    assert _snapshot(tmp_path) != before
    fields = set(SCHEMA_FIELDS)
    assert _judge("f.yaml: ocp.horizon: expected a positive integer, got -3", "f.yaml", fields, False).ok
    assert not _judge("f.yaml: ocp.horizon: bad\nsecond line", "f.yaml", fields, False).ok
    assert not _judge("f.yaml: ocp.nothere: bad", "f.yaml", fields, False).ok
    assert not _judge("ocp.horizon: bad", "f.yaml", fields, False).ok
    assert _judge("f.yaml: file is empty, expected a mapping", "f.yaml", fields, True).ok
    assert not _judge("f.yaml: file is empty, expected a mapping", "f.yaml", fields, False).ok


def test_the_harness_sees_ipopt_options_ipopt_refuses():
    """A loaded problem whose IPOPT options IPOPT refuses is a failure of the property (the check
    is the harness's own, not snocp.problem's)."""
    from types import SimpleNamespace

    def problem(ipopt, fd=None, structured=None):
        return SimpleNamespace(
            ocp=SimpleNamespace(ipopt=ipopt, fd_ipopt=fd or {}), structured=SimpleNamespace(ipopt=structured)
        )

    assert ipopt_refused(problem({"max_iter": 10, "warm_start_init_point": "yes"})) is None
    assert "ocp.ipopt" in ipopt_refused(problem({"warm_start_init_point": "abc"}))
    assert "ocp.fd_ipopt" in ipopt_refused(problem({}, fd={"limited_memory_update_type": "x"}))
    assert "structured.ipopt" in ipopt_refused(problem({}, structured={"max_iter": "abc"}))
    assert ipopt_refused(problem({"output_file": "never_written.txt"})) is None


@pytest.mark.parametrize(
    "path,value",
    [
        (("ocp", "ipopt", "warm_start_init_point"), "abc"),
        (("ocp", "ipopt", "max_iter"), "abc"),
        (("ocp", "ipopt", "tol"), "yes"),
        (("ocp", "ipopt", "mu_init"), "limited-memory"),
        (("ocp", "ipopt", "max_itr"), "exact"),
        (("ocp", "fd_ipopt"), {"hessian_approximation": "sr1"}),
        (("structured", "ipopt"), {"mu_strategy": ""}),
    ],
)
def test_a_string_for_an_ipopt_option_is_rejected_naming_it(path, value):
    import snocp  # noqa: F401

    doc = base_doc("problems/mountain_car.yaml")
    m = Mutation("string", path, value)
    out = check_one(mutate(doc, [m]), [m])
    named = ".".join(path) + ("." + next(iter(value)) if isinstance(value, dict) else "")
    assert out.status == "rejected" and out.field == named, out
