"""The layers of docs/architecture.md hold: import-linter's contract (``.importlinter``) passes on
the package and fails on a back-import, and the solvers load without torch, PyBullet or matplotlib."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT_IMPORTS = shutil.which("lint-imports") or str(Path(sys.executable).parent / "lint-imports")


def _lint_imports(root: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [LINT_IMPORTS, "--config", str(root / ".importlinter"), "--no-cache"],
        capture_output=True,
        text=True,
        cwd=root,
        env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"},
        timeout=300,
    )


@pytest.mark.skipif(not Path(LINT_IMPORTS).exists(), reason="import-linter is a dev extra")
def test_a_back_import_breaks_the_layers_contract(tmp_path):
    """The contract is real: the tree as it is keeps it, and one import of a higher layer from the
    bottom one (snocp.util importing snocp.runs) breaks it, naming both."""
    copy = tmp_path / "tree"
    shutil.copytree(ROOT / "snocp", copy / "snocp", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / ".importlinter", copy / ".importlinter")
    kept = _lint_imports(copy)
    assert kept.returncode == 0, kept.stdout + kept.stderr
    progress = copy / "snocp" / "util" / "progress.py"
    progress.write_text(progress.read_text() + "\nfrom snocp.runs import folders  # noqa: E402, F401\n")
    broken = _lint_imports(copy)
    assert broken.returncode != 0
    assert "snocp.util.progress -> snocp.runs.folders" in broken.stdout


def test_the_control_layer_loads_without_torch_pybullet_or_matplotlib():
    code = (
        "import sys; import snocp.control.factory, snocp.control.qp, snocp.control.ocp; "
        "print(*(m in sys.modules for m in ('torch', 'pybullet', 'matplotlib')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["False", "False", "False"]
