"""Which model the aggregation rounds hand on (``data.aggregation.select``).

- ``best``: the model whose own closed loop did best, judged on the episodes it drove (round
  r + 1's noisy episodes for the model of round r).
- ``monotone``: every model is scored on one fixed set of episodes (:func:`score`: the
  aggregation's seed, no exploration noise, the same starts and goals for every model), and a
  round's model replaces the incumbent only if it does at least as well there (:func:`at_least_as_good`);
  the next round collects with the incumbent. The selected model's closed loop on that set so
  never gets worse from one round to the next, whatever a retraining did.

The order is the same for both: the higher success rate, then the lower final-error median.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from snocp.problem import Problem
from snocp.runs.round_episodes import closed_loop_episodes, figures
from snocp.util.artifacts import LockChain, write_json


def rank(figures: dict) -> tuple[float, float]:
    """The sort key of a model's closed-loop figures: success first, then the final error."""
    return (figures["success_rate"], -figures["final_error_median"])


def select(measured: list[dict]) -> int:
    """The index of the best model: measured[k] the figures of the episodes model k drove (k = 0
    the first model); the highest success, then the lowest final-error median, then the latest."""
    return max(range(len(measured)), key=lambda k: (*rank(measured[k]), k))


def at_least_as_good(candidate: dict, incumbent: dict) -> bool:
    """Whether ``candidate``'s figures on the selection set rank at least as high as ``incumbent``'s."""
    return rank(candidate) >= rank(incumbent)


def score(
    problem: Problem,
    model_hash: str,
    export_dir: Path,
    checkpoint: dict | None,
    cache: Path,
    blob: str,
    *,
    force: bool,
    progress: bool,
    locks: LockChain,
    ray_address: str | None = None,
) -> dict:
    """The closed-loop figures of the model ``model_hash`` (exported in ``export_dir``) on the
    selection set (round 0 of :mod:`snocp.runs.round_episodes`), cached in
    ``<cache>/select-<hash>.json`` under a hash of the model's and of ``blob`` (what the
    closed loop depends on: ``snocp.runs.aggregate.loop_blob``)."""
    h = hashlib.sha256(f"selection set of {model_hash}: {blob}".encode()).hexdigest()[:12]
    path = cache / f"select-{h}.json"
    locks.take(path)
    if not force and path.exists():
        return json.loads(path.read_text())
    scores = figures(closed_loop_episodes(problem, export_dir, checkpoint, 0, progress, ray_address))
    write_json(path, scores)
    return scores
