"""The solvers' options of a problem file, each checked by its solver: IPOPT's (a one-variable NLP
made and solved with them), fatrop's (a one-stage problem), HPIPM's ``qp_options``, and the
KMPPI kernel's conditioning."""

from __future__ import annotations

import contextlib
import difflib
import functools
import io
import math
import re
from typing import Any

from snocp.problem.reader import _number, _Reader, _show
from snocp.problem.schema import HPIPM_MODES, HPIPM_OPTIONS
from snocp.util.errors import key_text


def _ipopt_options(r: _Reader, key: str, solver: str = "IPOPT") -> dict | None:
    """A mapping of IPOPT (or fatrop) options: strings or finite numbers (numeric strings become
    numbers). IPOPT's are then checked by IPOPT itself (:func:`_check_ipopt`). Absent or null:
    the field's default."""
    if not r.has(key):
        return r.default(key)
    ipopt = r.get(key)
    if not isinstance(ipopt, dict):
        raise r.error(key, f"expected a mapping of {solver} options, got {_show(ipopt)}")
    out = {}
    for k, v in ipopt.items():
        where = f"{key}.{key_text(k)}"
        if not isinstance(v, (str, int, float)) or (isinstance(v, bool) and solver != "fatrop"):
            hint = ""
            if isinstance(v, bool) and solver == "IPOPT" and "yes" in _ipopt_settings(_ipopt_doc(str(k))):
                hint = f" (YAML reads {'yes' if v else 'no'} as a boolean: quote it, '{'yes' if v else 'no'}')"
            raise r.error(where, f"expected a string or number, got {_show(v)}{hint}")
        if isinstance(v, str) and _number(v) is not None:
            v = _number(v)
        if isinstance(v, int) and not isinstance(v, bool) and abs(v) > IPOPT_INT_MAX:
            try:
                float(v)
            except OverflowError:  # an integer beyond any float
                raise r.error(where, f"expected a finite number, got an integer of {len(str(abs(v)))} digits") from None
        if isinstance(v, float) and not math.isfinite(v):
            raise r.error(where, f"expected a finite number, got {v}")
        out[str(k)] = v
    if solver == "IPOPT":
        _check_ipopt(r, key, out)
    return out


# ----------------------------------------------------------------------------- IPOPT's own check
# IPOPT's integer options are C ints; CasADi passes a float to one truncated, and a larger
# integer wrapped around.
IPOPT_INT_MAX = 2**31 - 1
# Options naming a file: IPOPT writes (output_file) or reads (option_file_name) it as soon as the
# solver is made, so they are checked as strings only, and the probe reads no options file.
IPOPT_FILE_OPTIONS = ("output_file", "option_file_name")
_IPOPT_PROBE_BASE = {"print_level": 1, "sb": "yes", "option_file_name": ""}
_NOT_A_SETTING = "snocp-not-a-setting"  # a string no enumerated IPOPT option accepts


def _check_ipopt(r: _Reader, key: str, opts: dict) -> None:
    """Have IPOPT take ``opts``: a one-variable NLP made and solved with them once (cached per
    option set); where IPOPT refuses, each option alone finds the one at fault and IPOPT's own
    explanation (the valid settings, the range) becomes the message."""
    probe = {}
    for k, v in opts.items():
        where = f"{key}.{key_text(k)}"
        if k in IPOPT_FILE_OPTIONS:
            if not isinstance(v, str):
                raise r.error(where, f"expected a file name (a string), got {_show(v)}")
            continue
        if isinstance(v, (int, float)) and not (isinstance(v, int) and abs(v) <= IPOPT_INT_MAX):
            # a fraction, or a number beyond a C int: fine for a real option only
            kind = _ipopt_kind(k)
            if kind == "integer":
                if isinstance(v, float) and not v.is_integer():
                    raise r.error(where, f"expected an integer, got {v!r}")
                if abs(v) > IPOPT_INT_MAX:
                    raise r.error(
                        where,
                        f"expected an integer of at most {IPOPT_INT_MAX} (IPOPT's integers are 32-bit), got {v:.6g}",
                    )
            elif isinstance(v, int) and abs(v) >= 2**63:
                v = opts[k] = float(v)  # beyond CasADi's 64-bit integers
        probe[k] = v
    if not probe or _ipopt_rejects(_frozen(probe)) is None or _ipopt_rejects(()) is not None:
        return  # taken; or no IPOPT to ask (a CasADi without it: the solve says so)
    for k, v in probe.items():
        text = _ipopt_rejects(_frozen({k: v}))
        if text is not None:
            raise r.error(f"{key}.{key_text(k)}", _ipopt_reason(k, v, text))
    text = _ipopt_rejects(_frozen(probe))
    raise r.error(key, f"rejected by IPOPT (the options together): {_ipopt_gist(text)}")


def _frozen(opts: dict) -> tuple:
    """An option set as a cache key (1 and 1.0 kept apart: IPOPT types them)."""
    return tuple((k, type(v).__name__, v) for k, v in opts.items())


