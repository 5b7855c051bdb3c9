"""Bad problem files get one clear line naming the file and the field, and exit status 2."""

from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from snocp.problem import ConfigError, load_problem

ROOT = Path(__file__).resolve().parents[1]
BASE = yaml.safe_load((ROOT / "problems" / "arm_reach.yaml").read_text())


def _with(path: str, value):
    cfg = copy.deepcopy(BASE)
    keys = path.split(".")
    node = cfg
    for k in keys[:-1]:
        node = node[k]
    if value is _DELETE:
        del node[keys[-1]]
    else:
        node[keys[-1]] = value
    return cfg


_DELETE = object()

CASES = [
    ("ocp.fd_ipopt", [1, 2], "ocp.fd_ipopt: expected a mapping of IPOPT options, got list"),
    (
        "ocp.fd_method",
        "centre",
        "ocp.fd_method: expected one of forward, backward, central, smoothing, got 'centre' (did you mean 'central'?)",
    ),
    ("train.normalize_loss", "yes", "train.normalize_loss: expected true or false, got 'yes'"),
    ("data.hold_steps", 0, "data.hold_steps: expected a positive integer, got 0"),
    (
        "data.control_scales",
        [1.0, 0.0],
        "data.control_scales: expected numbers in (0, 1] (fractions of the control box), got [1.0, 0.0]",
    ),
    ("data.control_scales", 0.5, "data.control_scales: expected a non-empty list of numbers, got 0.5"),
    ("ocp.horizon", -3, "ocp.horizon: expected a positive integer, got -3"),
    ("ocp.horizon", 2.5, "ocp.horizon: expected an integer, got 2.5"),
    ("env.dt", 0, "env.dt: expected a positive number, got 0.0"),
    ("env.dt", ".nan", "env.dt: expected a finite number"),
    (
        "env.id",
        "snocp/TwoLinkArm-v1",
        "env.id: 'snocp/TwoLinkArm-v1' is not a registered gymnasium id (did you mean 'snocp/TwoLinkArm-v0'?)",
    ),
    ("env.kwargs.substeps", "abc", "env.kwargs.substeps: expected an integer, got 'abc'"),
    ("env.kwargs.max_torque", float("nan"), "env.kwargs.max_torque: expected a finite number, got nan"),
    (
        "env.kwargs.max_torqe",
        1.0,
        "env.kwargs.max_torqe: unknown keyword of snocp/TwoLinkArm-v0 (did you mean 'max_torque'?)",
    ),
    (
        "env.kwargs.max_episode_steps",
        2.5,
        "env.kwargs.max_episode_steps: expected a positive integer (gymnasium's TimeLimit), got 2.5",
    ),
    ("env.kwargs.dt", 0.1, "env.kwargs.dt: set the time step as env.dt"),
    ("env.import", 3, "env.import: expected a module name or .py path, or a list of them, got 3"),
    ("env.import", "no_such_module_xyz", "env.import: cannot import 'no_such_module_xyz': ModuleNotFoundError"),
    ("env.entry_point", "nocolon", "env.entry_point: expected 'module:Class' (or 'file.py:Class'), got 'nocolon'"),
    ("ocp.wrap_angles", "yes", "ocp.wrap_angles: expected true or false, got 'yes'"),
    ("ocp.wrap_angles", None, "ocp.wrap_angles: expected true or false, got None"),
    ("ocp.stage_cost", "nocolon", "ocp.stage_cost: expected 'module:function' (or 'file.py:function'), got 'nocolon'"),
    (
        "task.goal_state",
        [0.0, 0.0, 0.0],
        "task.goal_state: expected 4 entries (as ocp.Q, ocp.Q_terminal, ocp.x_lower, ocp.x_upper), got 3",
    ),
    (
        "data.source",
        "log.csv",
        "data.trajectories: data.source is set: the data come from that file, not from collection",
    ),
    ("ocp.Q", [1.0, 1.0], "ocp.Q: expected 4 entries, got 2"),
    ("ocp.R", [0.1, -1.0], "ocp.R: entry 1: expected a number >= 0.0, got -1.0"),
    ("ocp.u_upper", [-2.0, 1.5], "ocp.u_upper: entry 0: expected u_lower <= u_upper, got -1.5 > -2.0"),
    ("ocp.x_lower", [0, 0, 0, "a"], "ocp.x_lower: entry 3: expected a number, got 'a'"),
    ("ocp.horizn", 5, "ocp.horizn: unknown key (did you mean 'horizon'?)"),
    (
        "model.activation",
        "tanhh",
        "model.activation: expected one of tanh, relu, softplus, sigmoid, got 'tanhh' (did you mean 'tanh'?)",
    ),
    ("model.hidden", [64, 0], "model.hidden: expected a non-empty list of positive layer widths"),
    ("model.wrap_offset", "yes", "model.wrap_offset: expected true or false, got 'yes'"),
    ("evaluation.goal_low", [0.0], "evaluation.goal_low: expected 2 entries, got 1"),
    ("evaluation.modes", ["structured", "magic"], "evaluation.modes: expected modes from"),
    ("task.goal_indices", [0, 7], "task.goal_indices: expected state indices in 0..3, got 7"),
    ("ocp", _DELETE, "ocp: required section is missing"),
    ("train.lr", float("inf"), "train.lr: expected a finite number, got inf"),
    ("train.members", 0, "train.members: expected a positive integer, got 0"),
    ("train.processes", 1.5, "train.processes: expected an integer, got 1.5"),
    ("ocp.plan", {"steps": 0}, "ocp.plan.steps: expected a positive integer, got 0"),
    ("ocp.plan", {"Q": [1.0, 1.0]}, "ocp.plan.Q: expected 4 entries, got 2"),
    ("ocp.plan", {"iteration": 5}, "ocp.plan.iteration: unknown key (did you mean 'iterations'?)"),
    ("ocp.plan", 3, "ocp.plan: expected a mapping"),
    ("ocp.plan", {"track_controls": 1}, "ocp.plan.track_controls: expected true or false, got 1"),
    (
        "data.probes",
        {"samples": 10, "state_low": [0.0] * 4},
        "data.probes.state_high: expected a list of 4 numbers (the box the probes' states are drawn from)",
    ),
    (
        "data.probes",
        {"samples": 0, "state_low": [0.0] * 4, "state_high": [0.0] * 4},
        "data.probes.samples: expected a positive integer, got 0",
    ),
    (
        "data.probes",
        {"samples": 5, "state_low": [0.0] * 4, "state_high": [1.0, 1.0, -1.0, 1.0]},
        "data.probes.state_high: entry 2: expected state_low <= state_high, got 0.0 > -1.0",
    ),
    (
        "data.probes",
        {"samples": 5, "state_low": [0.0] * 4, "state_high": [0.0] * 4, "control_scale": 1.5},
        "data.probes.control_scale: expected a number <= 1.0, got 1.5",
    ),
    (
        "data.probes",
        {"samples": 5, "state_low": [0.0] * 4, "state_high": [0.0] * 4, "seeds": 3},
        "data.probes.seeds: unknown key (did you mean 'seed'?)",
    ),
]


