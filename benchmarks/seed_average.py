"""The training seed's spread, and what averaging seeds buys: a problem's first model (no
aggregation rounds) trained with each of ``--train-seeds`` (each draws its own initial weights,
batches and train/validation split; everything else is the file's), then the mean of every subset
of two or more of those models as one net, all run on the same held-out episodes.

The mean of structured models is structured (A = mean A_k, B = mean B_k), and
``snocp.model.members.average`` writes it as one net K times as wide, the form
``model.ensemble`` exports; so this measures what an ensemble of independently trained members
would give, and the spread that a single model's figure is one draw from. The models are cached
as the pipeline's (``train.seed`` is in their hash); an average is built in seconds.

    python benchmarks/seed_average.py [--problem problems/chain10_reach.yaml] [--train-seeds 0 1 2]
                                      [--seeds 2 3 4 5] [--episodes 20] [--mode structured]
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from heldout import held_out

from snocp.data import dataset as dataset_mod
from snocp.model.members import average
from snocp.model.train import save_checkpoint
from snocp.problem import load_problem
from snocp.runs.cache import Artifacts, export
from snocp.runs.pipeline import build

ROOT = Path(__file__).resolve().parents[1]


def averaged(arts: list[Artifacts], problem, results_dir: str) -> Artifacts:
    """The mean of the models of ``arts`` (snocp.model.members.average, as ``train.members`` makes it) as
    one cached checkpoint and export."""
    ckpts = [a.checkpoint for a in arts]
    h = hashlib.sha256(("mean of " + " ".join(c["hash"] for c in ckpts)).encode()).hexdigest()[:12]
    cache = Path(results_dir) / "cache"
    checkpoint = average(ckpts, dataset_mod.load(arts[0].data_path), problem.train)
    checkpoint["hash"] = h
    ckpt_path = cache / f"model-{h}.pt"
    save_checkpoint(checkpoint, ckpt_path)
    export_hash = hashlib.sha256(f"{h} fd_method={problem.ocp.fd_method}".encode()).hexdigest()[:12]
    export_dir = cache / f"export-{export_hash}"
    export(checkpoint, export_dir, export_hash, problem.ocp.fd_method)
    return Artifacts(arts[0].data_path, ckpt_path, export_dir, checkpoint, [])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--problem", default=str(ROOT / "problems" / "chain10_reach.yaml"))
    ap.add_argument("--results-dir", default="results")
    ap.add_argument("--train-seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--seeds", type=int, nargs="+", default=[2, 3, 4, 5], help="held-out episode seeds")
    ap.add_argument("--episodes", type=int, default=20, help="episodes per seed")
    ap.add_argument("--mode", default="structured")
    args = ap.parse_args()
    problem = load_problem(args.problem)
    if problem.evaluation.seed in args.seeds:
        raise SystemExit(f"--seeds: {problem.evaluation.seed} is {args.problem}'s evaluation.seed (not held out)")
    first = replace(problem, data=replace(problem.data, aggregation=None))
    arts = {}
    for s in args.train_seeds:
        t0 = time.monotonic()
        arts[s] = build(replace(first, train=replace(first.train, seed=s)), args.results_dir)
        print(
            f"train.seed {s}: model {arts[s].model_info['hash']}, validation loss "
            f"{arts[s].model_info['val_loss']:.4g} ({time.monotonic() - t0:.0f} s)",
            flush=True,
        )
    print(
        f"{args.problem}: first models (no aggregation), mode {args.mode}, {args.episodes} episodes per "
        f"held-out seed {args.seeds}"
    )
    print(
        "| model | train seeds | "
        + " | ".join(f"seed {s}" for s in args.seeds)
        + " | all | success | final error median |"
    )
    print("|---" * (len(args.seeds) + 5) + "|")
    singles = []
    for k in range(1, len(args.train_seeds) + 1):
        for subset in itertools.combinations(args.train_seeds, k):
            art = arts[subset[0]] if k == 1 else averaged([arts[s] for s in subset], problem, args.results_dir)
            counts, errors = held_out(problem, art, args.seeds, args.episodes, args.mode)
            total, n = sum(counts), args.episodes * len(args.seeds)
            if k == 1:
                singles.append(total)
            name = "one model" if k == 1 else f"mean of {k}"
            print(
                f"| {name} | {' '.join(map(str, subset))} | "
                + " | ".join(map(str, counts))
                + f" | {total}/{n} | {total / n:.2f} | {np.median(errors):.4f} |",
                flush=True,
            )
    print(
        f"single models: mean {np.mean(singles):.1f}, min {min(singles)}, max {max(singles)} "
        f"of {args.episodes * len(args.seeds)}"
    )


if __name__ == "__main__":
    main()