@functools.lru_cache(maxsize=1024)
def _ipopt_rejects(frozen: tuple) -> str | None:
    """None if IPOPT takes these options (the NLP is made and solved), else what IPOPT and CasADi
    said: the exception's message and IPOPT's output."""
    import casadi as ca  # deferred: importing snocp imports no CasADi (snocp/__init__.py)

    opts = {**_IPOPT_PROBE_BASE, **{k: v for k, _, v in frozen if k not in IPOPT_FILE_OPTIONS}}
    x = ca.MX.sym("x")
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out):
            solver = ca.nlpsol(
                "snocp_ipopt_probe",
                "ipopt",
                {"x": x, "f": (x - 1) ** 2, "g": x},
                {"ipopt": opts, "print_time": False, "error_on_fail": False},
            )
            solver(x0=0, lbg=-10, ubg=10)
    except Exception as exc:  # noqa: BLE001 (CasADi's RuntimeError; a value it cannot convert)
        return f"{type(exc).__name__}: {exc}\n{out.getvalue()}"
    status = solver.stats().get("return_status", "")
    return f"{status}\n{out.getvalue()}" if status == "Invalid_Option" else None


@functools.cache
def _ipopt_kind(name: str) -> str | None:
    """ "integer", "real" or "string": the type IPOPT gives option ``name`` (None if unknown),
    from CasADi's complaint when it is given a value of another type."""
    text = _ipopt_doc(name)
    if '"is_int()"' in text:
        return "integer"
    if '"is_double()"' in text:
        return "real"
    if "No such IPOPT option" in text:
        return None
    return "string"


def _ipopt_doc(name: str) -> str:
    """What IPOPT says of option ``name`` given a string it takes for no option: its valid
    settings, or (from CasADi) the type it expects, or that there is no such option. Nothing for
    an option naming a file (any string is one)."""
    return "" if name in IPOPT_FILE_OPTIONS else _ipopt_rejects(_frozen({name: _NOT_A_SETTING})) or ""


def _ipopt_reason(name: str, value: Any, text: str) -> str:
    """What IPOPT's refusal of ``name: value`` means, in one line."""
    if "No such IPOPT option" in text:
        close = difflib.get_close_matches(name, _ipopt_option_names(), n=1)
        return "not an IPOPT option" + (f" (did you mean '{close[0]}'?)" if close else "")
    if '"is_int()"' in text:
        return f"expected an integer, got {_show(value)}"
    if '"is_double()"' in text:
        return f"expected a number, got {_show(value)}"
    if '"is_string()"' in text:
        settings = _ipopt_settings(_ipopt_doc(name))
        return (
            f"expected one of {', '.join(settings)}, got {_show(value)}"
            if settings
            else f"expected a string, got {_show(value)}"
        )
    if "is not a valid setting" in text:
        settings = _ipopt_settings(text)
        if settings:
            return f"expected one of {', '.join(settings)}, got {_show(value)}"
        expected = _ipopt_range(text)
        if expected:
            return f"expected {expected}, got {_show(value)}"
    return f"rejected by IPOPT: {_ipopt_gist(text)}"


def _ipopt_settings(text: str) -> list[str]:
    """The valid settings IPOPT lists after refusing a string option's value."""
    lines = text.splitlines()
    if "Valid Settings:" not in lines:
        return []
    out = []
    for line in lines[lines.index("Valid Settings:") + 1 :]:
        if not line.startswith("\t"):
            break
        out.append(line.split()[0] if line.split() else "")
    return [s for s in out if s and s != "*"]


def _ipopt_range(text: str) -> str | None:
    """'an integer >= 0', 'a number > 0 and <= 0.5': the range IPOPT prints for a numeric option."""
    kind = re.search(r"^### \S+ \((Integer|Real Number)\)", text, re.M)
    bounds = re.search(r"^(\S+) (<=?) \(.*\) (<=?) (\S+)$", text, re.M)
    if not kind or not bounds:
        return None
    lo, lo_op, hi_op, hi = bounds.groups()
    parts = ([f"{'>' if lo_op == '<' else '>='} {lo}"] if lo != "-inf" else []) + (
        [f"{hi_op} {hi}"] if hi != "+inf" else []
    )
    what = "an integer" if kind.group(1) == "Integer" else "a number"
    return " ".join([what, " and ".join(parts)]) if parts else what


def _ipopt_gist(text: str | None) -> str:
    """One line of what IPOPT or CasADi said (the library error of a linear solver, ...)."""
    lines = [ln.strip() for ln in (text or "").splitlines() if ln.strip()]
    for ln in lines:
        if ln.startswith("Exception message:"):
            return ln[len("Exception message:") :].strip()[:160]
    for ln in lines:
        if ln.startswith("Setting:"):
            return ln[:160]
    if lines and lines[0] == "Invalid_Option":
        return "its solve ends with Invalid_Option"
    return (lines[-1] if lines else "no explanation")[:160]