@pytest.mark.parametrize("field,value,message", CASES)
def test_field_errors_name_file_and_field(tmp_path, field, value, message):
    p = tmp_path / "x.yaml"
    text = yaml.safe_dump(_with(field, value), sort_keys=False)
    p.write_text(text.replace("'.nan'", ".nan"))
    with pytest.raises(ConfigError) as exc:
        load_problem(p)
    msg = str(exc.value)
    assert msg.startswith(f"{p}: "), msg
    assert message in msg, msg
    assert "\n" not in msg


# The mppi section's knobs: (fields written over the arm's mppi section, the message after "<file>: ").
MPPI_CASES = [
    ({"variant": "smpi"}, "mppi.variant: expected one of mppi, smppi, kmppi, got 'smpi' (did you mean 'smppi'?)"),
    ({"variant": 2}, "mppi.variant: expected a non-empty string, got 2"),
    ({"terminal_weight": -1}, "mppi.terminal_weight: expected a number >= 0.0, got -1.0"),
    ({"terminal_weight": "abc"}, "mppi.terminal_weight: expected a number, got 'abc'"),
    ({"terminal_weight": float("inf")}, "mppi.terminal_weight: expected a finite number, got inf"),
    ({"iterations": 0}, "mppi.iterations: expected a positive integer, got 0"),
    ({"iterations": 1.5}, "mppi.iterations: expected an integer, got 1.5"),
    ({"sample_null_action": "yes"}, "mppi.sample_null_action: expected true or false, got 'yes'"),
    ({"noise_abs_cost": 1}, "mppi.noise_abs_cost: expected true or false, got 1"),
    ({"bound_penalty": -5.0}, "mppi.bound_penalty: expected a number >= 0.0, got -5.0"),
    ({"variant": "smppi", "w_action_seq_cost": -1}, "mppi.w_action_seq_cost: expected a number >= 0.0, got -1.0"),
    ({"variant": "smppi", "delta_t": 0}, "mppi.delta_t: expected a positive number, got 0.0"),
    ({"variant": "kmppi", "kernel_sigma": -2}, "mppi.kernel_sigma: expected a positive number, got -2.0"),
    ({"variant": "kmppi", "num_support_pts": 0}, "mppi.num_support_pts: expected a positive integer, got 0"),
    (
        {"variant": "kmppi", "num_support_pts": 21},
        "mppi.num_support_pts: expected at most the MPPI horizon's 20 steps (mppi.horizon or ocp.horizon), got 21",
    ),
    ({"delta_t": 0.05}, "mppi.delta_t: a setting of variant smppi only (mppi.variant is mppi)"),
    (
        {"variant": "kmppi", "w_action_seq_cost": 2.0},
        "mppi.w_action_seq_cost: a setting of variant smppi only (mppi.variant is kmppi)",
    ),
    (
        {"variant": "smppi", "num_support_pts": 4},
        "mppi.num_support_pts: a setting of variant kmppi only (mppi.variant is smppi)",
    ),
    ({"kernel_sigma": 2.0}, "mppi.kernel_sigma: a setting of variant kmppi only (mppi.variant is mppi)"),
    ({"terminal_weigth": 3.0}, "mppi.terminal_weigth: unknown key (did you mean 'terminal_weight'?)"),
    (
        {"variant": "kmppi", "kernel_sigma": 30.0},  # 10 points 2.1 steps apart: the kernel matrix is all ones
        "mppi.kernel_sigma: at width 30 steps the RBF kernel of the 10 control points (2.11 steps apart) is "
        "numerically singular (condition number ",
    ),
    (
        {"variant": "kmppi", "horizon": 1, "kernel_sigma": 1e200},  # pytorch-mppi's width ** 2 overflows
        "mppi.kernel_sigma: at width 1e+200 steps the RBF kernel of the 1 control point is "
        "numerically singular (condition number inf); expected a width of about the points' spacing",
    ),
]


