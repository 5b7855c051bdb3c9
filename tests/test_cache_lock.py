"""Runs at once on one results folder: each cache entry is built once, under its lock
(snocp.util.artifacts), the other runs wait and reuse it; a killed holder never blocks a later run."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from snocp.model import train
from snocp.problem import load_problem
from snocp.runs.cache import hashes
from snocp.util.artifacts import entry_lock
from tests.conftest import ROOT, small_arm_config, write_problem

TIMEOUT_S = 120  # generous: the machine may be loaded; a run takes a few seconds

HOLD = (
    "import sys, time\n"
    "from snocp.util.artifacts import entry_lock\n"
    "with entry_lock(sys.argv[1]):\n"
    "    print('locked', flush=True)\n"
    "    time.sleep(600)\n"
)


def tiny_problem(tmp_path: Path) -> Path:
    cfg = small_arm_config()
    cfg["data"].update(trajectories=20, max_steps=50)
    cfg["train"]["epochs"] = 3
    return write_problem(tmp_path / "p.yaml", cfg)


def start_train(problem: Path, results: Path, err: Path) -> subprocess.Popen:
    """``snocp train`` in a process of its own, stderr to the file ``err`` (read while it runs)."""
    cmd = [sys.executable, "-m", "snocp.cli", "train", str(problem), "--results-dir", str(results)]
    with open(err, "w") as fh:
        return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=fh, text=True)


def wait_for(err: Path, text: str, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + TIMEOUT_S
    while text not in err.read_text():
        assert proc.poll() is None, f"exited {proc.returncode} before {text!r}: {err.read_text()[-1000:]}"
        assert time.monotonic() < deadline, f"no {text!r} in: {err.read_text()[-1000:]}"
        time.sleep(0.05)


def built(stdout: str) -> list[str]:
    """The entries a run's cache line says it built."""
    m = re.search(r"^cache: reused .*; built (.*)$", stdout, re.M)
    assert m, stdout
    return [] if m.group(1) == "nothing" else m.group(1).split(", ")


def test_two_runs_at_once_build_each_artifact_once(tmp_path):
    """Both runs start on an empty cache and wait on the data's lock (held here), so both race for
    it at the same moment: one builds data, model and export, the other waits and reuses them."""
    problem_path = tiny_problem(tmp_path)
    problem = load_problem(problem_path)
    h = hashes(problem)
    results = tmp_path / "r"
    cache = results / "cache"
    data_path = cache / f"data-{h['data']}.npz"
    errs = [tmp_path / "a.err", tmp_path / "b.err"]
    with entry_lock(data_path, progress=False):
        runs = [start_train(problem_path, results, e) for e in errs]
        for proc, err in zip(runs, errs):
            wait_for(err, f"waiting for {data_path}: another snocp run is building it", proc)
    outs = [proc.communicate(timeout=TIMEOUT_S)[0] for proc in runs]
    stderrs = [e.read_text() for e in errs]
    assert [proc.returncode for proc in runs] == [0, 0], stderrs
    lists = sorted((built(out) for out in outs), key=len)
    assert lists == [[], ["data", "model", "export"]], outs
    assert sum(" (built)" in out for out in outs) == 1 and sum(" (cached)" in out for out in outs) == 1, outs
    assert sum(err.count("training the structured model") for err in stderrs) == 1, stderrs
    assert sum(err.count("collecting ") for err in stderrs) == 1, stderrs
    waiter = stderrs[[built(out) for out in outs].index([])]
    for entry in (data_path, cache / f"model-{h['model']}.pt"):  # it waited for the model's training too
        assert waiter.count(f"waiting for {entry}: another snocp run is building it") == 1, waiter
    # the same model: one checkpoint of the problem's hash, one export of it, nothing else left
    exports = {re.search(r"^exports: (.*)$", out, re.M).group(1) for out in outs}
    assert exports == {str(cache / f"export-{h['export']}")}, outs
    assert sorted(p.name for p in cache.iterdir()) == [
        data_path.name,
        f"export-{h['export']}",
        f"model-{h['model']}.pt",
    ]
    assert train.load_checkpoint(cache / f"model-{h['model']}.pt")["hash"] == h["model"]


