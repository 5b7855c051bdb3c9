"""The ``snocp`` command: parse, call, print. Errors are one line and exit status 2."""

from __future__ import annotations

import argparse
import math
import re
import sys

from snocp.control.factory import has_oracle
from snocp.model import export
from snocp.problem import ConfigError, load_problem
from snocp.problem.modes import COMPARE_MODES, help_text
from snocp.problem.modes import MODE_NAMES as MODES
from snocp.problem.modes import MODES as TABLE
from snocp.runs import sweep
from snocp.runs.analysis.analyze import analyze
from snocp.runs.analysis.tables import table as jtable
from snocp.runs.compare import compare, text_table
from snocp.runs.folders import cache_line, header
from snocp.runs.pipeline import build
from snocp.runs.report import table
from snocp.runs.solve import solve
from snocp.runs.workers import RAY_MISSING, ray_help
from snocp.util import interrupts
from snocp.util.version import __version__


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, status 2, like every other input error
        self.exit(2, f"{self.prog}: {_did_you_mean(message)}\n")


def _did_you_mean(message: str) -> str:
    """argparse's "argument COMMAND: invalid choice: 'slove' (choose from 'solve', ...)" as
    "invalid choice: 'slove' (did you mean 'solve'?)" (the choices listed when none is close)."""
    import ast
    import difflib

    m = re.fullmatch(
        r"(?:argument (?P<arg>[^:]+): )?invalid choice: (?P<value>.+?) \(choose from (?P<choices>.*)\)", message, re.S
    )
    if not m:
        return message
    try:
        value = ast.literal_eval(m["value"])
        choices = [ast.literal_eval(c.strip()) for c in m["choices"].split(",")]
    except (ValueError, SyntaxError):
        return message
    close = difflib.get_close_matches(str(value), [str(c) for c in choices], n=1)
    hint = f"did you mean '{close[0]}'?" if close else f"choose from {', '.join(map(str, choices))}"
    where = f"argument {m['arg']}: " if m["arg"] and m["arg"] != "COMMAND" else ""
    return f"{where}invalid choice: {m['value']} ({hint})"


def _goal(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers such as 0.5,-1.0, got {text!r}") from None
    return values


def _modes(text: str) -> tuple[str, ...]:
    import difflib

    modes = tuple(m.strip() for m in text.split(",") if m.strip())
    bad = [m for m in modes if m not in MODES]
    if bad or not modes or len(set(modes)) != len(modes):
        hints = []
        for m in bad:  # a hint for every mistyped name
            close = difflib.get_close_matches(m, MODES, n=1)
            if close:
                hints.append(f"'{m}': did you mean '{close[0]}'?")
        hint = f" ({'; '.join(hints)})" if hints else ""
        raise argparse.ArgumentTypeError(f"expected distinct modes from {', '.join(MODES)}, got {text!r}{hint}")
    return modes


def _common(p: argparse.ArgumentParser, force: bool = True) -> None:
    """The arguments every command shares."""
    p.add_argument("problem", help="the problem file (YAML), e.g. problems/arm_reach.yaml (docs/pipeline.md)")
    p.add_argument(
        "--results-dir",
        default="results",
        metavar="DIR",
        help="where results and the artifact cache go (default: results)",
    )
    if force:
        p.add_argument("--force", action="store_true", help="rebuild data, model and exports even if cached")
    p.add_argument("--quiet", action="store_true", help="no progress output (the result table is still printed)")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="snocp",
        description="Optimal control with learned, structured neural dynamics.",
        epilog="Run 'snocp COMMAND --help' for a command's arguments; docs/quickstart.md to start.",
    )
    p.add_argument("--version", action="version", version=f"snocp {__version__}")
    sub = p.add_subparsers(dest="command", parser_class=_Parser, metavar="COMMAND")
    _solve_parser(sub)
    _compare_parser(sub)
    _build_parsers(sub)
    return p