@pytest.mark.parametrize(
    "fields,message", MPPI_CASES, ids=[f"{m.split(':')[0]}-{i}" for i, (_, m) in enumerate(MPPI_CASES)]
)
def test_mppi_field_errors_name_file_and_field(tmp_path, fields, message):
    cfg = copy.deepcopy(BASE)
    cfg["mppi"].update(fields)
    p = tmp_path / "x.yaml"
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    with pytest.raises(ConfigError) as exc:
        load_problem(p, resolve=False)
    msg = str(exc.value)
    assert msg.startswith(f"{p}: {message}") and "\n" not in msg, msg


def test_mppi_fields_load_and_keep_the_cache_keys(tmp_path):
    """The knobs load as given; the data, model and export hashes never see the mppi section, and
    a run's problem hash sees the new knobs only when set off their defaults (hash_if_set)."""
    from snocp.runs.cache import hashes

    sections = ("env", "data", "model", "train", "ocp", "structured", "task", "evaluation", "mppi")
    base = load_problem(ROOT / "problems" / "arm_reach.yaml", resolve=False)
    p = tmp_path / "x.yaml"

    def load(**fields):
        cfg = copy.deepcopy(BASE)
        cfg["mppi"].update(fields)
        p.write_text(yaml.safe_dump(cfg, sort_keys=False))
        return load_problem(p, resolve=False)

    defaults = load(
        terminal_weight=1.0,
        variant="mppi",
        iterations=1,
        sample_null_action=False,
        noise_abs_cost=False,
        bound_penalty=1000.0,
    )
    assert defaults.mppi == base.mppi
    assert defaults.section_hash(*sections) == base.section_hash(*sections)
    kernel = load(
        variant="kmppi",
        num_support_pts=5,
        kernel_sigma=2.5,
        terminal_weight=3,
        iterations=2,
        sample_null_action=True,
        noise_abs_cost=True,
        bound_penalty=10,
    )
    m = kernel.mppi
    assert (m.variant, m.num_support_pts, m.kernel_sigma, m.terminal_weight, m.iterations) == ("kmppi", 5, 2.5, 3.0, 2)
    assert (m.sample_null_action, m.noise_abs_cost, m.bound_penalty) == (True, True, 10.0)
    assert hashes(kernel) == hashes(base)
    assert kernel.section_hash(*sections) != base.section_hash(*sections)
    smooth = load(variant="smppi", w_action_seq_cost=0.0, delta_t=0.05).mppi
    assert (smooth.variant, smooth.w_action_seq_cost, smooth.delta_t) == ("smppi", 0.0, 0.05)
    assert load(variant="kmppi", num_support_pts=None).mppi.num_support_pts is None


