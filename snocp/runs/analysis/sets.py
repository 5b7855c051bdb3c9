"""The state sets of the analysis: ``random`` (uniform in the OCP's boxes), ``data`` (samples of
the training set) and ``closed_loop`` (the states a controller visited, read from the latest
``snocp solve`` run's steps.csv), and for the analysis without a truth the solve run's transitions."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from snocp.problem import Problem
from snocp.runs.folders import latest

SETS = ("random", "data", "closed_loop")  # and closed_loop_autodiff when steps.csv has autodiff rows


def random_set(problem: Problem, dataset, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, list]:
    """``n`` states uniform in the OCP's state box (the dataset's 1st-99th percentile where a bound
    is infinite) and controls uniform in its control box, with notes on the bounds replaced."""
    lo, hi = np.array(problem.ocp.x_lower, float), np.array(problem.ocp.x_upper, float)
    notes = []
    p1, p99 = np.percentile(dataset.x, 1, axis=0), np.percentile(dataset.x, 99, axis=0)
    for i in range(problem.nx):
        if not np.isfinite(lo[i]) or not np.isfinite(hi[i]):
            notes.append(f"state {i}: OCP bound infinite, used the dataset's 1st-99th percentile")
        lo[i] = lo[i] if np.isfinite(lo[i]) else p1[i]
        hi[i] = hi[i] if np.isfinite(hi[i]) else p99[i]
    x = rng.uniform(lo, hi, size=(n, problem.nx))
    u = rng.uniform(problem.ocp.u_lower, problem.ocp.u_upper, size=(n, problem.nu))
    return x, u, notes


def _steps_rows(problem: Problem, results_dir: Path, mode: str) -> tuple[Path, list, str | None]:
    """(path, the rows of ``mode``, None) of the latest solve run's steps.csv, or (path, [], why skipped).
    Columns by position (steps.csv names them after the plant's labels): mode, episode, step,
    then the N states and the M controls."""
    path = latest(results_dir, problem.name, "solve") / "steps.csv"
    if problem.plant is None:
        return path, [], "skipped: no plant to run (a model learned from data.source alone)"
    if not path.exists():
        return path, [], f"skipped: {path} does not exist (run `snocp solve` first)"
    nx, nu = problem.nx, problem.nu
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        head = next(reader, [])
        if len(head) < 3 + nx + nu or head[0] != "mode":
            return (
                path,
                [],
                (
                    f"skipped: {path} has {len(head)} columns, expected mode, episode, step, "
                    f"{nx} states and {nu} controls"
                ),
            )
        return path, [r for r in reader if r and r[0] == mode], None


def closed_loop_set(
    problem: Problem, results_dir: Path, checkpoint: dict, n: int, rng: np.random.Generator, mode: str = "structured"
) -> tuple[np.ndarray | None, np.ndarray | None, list]:
    """(x, u, notes) of the latest solve run's ``mode`` steps, at most ``n`` of them, or (None, None,
    [why skipped]); the notes say when the run's model is not the analysed ``checkpoint``."""
    nx, nu = problem.nx, problem.nu
    path, rows, why = _steps_rows(problem, results_dir, mode)
    if why is not None:
        return None, None, [why]
    if not rows:
        return None, None, [f"skipped: {path} has no rows of mode {mode}"]
    x = np.array([[float(v) for v in r[3 : 3 + nx]] for r in rows])
    u = np.array([[float(v) for v in r[3 + nx : 3 + nx + nu]] for r in rows])
    notes = [f"{len(rows)} {mode}-mode steps in {path}"]
    if len(x) > n:
        idx = np.sort(rng.choice(len(x), n, replace=False))
        x, u = x[idx], u[idx]
        notes.append(f"subsampled to {n}")
    metrics_path = path.with_name("metrics.json")
    try:
        run_hash = json.loads(metrics_path.read_text())["model"]["hash"]
    except (OSError, ValueError, KeyError, TypeError):
        run_hash = None
    if run_hash != checkpoint.get("hash"):
        if _same_weights(results_dir / "cache" / f"model-{run_hash}.pt", checkpoint):
            notes.append(
                f"the run was made with model {run_hash} (per {metrics_path.name}), whose weights are "
                f"identical to the analysed {checkpoint.get('hash')} (only the hash differs)"
            )
        else:
            notes.append(
                f"the run was made with model {run_hash} (per {metrics_path.name}), not the analysed "
                f"{checkpoint.get('hash')}: the states are those another model's controller visited"
            )
    return x, u, notes


