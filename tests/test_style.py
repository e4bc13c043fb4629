"""The repository's style: ``ruff format --check`` and ``ruff check`` pass, with the configuration
of ``[tool.ruff]`` in pyproject.toml (ruff is in the ``test`` extra)."""

import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
# The packages, the tests, the benchmarks and the notebooks' .py generators (the .ipynb files they
# write are excluded in pyproject.toml).
PATHS = ("stance_jax", "fit", "tests", "benchmarks", "notebooks")


def _ruff(*args: str) -> subprocess.CompletedProcess:
    command = [sys.executable, "-m", "ruff", *args, *PATHS]
    return subprocess.run(command, cwd=ROOT, capture_output=True, text=True, check=False)


def test_ruff_format():
    proc = _ruff("format", "--check", "--no-cache")
    assert proc.returncode == 0, (
        f"ruff format --check found unformatted files:\n{proc.stdout}{proc.stderr}"
    )


def test_ruff_check():
    proc = _ruff("check", "--no-cache", "--output-format", "concise")
    assert proc.returncode == 0, f"ruff check found problems:\n{proc.stdout}{proc.stderr}"