def test_plan_track_controls_loads_and_is_hashed_only_when_set(tmp_path):
    """ocp.plan.track_controls: false by default, the same problem hash as a plan without the key;
    true loads and changes the hash (the closed loop differs)."""
    p = tmp_path / "x.yaml"

    def load(plan):
        cfg = copy.deepcopy(BASE)
        cfg["ocp"]["plan"] = plan
        p.write_text(yaml.safe_dump(cfg, sort_keys=False))
        return load_problem(p, resolve=False)

    plain, off, on = (
        load({"steps": 20}),
        load({"steps": 20, "track_controls": False}),
        load({"steps": 20, "track_controls": True}),
    )
    assert plain.ocp.plan.track_controls is False and on.ocp.plan.track_controls is True
    assert plain.section_hash("ocp") == off.section_hash("ocp") != on.section_hash("ocp")
    assert load({"steps": 20, "control_scale": 1.0}).section_hash("ocp") == plain.section_hash("ocp")
    assert load({"steps": 20, "control_scale": 0.9}).ocp.plan.control_scale == 0.9
    assert load({"steps": 20, "control_scale": 0.9}).section_hash("ocp") != plain.section_hash("ocp")
    with pytest.raises(ConfigError, match=r"ocp.plan.control_scale: expected a number <= 1.0, got 1.5"):
        load({"steps": 20, "control_scale": 1.5})


@pytest.mark.parametrize(
    "content,message",
    [
        ("", "file is empty"),
        ("ocp: [1, 2\n", "invalid YAML at line"),
        ("- 1\n- 2\n", "expected a mapping of problem sections, got list"),
        (b"\x89PNG\r\n\x1a\n\x00\x00\x00", "not a text file"),
    ],
)
def test_file_level_errors(tmp_path, content, message):
    p = tmp_path / "bad.yaml"
    (p.write_bytes if isinstance(content, bytes) else p.write_text)(content)
    with pytest.raises(ConfigError, match=message):
        load_problem(p)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_problem(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match="is a directory"):
        load_problem(tmp_path)


def test_shipped_problems_load():
    for p in sorted((ROOT / "problems").glob("*.yaml")):
        prob = load_problem(p)
        assert prob.nx == len(prob.ocp.Q)


@pytest.mark.parametrize(
    "args,message",
    [
        (["solve", "nope.yaml"], "nope.yaml: no such file"),
        (["solve", "problems/arm_reach.yaml", "--goal", "1,2,3"], "--goal: expected 2 values"),
        (["solve", "problems/arm_reach.yaml", "--goal", "a,b"], "expected comma-separated numbers"),
    ],
)
def test_cli_errors_are_one_line_exit_2(args, message):
    out = subprocess.run(
        [sys.executable, "-m", "snocp.cli", *args], capture_output=True, text=True, cwd=ROOT, timeout=60
    )
    assert out.returncode == 2, out
    lines = [ln for ln in out.stderr.splitlines() if ln.strip() and "pybullet build time" not in ln]
    assert len(lines) == 1 and message in lines[0], out.stderr
    assert "Traceback" not in out.stderr