def test_a_killed_holder_does_not_block_a_later_run(tmp_path):
    """flock is released by the kernel when its holder dies: a holder killed with SIGKILL leaves
    its lock file, and neither a later holder nor a run waiting on one is blocked by it."""
    problem_path = tiny_problem(tmp_path)
    h = hashes(load_problem(problem_path))
    results = tmp_path / "r"
    data_path = results / "cache" / f"data-{h['data']}.npz"
    lock_path = data_path.with_name(data_path.name + ".lock")

    def hold() -> subprocess.Popen:
        proc = subprocess.Popen(
            [sys.executable, "-c", HOLD, str(data_path)], cwd=ROOT, stdout=subprocess.PIPE, text=True
        )
        assert proc.stdout.readline().strip() == "locked"  # (blocks until it holds the lock)
        return proc

    first = hold()
    first.kill()
    first.wait(timeout=TIMEOUT_S)
    assert lock_path.exists()  # left behind by the killed holder: stale, but not locked
    second = hold()  # takes it at once
    err = tmp_path / "train.err"
    try:
        run = start_train(problem_path, results, err)
        wait_for(err, f"waiting for {data_path}: another snocp run is building it", run)
        time.sleep(0.5)
        assert run.poll() is None  # blocked while the holder lives
        second.send_signal(signal.SIGKILL)
        second.wait(timeout=TIMEOUT_S)
        out, _ = run.communicate(timeout=TIMEOUT_S)
    finally:
        second.kill()
    assert run.returncode == 0, err.read_text()[-1000:]
    assert built(out) == ["data", "model", "export"], out
    assert not list(results.glob("cache/*.lock")) and not list(results.glob("cache/.*"))


def test_a_signal_while_waiting_exits_cleanly(tmp_path):
    """SIGTERM (as Ctrl-C) to a run waiting for a lock: status 130, one line, nothing built."""
    problem_path = tiny_problem(tmp_path)
    h = hashes(load_problem(problem_path))
    results = tmp_path / "r"
    data_path = results / "cache" / f"data-{h['data']}.npz"
    err = tmp_path / "train.err"
    with entry_lock(data_path, progress=False):
        run = start_train(problem_path, results, err)
        wait_for(err, "waiting for", run)
        run.send_signal(signal.SIGTERM)
        run.communicate(timeout=30)
        text = err.read_text()
        assert run.returncode == 130, text
        assert "Traceback" not in text and "interrupted" in text, text
    assert list((results / "cache").iterdir()) == []


def test_waiting_is_said_once_and_not_when_quiet(tmp_path, capsys):
    """A waiter says so in one line (not again when the holder's lock file is replaced), and
    nothing with progress off; it gets the lock only once the holder lets it go."""
    entry = tmp_path / "cache" / "model-x.pt"
    for progress in (True, False):
        got = threading.Event()

        def wait(progress: bool = progress, got: threading.Event = got) -> None:
            with entry_lock(entry, progress=progress):
                got.set()

        err = ""
        with entry_lock(entry, progress=False):
            waiter = threading.Thread(target=wait)
            waiter.start()
            deadline = time.monotonic() + 0.5 if not progress else time.monotonic() + TIMEOUT_S
            while time.monotonic() < deadline and "waiting for" not in err:  # (progress: until it says so)
                err += capsys.readouterr().err
                time.sleep(0.05)
            assert not got.is_set()
        waiter.join(timeout=10)
        assert got.is_set()
        lines = (err + capsys.readouterr().err).splitlines()
        assert lines == ([f"waiting for {entry}: another snocp run is building it"] if progress else []), lines
    assert list((tmp_path / "cache").iterdir()) == []
