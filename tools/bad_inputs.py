"""Run `snocp solve` on a set of broken problem files and print each message as a markdown table.

python tools/bad_inputs.py > docs/errors.md-table     (docs/errors.md holds its output)
"""

from __future__ import annotations

import copy
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
BASE = yaml.safe_load((ROOT / "problems" / "arm_reach.yaml").read_text())


def with_(path: str, value):
    cfg = copy.deepcopy(BASE)
    node = cfg
    keys = path.split(".")
    for k in keys[:-1]:
        node = node[k]
    if value is None:
        del node[keys[-1]]
    else:
        node[keys[-1]] = value
    return yaml.safe_dump(cfg, sort_keys=False)


CASES = [
    ("negative horizon", with_("ocp.horizon", -3)),
    ("horizon not an integer", with_("ocp.horizon", 2.5)),
    ("zero dt", with_("env.dt", 0)),
    ("NaN dt", with_("env.dt", 1.0).replace("dt: 1.0", "dt: .nan")),
    ("unknown environment", with_("env.id", "snocp/TwoLinkArm-v1")),
    ("wrong weight size", with_("ocp.Q", [1.0, 1.0])),
    ("negative weight", with_("ocp.R", [0.1, -1.0])),
    ("lower bound above upper", with_("ocp.u_upper", [-2.0, 1.5])),
    ("misspelt key", with_("ocp.horizon", 30).replace("horizon:", "horizn:")),
    ("unknown activation", with_("model.activation", "tanhh")),
    ("goal range of the wrong length", with_("evaluation.goal_low", [0.0])),
    ("unknown mode", with_("evaluation.modes", ["structured", "magic"])),
    ("missing section", with_("ocp", None)),
    ("infinite learning rate", with_("train.lr", float("inf"))),
    ("env keyword of the wrong type", with_("env.kwargs.substeps", "abc")),
    ("misspelt env keyword", with_("env.kwargs.max_torqe", 1.0)),
    ("non-finite env keyword", with_("env.kwargs.max_torque", float("nan"))),
    ("time limit not an integer", with_("env.kwargs.max_episode_steps", 2.5)),
    ("time step in env.kwargs", with_("env.kwargs.dt", 0.1)),
    ("goal of the wrong length", with_("task.goal_state", [0.0, 0.0, 0.0])),
    ("module that does not import", with_("env.import", "no_such_module_xyz")),
    ("cost function that does not load", with_("ocp.stage_cost", "no_such_file.py:stage")),
    ("IPOPT setting it does not take", with_("ocp.ipopt.warm_start_init_point", "abc")),
    ("IPOPT integer option given a fraction", with_("ocp.ipopt.max_iter", 2.5)),
    ("IPOPT number out of its range", with_("ocp.ipopt.tol", -1)),
    ("misspelt IPOPT option", with_("ocp.ipopt.max_itr", 50)),
    ("empty file", ""),
    ("invalid YAML", "ocp: [1, 2\n"),
    ("not a mapping", "- 1\n- 2\n"),
    ("binary garbage", b"\x89PNG\r\n\x1a\n\x00\x00"),
]


def run(args: list[str]) -> tuple[int, str]:
    out = subprocess.run([sys.executable, "-m", "snocp.cli", *args], capture_output=True, text=True, cwd=ROOT)
    lines = [ln for ln in out.stderr.splitlines() if ln.strip() and "pybullet build time" not in ln]
    return out.returncode, " / ".join(lines)


def main() -> None:
    print("| input | exit | message |\n|---|---|---|")
    with tempfile.TemporaryDirectory() as d:
        for name, content in CASES:
            p = Path(d) / "problem.yaml"
            (p.write_bytes if isinstance(content, bytes) else p.write_text)(content)
            code, msg = run(["solve", str(p), "--results-dir", str(Path(d) / "r")])
            print(f"| {name} | {code} | `{msg.replace(d + '/', '')}` |")  # names relative to the folder
        for name, args in [
            ("missing file", ["solve", "nope.yaml"]),
            ("a directory", ["solve", "problems"]),
            ("--goal of the wrong length", ["solve", "problems/arm_reach.yaml", "--goal", "1,2,3"]),
            ("mistyped --modes", ["solve", "problems/arm_reach.yaml", "--modes", "autodif"]),
            ("mistyped command", ["slove", "problems/arm_reach.yaml"]),
            ("goal not numbers", ["solve", "problems/arm_reach.yaml", "--goal", "a,b"]),
        ]:
            code, msg = run(args)
            print(f"| {name} | {code} | `{msg}` |")


if __name__ == "__main__":
    main()
