"""Child interpreters import this twin, not a ``twin`` folder in their working directory."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import twin
from twin import child

PROBE = "import twin; print(twin.__file__)"


@pytest.fixture
def decoy(tmp_path: Path) -> Path:
    """A working directory holding another 'twin' package (as a checkout of another version does)."""
    (tmp_path / "twin").mkdir()
    (tmp_path / "twin" / "__init__.py").write_text("raise SystemExit('the decoy twin was imported')\n")
    return tmp_path


def test_a_plain_child_imports_the_working_directorys_twin(decoy: Path) -> None:
    p = subprocess.run([sys.executable, "-c", PROBE], cwd=decoy, capture_output=True, text=True)
    assert p.returncode != 0 and "decoy" in p.stderr  # the hazard the helper exists for


def test_child_imports_this_twin_from_any_directory(decoy: Path) -> None:
    p = subprocess.run(child.python("-c", PROBE), cwd=decoy, capture_output=True, text=True, env=child.env())
    assert p.returncode == 0, p.stderr
    assert Path(p.stdout.strip()) == Path(twin.__file__).resolve()


def test_experiment_jobs_run_this_twin(decoy: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The runner's job processes (the paper grid's and the ladder's) import this twin: the job
    gets as far as this twin's one-line refusal of an unknown scenario."""
    from twin.experiments.grid import Job
    from twin.experiments.runner import run_local

    monkeypatch.chdir(decoy)
    [o] = run_local([Job("rung1", "atlantis", "kmeans", 0, 1, 1)], decoy / "exp", workers=1)
    assert o.status == "failed" and o.attempts == 1 and "unknown scenario 'atlantis'" in o.error, o.error