@functools.cache
def _ipopt_option_names() -> tuple[str, ...]:
    """Every option IPOPT registers, from its own documentation (for a did-you-mean)."""
    import casadi as ca  # deferred: importing snocp imports no CasADi (snocp/__init__.py)

    x = ca.MX.sym("x")
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out):
            ca.nlpsol(
                "snocp_ipopt_doc",
                "ipopt",
                {"x": x, "f": x**2},
                {
                    "ipopt": {
                        "print_level": 5,
                        "sb": "yes",
                        "option_file_name": "",
                        "print_options_documentation": "yes",
                        "print_advanced_options": "yes",
                    },
                    "print_time": False,
                },
            )
    except Exception:  # noqa: BLE001 (no list, no hint)
        return ()
    return tuple(dict.fromkeys(re.findall(r"^([A-Za-z][A-Za-z0-9_]*) {2,}\S", out.getvalue(), re.M)))


def _fatrop_options(r: _Reader, key: str) -> dict:
    """fatrop's options, checked by fatrop itself on a one-stage problem (CasADi passes them on
    unchecked, and fatrop rejects an unknown one only when it solves)."""
    opts = _ipopt_options(r, key, "fatrop")
    for k, v in opts.items():
        problem = _fatrop_rejects(k, v)
        if problem:
            raise r.error(f"{key}.{k}", problem)
    return opts


@functools.cache
def _fatrop_rejects(name: str, value: Any) -> str | None:
    import casadi as ca  # deferred: importing snocp imports no CasADi (snocp/__init__.py)

    x, u = ca.MX.sym("x"), ca.MX.sym("u")
    x1 = ca.MX.sym("x1")
    nlp = {"x": ca.vertcat(x, u, x1), "f": x1**2 + u**2, "g": ca.vertcat(x1 - x - u, x - 1)}
    try:
        solver = ca.nlpsol(
            "probe",
            "fatrop",
            nlp,
            {
                "structure_detection": "auto",
                "equality": [True, True],
                "print_time": False,
                "error_on_fail": False,
                "fatrop": {"print_level": 0, name: value},
            },
        )
        solver(x0=0, lbg=0, ubg=0)
    except RuntimeError as exc:
        text = str(exc).strip().splitlines()[-1]
        return "not a fatrop option" if "not supported" in text else f"rejected by fatrop: {text[-120:]}"
    return None


def _qp_options(r: _Reader, key: str) -> dict:
    """HPIPM's options as CasADi's conic takes them: ``inf`` (the number that stands for an
    infinite bound) and ``hpipm`` (a mapping of HPIPM's own settings)."""
    if not r.has(key):
        return r.default(key)
    opts = r.section(key, ("inf", "hpipm"))
    out = {}
    if opts.has("inf"):
        out["inf"] = opts.float("inf", positive=True)
    if opts.has("hpipm"):
        h = opts.section("hpipm", HPIPM_OPTIONS)
        out["hpipm"] = {}
        for k in h.data:
            out["hpipm"][k] = (
                h.str(k, choices=HPIPM_MODES)
                if k == "mode"
                else h.float(k, minimum=0.0)
                if k
                in (
                    "mu0",
                    "alpha_min",
                    "res_g_max",
                    "res_b_max",
                    "res_d_max",
                    "res_m_max",
                    "reg_prim",
                    "lam_min",
                    "t_min",
                )
                else h.int(k, minimum=0)
            )
    return out


def _spacing(horizon: int, n: int) -> float:
    """Steps between KMPPI's n support points, spread over the horizon's steps 0..T-1."""
    try:
        return (horizon - 1) / (n - 1) if n > 1 else 0.0
    except OverflowError:  # a horizon of more steps than a float holds
        return math.inf


MAX_KERNEL_CONDITION = 1e13  # KMPPI solves with its support points' kernel matrix: ~1e-3 relative error here


def _kernel_condition(horizon: int, n: int, width: float) -> float:
    """The condition number of KMPPI's kernel matrix over its ``n`` support points (pytorch-mppi's
    RBFKernel: exp(-d^2 / (1e-8 + 2 width^2)), points evenly over the horizon's steps 0..T-1). A
    width much wider than the spacing makes every entry 1: singular, and pytorch-mppi fails to build.
    Past 200 points, 200 at the same spacing (the condition number levels off as n grows)."""
    import numpy as np  # deferred: importing snocp imports no numpy

    try:
        scale = 1e-8 + 2 * width**2  # as pytorch-mppi computes it (a Python float: may overflow)
    except OverflowError:
        return math.inf
    spacing = _spacing(horizon, n)
    if n == 1 or math.isinf(spacing):  # one point, or points too far apart to see each other: [[1]], I
        return 1.0
    tk = spacing * np.arange(min(n, 200), dtype=float)
    with np.errstate(all="ignore"):
        return float(np.linalg.cond(np.exp(-((tk[:, None] - tk[None, :]) ** 2) / scale)))