def _same_weights(path: Path, checkpoint: dict) -> bool:
    """Whether the cached checkpoint at ``path`` has exactly the weights of ``checkpoint``."""
    if not path.exists():
        return False
    from snocp.model.train import load_checkpoint  # deferred: torch

    try:
        ckpt = load_checkpoint(path)
        other = ckpt["state_dict"]
    except Exception:  # noqa: BLE001 (an unreadable checkpoint is simply not the same)
        return False

    def offset(c: dict) -> tuple:
        return tuple(float(v) for v in (c["model"].get("state_offset") or [0.0] * c["nx"]))

    if ckpt.get("nx") != checkpoint.get("nx") or offset(ckpt) != offset(checkpoint):
        return False
    mine = checkpoint["state_dict"]
    keys = [k for k in mine if not k.endswith("x_offset")]
    return all(
        k in other and tuple(other[k].shape) == tuple(mine[k].shape) and bool((other[k] == mine[k]).all()) for k in keys
    )


def transitions(problem: Problem, results_dir: Path, mode: str = "structured") -> tuple:
    """(x, u, (x_next - x) / dt, notes) of the latest solve run's ``mode`` episodes: the plant's own
    one-step quotients at the states the controller visited (no state setter needed)."""
    nx, nu = problem.nx, problem.nu
    path, rows, why = _steps_rows(problem, results_dir, mode)
    if why is not None:
        return None, None, None, [why]
    x, u, xdot = [], [], []
    for a, b in zip(rows, rows[1:]):  # consecutive steps of one episode
        if a[1] == b[1] and int(b[2]) == int(a[2]) + 1 and all(v != "" for v in a[3 : 3 + nx + nu]):
            xa, xb = np.array(a[3 : 3 + nx], float), np.array(b[3 : 3 + nx], float)
            x.append(xa)
            u.append(np.array(a[3 + nx : 3 + nx + nu], float))
            xdot.append((xb - xa) / problem.env.dt)
    if not x:
        return None, None, None, [f"skipped: {path} has no consecutive {mode}-mode steps"]
    return np.array(x), np.array(u), np.array(xdot), [f"{len(x)} {mode}-mode transitions in {path}"]


def truth_sets(
    problem: Problem, results_dir: Path, checkpoint: dict, dataset, samples: int, seed: int
) -> tuple[dict[str, tuple], np.ndarray]:
    """The sets compared with the truth, name -> (x, u, notes) (x None where skipped), and the
    indices of the ``data`` set's samples in ``dataset``. Each set draws from its own stream of ``seed``."""
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(len(SETS) + 1)]
    sets: dict[str, tuple] = {}
    x, u, notes = random_set(problem, dataset, samples, rngs[0])
    sets["random"] = (x, u, ["uniform in the OCP's state and control boxes", *notes])
    idx = np.sort(rngs[1].choice(dataset.samples, min(samples, dataset.samples), replace=False))
    sets["data"] = (dataset.x[idx], dataset.u[idx], [f"{len(idx)} of the {dataset.samples} training-set samples"])
    sets["closed_loop"] = closed_loop_set(problem, results_dir, checkpoint, samples, rngs[2])
    extra = closed_loop_set(problem, results_dir, checkpoint, samples, rngs[3], mode="autodiff")
    if extra[0] is not None:  # for contrast: the states the autodiff controller visited
        sets["closed_loop_autodiff"] = extra
    return sets, idx


def model_only_sets(problem: Problem, results_dir: Path, dataset, samples: int, seed: int) -> dict[str, tuple]:
    """The sets of the analysis without a truth, name -> (x, u, xdot, notes) (x None where skipped):
    training-set samples with their xdot, and the latest solve run's structured transitions."""
    rng = np.random.default_rng(seed)
    sets = {}
    idx = np.sort(rng.choice(dataset.samples, min(samples, dataset.samples), replace=False))
    sets["data"] = (
        dataset.x[idx],
        dataset.u[idx],
        dataset.xdot[idx],
        [f"{len(idx)} of the {dataset.samples} training-set samples"],
    )
    x, u, xdot, notes = transitions(problem, Path(results_dir))
    if x is not None and len(x) > samples:
        keep = np.sort(rng.choice(len(x), samples, replace=False))
        x, u, xdot = x[keep], u[keep], xdot[keep]
        notes.append(f"subsampled to {samples}")
    sets["closed_loop"] = (x, u, xdot, notes)
    return sets