def _solve_parser(sub) -> None:
    """``snocp solve``'s arguments."""
    s = sub.add_parser(
        "solve",
        help="collect, train, export, then run MPC in every mode and compare",
        description="Build what the problem needs (cached), run its modes on the same seeded "
        "episodes, write plots, steps.csv and metrics.json into <results>/<name>/.",
    )
    _common(s)
    s.add_argument("--goal", type=_goal, metavar="G1,G2", help="goal values for task.goal_indices, e.g. 0.5,-1.0")
    s.add_argument("--episodes", type=int, metavar="N", help="override evaluation.episodes")
    s.add_argument(
        "--modes", type=_modes, metavar="M1,M2", help=f"override evaluation.modes, comma-separated ({help_text()})"
    )
    s.add_argument(
        "--workers",
        type=int,
        default=2,
        metavar="K",
        help="parallel episode processes (default 2; 1 = in this process, for the cleanest timings)",
    )
    s.add_argument("--ray", metavar="ADDRESS", help=ray_help())


def _compare_parser(sub) -> None:
    """``snocp compare``'s arguments."""
    c = sub.add_parser(
        "compare",
        help=f"every controller ({', '.join(COMPARE_MODES)}) on the same episodes",
        description="Every mode on the same episodes: compare.csv, compare.md and plots.",
    )
    _common(c)
    c.add_argument("--episodes", type=int, metavar="N", help="override evaluation.episodes")
    c.add_argument(
        "--workers",
        type=int,
        default=2,
        metavar="K",
        help="parallel episode processes (default 2; 1 = in this process)",
    )
    c.add_argument(
        "--modes",
        type=_modes,
        metavar="M1,M2",
        help=f"the modes to run (default {','.join(COMPARE_MODES)}; any mode of 'snocp solve --help')",
    )
    c.add_argument("--ray", metavar="ADDRESS", help=ray_help())


def _build_parsers(sub) -> None:
    """The arguments of ``train``, ``export``, ``analyze`` and ``sweep``."""
    t = sub.add_parser(
        "train",
        help="collect (or read data.source), train and export the model; no episodes",
        description="Build data, model and exports only. With data.source (a log of a real "
        "system) no plant is needed; drive the model with snocp.load_controller.",
    )
    _common(t)
    t.add_argument("--ray", metavar="ADDRESS", help=ray_help(episodes=False))

    e = sub.add_parser("export", help="build the model and write its CasADi functions (and C code)")
    _common(e, force=False)
    e.add_argument("--codegen", metavar="DIR", help="also write C code for the structured dynamics into DIR")

    a = sub.add_parser("analyze", help="learned A, B against the plant's true Jacobians (docs/jacobians.md)")
    _common(a, force=False)
    a.add_argument(
        "--samples",
        type=int,
        default=200,
        metavar="N",
        help="states per sample set (random, data, closed loop; default 200)",
    )

    w = sub.add_parser(
        "sweep",
        help="a problem's modes on many held-out episodes; --check: the floors of a floors file (docs/seed-sweeps.md)",
    )
    sweep.add_arguments(w)


def _check_modes(problem, modes) -> None:
    for mode in modes:
        if TABLE[mode].needs_oracle and not has_oracle(problem):
            raise ConfigError(
                f"{problem.path}: mode {mode}: no true dynamics for {problem.env.id} "
                "(a Plant with a vector_field, docs/own-system.md)"
            )


def _needs_plant(problem, command: str) -> None:
    if problem.plant is None:
        raise ConfigError(
            f"{problem.path}: env.id: snocp {command} runs episodes on a plant and this problem names "
            "none; drive the model from data.source with snocp.load_controller"
        )