def test_cli_bad_field_before_any_work(tmp_path):
    p = tmp_path / "x.yaml"
    p.write_text(yaml.safe_dump(_with("ocp.horizon", -3), sort_keys=False))
    out = subprocess.run(
        [sys.executable, "-m", "snocp.cli", "solve", str(p), "--results-dir", str(tmp_path / "r")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert out.returncode == 2
    assert f"{p}: ocp.horizon: expected a positive integer, got -3" in out.stderr
    assert not (tmp_path / "r").exists()


def test_sigterm_during_training_keeps_data_and_leaves_no_partial_model(tmp_path):
    """Interrupt a real run while it trains: exit 130, one line; the finished dataset stays, no
    partial checkpoint or temporary file remains, and the next run resumes from the dataset."""
    import signal
    import time

    cfg = copy.deepcopy(BASE)
    cfg["data"].update(trajectories=30, max_steps=50)
    cfg["train"].update(epochs=100000)  # long enough to be interrupted
    p = tmp_path / "long.yaml"
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    cache = tmp_path / "r" / "cache"
    cmd = [sys.executable, "-m", "snocp.cli", "solve", str(p), "--results-dir", str(tmp_path / "r")]
    log = tmp_path / "stderr.txt"
    with open(log, "w") as fh:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=fh, text=True)
        deadline = time.time() + 120  # wait until epochs are running (any machine load)
        while time.time() < deadline and " epoch (" not in log.read_text() and proc.poll() is None:
            time.sleep(0.1)
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=60)
    err = log.read_text()
    assert proc.returncode == 130, err[-500:]
    assert "Traceback" not in err and "interrupted" in err
    names = sorted(f.name for f in cache.iterdir())
    assert len(names) == 1 and names[0].startswith("data-") and names[0].endswith(".npz"), names
    from snocp.data import dataset

    assert dataset.load(cache / names[0]).samples > 0  # complete and loadable

    cfg["train"].update(epochs=1)
    cfg["evaluation"].update(episodes=1, steps=2)
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    rerun = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr[-500:]
    assert "collecting" not in rerun.stderr and "training" in rerun.stderr


def test_negative_goal_is_a_value_not_an_option():
    from snocp.cli import _join_negative_goal, build_parser

    args = build_parser().parse_args(_join_negative_goal(["solve", "p.yaml", "--goal", "-2.7,2.7"]))
    assert args.goal == [-2.7, 2.7]


@pytest.mark.parametrize(
    "args,message",
    [
        (["solve", "problems/arm_reach.yaml", "--goal", "nan,0"], "--goal: expected finite numbers"),
        (["solve", "problems/arm_reach.yaml", "--modes", "structured,structured"], "expected distinct modes"),
        (["compare", "problems/arm_reach.yaml", "--workers", "0"], "expected positive integers"),
    ],
)
def test_more_cli_input_errors(args, message):
    out = subprocess.run(
        [sys.executable, "-m", "snocp.cli", *args], capture_output=True, text=True, cwd=ROOT, timeout=60
    )
    assert out.returncode == 2 and message in out.stderr and "Traceback" not in out.stderr, out.stderr


