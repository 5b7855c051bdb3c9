"""Do a model's members (``train.members``) disagree where the model errs? On each aggregation
round's new transitions (the closed loop's own data, which the model before the round never
trained on), the members' disagreement against the error of their mean, sample by sample.

For round r = 1..R of ``data.aggregation``, the model is the one trained before the round (the
first model for r = 1, else round r - 1's) and the samples are round r's transitions. Per sample,
with every xdot entry divided by its standard deviation over the round's samples:

- disagreement: the norm of the members' standard deviation around their mean;
- error: the norm of the mean's error to the recorded xdot.

Prints per round the Spearman rank correlation of the two, the error of the tenth of the samples
the members disagree on most against the error of all, and the share of the tenth with the
largest error that the tenth with the largest disagreement finds (0.1 by chance). A high
correlation says the spread marks where the model is unsure, the PETS premise for choosing where
to collect or where to trust a plan.

    python benchmarks/ensemble_disagreement.py PROBLEM [--set FIELD=VALUE ...] [--results-dir results]

Builds nothing: the problem's model, its members and its rounds must be in the cache (run
``snocp solve`` or ``snocp sweep`` with the same ``--set`` first).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from snocp.data import dataset as dataset_mod
from snocp.model import members as members_mod
from snocp.model import train as train_mod
from snocp.problem import load_problem
from snocp.runs.aggregate import round_hashes
from snocp.runs.cache import hashes


def rank(v: np.ndarray) -> np.ndarray:
    return np.argsort(np.argsort(v)).astype(float)


def figures(checkpoint: dict, x: np.ndarray, u: np.ndarray, xdot: np.ndarray) -> dict:
    scale = xdot.std(axis=0) + 1e-12
    disagreement = members_mod.disagreement(checkpoint, x, u, scale)
    with torch.no_grad():
        mean = train_mod.build_model(checkpoint)(torch.from_numpy(x).double(), torch.from_numpy(u).double()).numpy()
    error = np.linalg.norm((mean - xdot) / scale, axis=1)
    tenth = max(1, len(x) // 10)
    top_d, top_e = np.argsort(-disagreement)[:tenth], np.argsort(-error)[:tenth]
    return {
        "samples": len(x),
        "spearman": float(np.corrcoef(rank(disagreement), rank(error))[0, 1]),
        "error_ratio": float(error[top_d].mean() / error.mean()),
        "overlap": len(np.intersect1d(top_d, top_e)) / tenth,
        "disagreement_median": float(np.median(disagreement)),
        "error_median": float(np.median(error)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("problem")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    ap.add_argument("--results-dir", default="results")
    a = ap.parse_args(argv)
    problem = load_problem(a.problem, settings=a.set)
    if problem.data.aggregation is None or problem.train.members < 2:
        print(f"{a.problem}: needs data.aggregation and train.members >= 2", file=sys.stderr)
        return 2
    cache = Path(a.results_dir) / "cache"
    model_path = cache / f"model-{hashes(problem)['model']}.pt"
    if not model_path.exists():
        print(f"{model_path}: not built (run snocp solve with the same settings first)", file=sys.stderr)
        return 2
    before = train_mod.load_checkpoint(model_path)
    print(f"{a.problem}: {len(before['members'])} members; per round, its new transitions under the model before it")
    print("| round | samples | Spearman | error of the top tenth by disagreement / all | top tenths' overlap |")
    print("|---|---|---|---|---|")
    for r, h in enumerate(round_hashes(problem, before["hash"]), start=1):
        data_path, ckpt_path = cache / f"round-{h}.npz", cache / f"round-{h}.pt"
        if not (data_path.exists() and ckpt_path.exists()):
            print(f"(round {r} is not in the cache: stopped)")
            break
        d = dataset_mod.load(data_path)
        s = figures(before, d.x, d.u, d.xdot)
        print(f"| {r} | {s['samples']} | {s['spearman']:.2f} | {s['error_ratio']:.2f} | {s['overlap']:.2f} |")
        before = train_mod.load_checkpoint(ckpt_path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
