"""The command line's own input errors: one line, exit status 2, no traceback."""

from __future__ import annotations

import subprocess
import sys

import pytest

from snocp.cli import main
from tests.conftest import ROOT


@pytest.mark.parametrize(
    "command,hint",
    [
        ("slove", "did you mean 'solve'?"),
        ("comprae", "did you mean 'compare'?"),
        ("trian", "did you mean 'train'?"),
        ("xyz", "choose from solve, compare, train, export, analyze, sweep"),
    ],
)
def test_a_mistyped_command_gets_a_did_you_mean(capsys, command, hint):
    with pytest.raises(SystemExit) as exc:
        main([command, "problems/arm_reach.yaml"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err == f"snocp: invalid choice: '{command}' ({hint})\n"


def test_a_mistyped_command_is_one_line_exit_2_from_the_shell():
    out = subprocess.run(
        [sys.executable, "-m", "snocp.cli", "slove", "problems/arm_reach.yaml"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert out.returncode == 2
    assert out.stderr == "snocp: invalid choice: 'slove' (did you mean 'solve'?)\n"
    assert out.stdout == ""


def test_other_argument_errors_keep_their_argument():
    """Only the command's choices are rewritten; other messages pass through (one line, exit 2)."""
    from snocp.cli import _did_you_mean

    assert (
        _did_you_mean("argument --x: invalid choice: 'b' (choose from 'a', 'bb')")
        == "argument --x: invalid choice: 'b' (did you mean 'bb'?)"
    )
    assert (
        _did_you_mean("the following arguments are required: problem")
        == "the following arguments are required: problem"
    )