def test_env_mismatch_is_reported_before_collection(tmp_path):
    cfg = copy.deepcopy(BASE)
    cfg["env"]["kwargs"]["no_such_kwarg"] = 1
    p = tmp_path / "x.yaml"
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    out = subprocess.run(
        [sys.executable, "-m", "snocp.cli", "solve", str(p), "--results-dir", str(tmp_path / "r")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert f"{p}: env.kwargs.no_such_kwarg: unknown keyword of snocp/TwoLinkArm-v0" in out.stderr, out.stderr
    assert not list((tmp_path / "r").glob("cache/data-*"))


def test_fixed_step_env_rejects_another_dt(tmp_path):
    cfg = yaml.safe_load((ROOT / "problems" / "mountain_car.yaml").read_text())
    cfg["env"]["dt"] = 0.5
    p = tmp_path / "mc.yaml"
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    with pytest.raises(
        ConfigError,
        match=r"env.dt: MountainCarContinuous-v0 declares its time step \(its fixed "
        r"step = 1\); got 0.5: remove env.dt or make it 1",
    ):
        load_problem(p)
    del cfg["env"]["dt"]  # the declared step is used when the file gives none
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    assert load_problem(p).env.dt == 1.0


def test_fd_ipopt_merges_over_the_quasi_newton_defaults(tmp_path):
    from snocp.problem import FD_IPOPT

    p = tmp_path / "fd.yaml"
    p.write_text(yaml.safe_dump(_with("ocp.fd_ipopt", {"limited_memory_max_history": 8}), sort_keys=False))
    fd = load_problem(p).ocp.fd_ipopt
    assert fd == {**FD_IPOPT, "limited_memory_max_history": 8} and fd["limited_memory_update_type"] == "sr1"


# IPOPT's options, checked by IPOPT itself: (field, value, the message after "<file>: ").
IPOPT_CASES = [
    ("ocp.ipopt.warm_start_init_point", "abc", "ocp.ipopt.warm_start_init_point: expected one of no, yes, got 'abc'"),
    ("ocp.ipopt.warm_start_init_point", 1, "ocp.ipopt.warm_start_init_point: expected one of no, yes, got 1"),
    (
        "ocp.ipopt.warm_start_init_point",
        True,
        "ocp.ipopt.warm_start_init_point: expected a string or number, got True (YAML reads yes as a boolean: quote it",
    ),
    (
        "ocp.ipopt.hessian_approximation",
        "limited",
        "ocp.ipopt.hessian_approximation: expected one of exact, limited-memory, got 'limited'",
    ),
    ("ocp.ipopt.linear_solver", "foo", "ocp.ipopt.linear_solver: expected one of ma27, ma57,"),
    ("ocp.ipopt.max_iter", "abc", "ocp.ipopt.max_iter: expected an integer, got 'abc'"),
    ("ocp.ipopt.max_iter", 2.5, "ocp.ipopt.max_iter: expected an integer, got 2.5"),
    ("ocp.ipopt.max_iter", -3, "ocp.ipopt.max_iter: expected an integer >= 0, got -3"),
    ("ocp.ipopt.max_iter", 2**31, "ocp.ipopt.max_iter: expected an integer of at most 2147483647"),
    ("ocp.ipopt.max_iter", 10**400, "ocp.ipopt.max_iter: expected a finite number, got an integer of 401 digits"),
    ("ocp.ipopt.tol", "abc", "ocp.ipopt.tol: expected a number, got 'abc'"),
    ("ocp.ipopt.tol", "nan", "ocp.ipopt.tol: expected a finite number, got nan"),
    ("ocp.ipopt.tol", 0, "ocp.ipopt.tol: expected a number > 0, got 0"),
    ("ocp.ipopt.print_level", 99, "ocp.ipopt.print_level: expected an integer >= 0 and <= 12, got 99"),
    ("ocp.ipopt.max_itr", 5, "ocp.ipopt.max_itr: not an IPOPT option (did you mean 'max_iter'?)"),
    ("ocp.ipopt.output_file", 3, "ocp.ipopt.output_file: expected a file name (a string), got 3"),
    (
        "ocp.fd_ipopt",
        {"limited_memory_update_type": "bfgs2"},
        "ocp.fd_ipopt.limited_memory_update_type: expected one of bfgs, sr1, got 'bfgs2'",
    ),
    (
        "structured.ipopt",
        {"mehrotra_algorithm": "maybe"},
        "structured.ipopt.mehrotra_algorithm: expected one of yes, no, got 'maybe'",
    ),
    ("structured.ipopt", {"bound_frac": 0.7}, "structured.ipopt.bound_frac: expected a number > 0 and <= 0.5, got 0.7"),
]


@pytest.mark.parametrize(
    "field,value,message", IPOPT_CASES, ids=[f"{f}-{i}" for i, (f, _, _) in enumerate(IPOPT_CASES)]
)
def test_ipopt_options_are_checked_by_ipopt(tmp_path, field, value, message):
    p = tmp_path / "x.yaml"
    p.write_text(yaml.safe_dump(_with(field, value), sort_keys=False))
    with pytest.raises(ConfigError) as exc:
        load_problem(p, resolve=False)
    msg = str(exc.value)
    assert msg.startswith(f"{p}: {message}") and "\n" not in msg, msg


def test_ipopt_options_ipopt_takes_load_once_checked_and_touch_no_file(tmp_path, monkeypatch):
    """Settings IPOPT takes load as written (IPOPT's settings are case-insensitive); an option set
    is tried once per process; output_file is not acted on while loading."""
    from snocp.problem import solver_options

    monkeypatch.chdir(tmp_path)
    opts = {
        "max_iter": 50,
        "tol": 1e-7,
        "warm_start_init_point": "YES",
        "mu_strategy": "adaptive",
        "hessian_approximation": "limited-memory",
        "max_wall_time": 1e20,
        "output_file": "ipopt.log",
    }
    p = tmp_path / "x.yaml"
    p.write_text(yaml.safe_dump(_with("ocp.ipopt", opts), sort_keys=False))
    assert load_problem(p, resolve=False).ocp.ipopt == opts
    misses = solver_options._ipopt_rejects.cache_info().misses
    assert load_problem(p, resolve=False).ocp.ipopt == opts
    assert solver_options._ipopt_rejects.cache_info().misses == misses  # the second load asks IPOPT nothing
    assert sorted(f.name for f in tmp_path.iterdir()) == ["x.yaml"]
    for value in (False, 3, 2.5):  # refused, still without IPOPT acting on the option
        p.write_text(yaml.safe_dump(_with("ocp.ipopt.output_file", value), sort_keys=False))
        with pytest.raises(ConfigError, match=r"ocp.ipopt.output_file: expected a "):
            load_problem(p, resolve=False)
    assert sorted(f.name for f in tmp_path.iterdir()) == ["x.yaml"]


def test_a_bad_ipopt_option_is_one_line_at_the_cli(tmp_path):
    p = tmp_path / "x.yaml"
    p.write_text(yaml.safe_dump(_with("ocp.ipopt.warm_start_init_point", "abc"), sort_keys=False))
    out = subprocess.run(
        [sys.executable, "-m", "snocp.cli", "solve", str(p), "--results-dir", str(tmp_path / "r")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert out.returncode == 2
    assert out.stderr.strip() == f"{p}: ocp.ipopt.warm_start_init_point: expected one of no, yes, got 'abc'"
    assert out.stdout == "" and not (tmp_path / "r").exists()


def test_state_offset_defaults_to_the_goal_state():
    """0.3: a problem without model.state_offset puts x_o at task.goal_state (A is exact there);
    an explicit null keeps the paper's x_o = 0; a zero goal leaves the field None (same cache)."""
    import yaml

    from snocp.problem import problem_from_dict

    doc = yaml.safe_load((ROOT / "problems" / "cartpole_swingup.yaml").read_text())
    doc["model"].pop("state_offset")
    assert problem_from_dict(doc, "cp.yaml", resolve=False).model.state_offset == tuple(doc["task"]["goal_state"])
    doc["model"]["state_offset"] = None
    assert problem_from_dict(doc, "cp.yaml", resolve=False).model.state_offset is None
    arm = yaml.safe_load((ROOT / "problems" / "arm_reach.yaml").read_text())
    assert "state_offset" not in arm.get("model", {})
    assert problem_from_dict(arm, "arm.yaml", resolve=False).model.state_offset is None


def test_wrap_offset_follows_the_cost_and_needs_angles():
    """0.4: model.wrap_offset defaults to ocp.wrap_angles (the user plant wraps, the shipped
    problems do not, so their model hashes stay); it takes task.angle_indices; without angles it
    is refused."""
    import yaml

    from snocp.problem import problem_from_dict

    own = load_problem(ROOT / "examples" / "own_plant" / "swingup.yaml")
    assert own.ocp.wrap_angles and own.model.wrap_indices == tuple(own.task.angle_indices) == (0,)
    arm = yaml.safe_load((ROOT / "problems" / "arm_reach.yaml").read_text())
    plain = problem_from_dict(copy.deepcopy(arm), "arm.yaml", resolve=False)
    assert plain.model.wrap_indices == ()
    arm.setdefault("model", {})["wrap_offset"] = True
    wrapped = problem_from_dict(copy.deepcopy(arm), "arm.yaml", resolve=False)
    assert wrapped.model.wrap_indices == tuple(arm["task"]["angle_indices"])
    assert wrapped.section_hash("model") != plain.section_hash("model")
    arm["task"]["angle_indices"] = []
    with pytest.raises(ConfigError, match="model.wrap_offset: task.angle_indices is empty"):
        problem_from_dict(arm, "arm.yaml", resolve=False)