def _join_negative_goal(argv: list[str]) -> list[str]:
    """``--goal -2.7,2.7`` would read as an option; join it as ``--goal=-2.7,2.7``."""
    out, i = [], 0
    while i < len(argv):
        if argv[i] == "--goal" and i + 1 < len(argv) and re.fullmatch(r"-[0-9.][0-9.eE+,-]*", argv[i + 1]):
            out.append(f"--goal={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def _solve(args: argparse.Namespace) -> None:
    """``snocp solve``: the arguments checked against the problem, the run, its table."""
    problem = load_problem(args.problem)
    _needs_plant(problem, "solve")
    if args.episodes is not None and args.episodes < 1:
        raise ConfigError(f"--episodes: expected a positive integer, got {args.episodes}")
    if args.goal is not None and len(args.goal) != len(problem.task.goal_indices):
        raise ConfigError(
            f"--goal: expected {len(problem.task.goal_indices)} values "
            f"(state entries {list(problem.task.goal_indices)}), got {len(args.goal)}"
        )
    if args.goal is not None and not all(math.isfinite(g) for g in args.goal):
        raise ConfigError(f"--goal: expected finite numbers, got {args.goal}")
    _check_modes(problem, args.modes or problem.evaluation.modes)
    if args.workers < 1:
        raise ConfigError(f"--workers: expected a positive integer, got {args.workers}")
    m = solve(
        problem,
        args.results_dir,
        force=args.force,
        goal=args.goal,
        episodes=args.episodes,
        modes=args.modes,
        progress=not args.quiet,
        workers=args.workers,
        ray_address=args.ray,
    )
    print(table(m))
    print(f"results: {m['results_dir']}")


def _compare(args: argparse.Namespace) -> None:
    """``snocp compare``: every mode on the same episodes, the table and where it was written."""
    problem = load_problem(args.problem)
    _needs_plant(problem, "compare")
    if args.workers < 1 or (args.episodes is not None and args.episodes < 1):
        raise ConfigError("--workers/--episodes: expected positive integers")
    if args.modes:
        _check_modes(problem, args.modes)
    rows, info = compare(
        problem,
        args.results_dir,
        args.episodes,
        args.workers,
        args.modes,
        not args.quiet,
        force=args.force,
        ray_address=args.ray,
    )
    print(f"run: {header(info)}")
    print(cache_line(info["cache"]))
    print(text_table(rows))
    print(f"results: {info['results_dir']} (compare.csv, compare.md)")


def _train(args: argparse.Namespace) -> None:
    """``snocp train``: data, model and exports built (or found cached), the model's losses."""
    problem = load_problem(args.problem)
    art = build(problem, args.results_dir, force=args.force, progress=not args.quiet, ray_address=args.ray)
    ck = art.model_info
    print(cache_line(art.cache_summary()))
    print(
        f"model: {ck['samples']} samples, train loss {ck['train_loss']:.4g}, validation loss "
        f"{ck['val_loss']:.4g} ({'built' if 'model' in art.built else 'cached'})"
    )
    print(f"exports: {art.export_dir}")


def _export(args: argparse.Namespace) -> None:
    """``snocp export``: the exports built (or found cached), with ``--codegen`` the C code too."""
    problem = load_problem(args.problem)
    art = build(problem, args.results_dir, progress=not args.quiet)
    print(cache_line(art.cache_summary()))
    print(f"exports: {art.export_dir}")
    if args.codegen:
        path = export.generate_c(art.weights, args.codegen)
        print(f"C code: {path} and {path.with_suffix('.h')}")


def _analyze(args: argparse.Namespace) -> None:
    """``snocp analyze``: the learned A, B against the plant's true Jacobians, as a table."""
    problem = load_problem(args.problem)
    if args.samples < 1:
        raise ConfigError(f"--samples: expected a positive integer, got {args.samples}")
    print(jtable(analyze(problem, args.results_dir, args.samples, 0, not args.quiet)))


_COMMANDS = {  # each command's function (its return value, if any, is the exit status)
    "solve": _solve,
    "compare": _compare,
    "train": _train,
    "export": _export,
    "analyze": _analyze,
    "sweep": sweep.run,
}


def _ray_installed(args: argparse.Namespace) -> None:
    """``--ray`` given: Ray must be importable, checked before any work (a one-line error)."""
    if getattr(args, "ray", None):
        try:
            import ray  # noqa: F401  # deferred: ray
        except ImportError:
            raise ConfigError(RAY_MISSING) from None


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(_join_negative_goal(list(sys.argv[1:] if argv is None else argv)))
    if args.command is None:
        parser.print_help()
        return 2
    interrupts.install()  # SIGTERM unwinds like Ctrl-C, so temporary files are removed
    try:
        _ray_installed(args)
        return _COMMANDS[args.command](args) or 0
    except ConfigError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    except (ValueError, TypeError, OSError) as exc:  # input the schema cannot see (e.g. env kwargs)
        print(f"snocp: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else exc!r}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("snocp: interrupted; finished artifacts are kept, partial ones were discarded", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
