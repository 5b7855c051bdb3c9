"""A dataset of (x, u, xdot) samples with their trajectory index, and its file (``.npz``)."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

import numpy as np

from snocp.util.artifacts import atomic_path


@dataclass
class Dataset:
    x: np.ndarray  # (S, N) states
    u: np.ndarray  # (S, M) controls
    xdot: np.ndarray  # (S, N) finite-difference derivatives
    traj: np.ndarray  # (S,) trajectory index of each sample
    meta: dict

    @property
    def samples(self) -> int:
        return int(self.x.shape[0])


def concat(parts: list[Dataset]) -> Dataset:
    """One dataset of several, trajectory indices kept apart."""
    return Dataset(
        *(np.concatenate([getattr(p, k) for p in parts]) for k in ("x", "u", "xdot", "traj")),
        meta={
            "samples": int(sum(p.samples for p in parts)),
            **({"dt": parts[0].meta["dt"]} if parts and parts[0].meta.get("dt") else {}),
        },
    )


def tail(dataset: Dataset, start: int) -> Dataset:
    """The samples from index ``start`` on (e.g. the closed-loop rounds' after the random data)."""
    return Dataset(*(getattr(dataset, k)[start:] for k in ("x", "u", "xdot", "traj")), meta={})


def save(dataset: Dataset, path: str | os.PathLike) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(
                fh,
                x=dataset.x,
                u=dataset.u,
                xdot=dataset.xdot,
                traj=dataset.traj,
                meta=np.array(json.dumps(dataset.meta)),
            )


def load(path: str | os.PathLike) -> Dataset:
    with np.load(path) as z:
        return Dataset(z["x"], z["u"], z["xdot"], z["traj"], json.loads(str(z["meta"])))
