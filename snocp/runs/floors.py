"""The floors file and the baselines a ``snocp sweep --check`` is held against.

The floors file (default ``benchmarks/floors.yaml``) maps a name to a problem file (relative to the
floors file's folder's parent), a seed, an episode count and per-mode floors (a minimum success
rate or env return, a maximum final-error median; a mode's own ``episodes`` in place of the
entry's). Its baselines, ``baselines/<name>.json`` beside it, hold every episode's figures as
``--record`` wrote them, which ``--baseline`` compares a new sweep with episode by episode.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import yaml

from snocp.util.artifacts import write_json
from snocp.util.errors import ConfigError

FLOORS = Path("benchmarks") / "floors.yaml"
# floor name -> (the figure of a mode's summary, whether the floor is a minimum)
FLOOR_KINDS = {
    "success_rate": ("success_rate", True),
    "mean_env_return": ("mean_env_return", True),
    "final_error_median": ("final_error_median", False),
}


def baseline_path(name: str, floors: Path = FLOORS) -> Path:
    """Where ``--record`` writes a floors entry's per-episode figures: beside the floors file."""
    return Path(floors).parent / "baselines" / f"{name}.json"


def changed_episodes(result: dict, baseline: dict, rtol: float = 1e-6) -> list[str]:
    """One line per episode whose figures differ from the recorded baseline's (the same seeds):
    success, steps and solver iterations exactly, final error, closed-loop cost and return to
    ``rtol`` (float noise). A refactor that keeps behaviour passes; any other change is named."""
    out = []
    for mode, records in result["episode_records"].items():
        before = {r["index"]: r for r in baseline.get("episode_records", {}).get(mode, [])}
        if not before:
            out.append(f"{result['name']}: {mode}: no baseline episodes")
            continue
        for r in records:
            b = before.get(r["index"])
            if b is None:
                continue
            diffs = [k for k in ("success", "steps", "iterations") if r[k] != b[k]]
            diffs += [
                k for k in ("final_error", "cost", "env_return") if not np.isclose(r[k], b[k], rtol=rtol, atol=1e-12)
            ]
            if diffs:
                out.append(
                    f"{result['name']}: {mode} episode {r['index']}: "
                    + ", ".join(f"{k} {b[k]:.10g} -> {r[k]:.10g}" for k in diffs)
                )
    return out


def below_floors(result: dict, floors: dict) -> list[str]:
    """One line per figure of ``result`` that falls below its floor (``floors``: mode -> {kind: value})."""
    out = []
    for mode, limits in floors.items():
        got = result["modes"].get(mode)
        if got is None:
            out.append(f"{result['name']}: {mode}: not run")
            continue
        for kind, floor in limits.items():
            if kind == "episodes":
                continue
            key, is_min = FLOOR_KINDS[kind]
            value = got[key]
            if not np.isfinite(value) or (value < floor if is_min else value > floor):
                bound = ">=" if is_min else "<="
                out.append(
                    f"{result['name']}: {mode}: {kind} {value:.4g}, expected {bound} {floor:g} "
                    f"({got['successes']}/{got['episodes']} episodes of seed {result['seed']})"
                )
    return out


def load_floors(path: Path = FLOORS) -> dict:
    """The floors file: problem name -> {problem, seed, episodes, ci, floors: {mode: {kind: value}}}
    (a mode's ``episodes`` in place of the problem's)."""
    if not Path(path).is_file():
        raise ConfigError(f"--floors: no such file {str(path)!r}")
    table = yaml.safe_load(Path(path).read_text()) or {}
    for name, entry in table.items():
        for mode, limits in entry["floors"].items():
            bad = set(limits) - set(FLOOR_KINDS) - {"episodes"}
            if bad:
                raise ConfigError(
                    f"{path}: {name}.floors.{mode}: unknown floor {sorted(bad)[0]!r}, "
                    f"expected one of {', '.join(FLOOR_KINDS)}"
                )
    return table


def record_baseline(name: str, entry: dict, results: list[dict], floors: Path) -> None:
    merged = {
        "name": name,
        "seed": entry["seed"],
        "model": results[-1]["model"],
        "episode_records": {m: r["episode_records"][m] for r in results for m in r["episode_records"]},
    }
    path = baseline_path(name, floors)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json(path, merged)
    print(f"recorded: {baseline_path(name, floors)}")


def against_baseline(name: str, results: list[dict], floors: Path) -> list[str]:
    path = baseline_path(name, floors)
    if not path.exists():
        return [f"{name}: no baseline at {path} (record one with --check --record)"]
    baseline = json.loads(path.read_text())
    changed = [line for r in results for line in changed_episodes(r, baseline)]
    print(f"{name}: {len(changed)} episode(s) changed against {path}")
    return changed
