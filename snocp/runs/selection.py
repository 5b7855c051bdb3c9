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
from collections.abc import Callable
from pathlib import Path

from snocp.problem import Problem
from snocp.runs.cache import Artifacts
from snocp.runs.round_episodes import RoundWorkers, closed_loop_episodes, figures
from snocp.util.artifacts import LockChain, write_json


def rank(scores: dict) -> tuple[float, float]:
    """The sort key of a model's closed-loop figures: success first, then the final error."""
    return (scores["success_rate"], -scores["final_error_median"])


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
    shared: RoundWorkers | None = None,
) -> dict:
    """The closed-loop figures of the model ``model_hash`` (exported in ``export_dir``) on the
    selection set (round 0 of :mod:`snocp.runs.round_episodes`), cached in
    ``<cache>/select-<hash>.json`` under a hash of the model's and of ``blob`` (what the
    closed loop depends on: ``snocp.runs.aggregate.loop_blob``); the episodes on ``shared``'s
    processes when it has any."""
    h = hashlib.sha256(f"selection set of {model_hash}: {blob}".encode()).hexdigest()[:12]
    path = cache / f"select-{h}.json"
    locks.take(path)
    if not force and path.exists():
        return json.loads(path.read_text())
    scores = figures(closed_loop_episodes(problem, export_dir, checkpoint, 0, progress, ray_address, shared=shared))
    write_json(path, scores)
    return scores


class Monotone:
    """``select: monotone`` along the rounds: the incumbent (the selected model, which the next
    round collects with) and its figures on the selection set. ``scored(model_hash, artifacts)``
    gives a model's figures there (:func:`score`)."""

    def __init__(self, first: Artifacts, scored: Callable[[str, Artifacts], dict]):
        self.scored = scored
        self.model, self.round = first, 0
        self.figures = self.first = scored(first.checkpoint["hash"], first)

    def offer(self, r: int, model_hash: str, candidate: Artifacts) -> dict:
        """Score round r's model; it becomes the incumbent if at least as good. Returns the
        round's selection entries for metrics.json."""
        scores = self.scored(model_hash, candidate)
        adopted = at_least_as_good(scores, self.figures)
        if adopted:
            self.model, self.round, self.figures = candidate, r, scores
        return {
            "selection_set_success": scores["success_rate"],
            "selection_set_final_error": scores["final_error_median"],
            "adopted": adopted,
            "selected_round": self.round,
            "selected_success": self.figures["success_rate"],
        }

    @staticmethod
    def line(r: int, entry: dict) -> str:
        """The progress line of round r's selection entry."""
        k = entry["selected_round"]
        kept = "adopted" if entry["adopted"] else f"kept the {'first model' if k == 0 else f'model of round {k}'}"
        return f"round {r}: its model {entry['selection_set_success']:.2f} on the selection set; {kept}"

    def selection(self, seed: int) -> dict:
        """The ``selection`` entry of metrics.json: which model, and its figures on the set."""
        return {
            "select": "monotone",
            "selected_round": self.round,
            "first_model_success": self.first["success_rate"],
            "selection_set": {"seed": seed, **self.figures},
        }
