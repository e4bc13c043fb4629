"""Figures leave matplotlib's backend alone: importing every module of the package and drawing
figures never calls ``matplotlib.use`` nor imports ``pyplot``, so a notebook user's backend stays
as it was."""

import os
import subprocess
import sys

import pytest

SCRIPT = """
import importlib, pkgutil, sys
import matplotlib

def refuse(*args, **kwargs):
    raise AssertionError(f"matplotlib.use{args} called")

matplotlib.use = refuse
package = importlib.import_module(sys.argv[1])
for info in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
    if not info.name.endswith("__main__"):
        importlib.import_module(info.name)

import numpy as np
from stance_jax.plots import bode_figure, pole_map_figure

bode_figure(np.logspace(-1, 2, 50), {"G": 1 / (1j * np.logspace(-1, 2, 50) + 1)}, \
sys.argv[2] + "/bode.png")
figure = pole_map_figure(np.array([-1 + 2j, -1 - 2j]))
assert matplotlib.get_backend() == "svg", matplotlib.get_backend()
assert "matplotlib.pyplot" not in sys.modules, "pyplot was imported"
print(type(figure).__name__)
"""


@pytest.mark.parametrize("package", ["stance_jax", "fit"])
def test_importing_and_plotting_keep_the_backend(package, tmp_path):
    env = dict(os.environ, MPLBACKEND="svg", JAX_PLATFORMS="cpu")
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT, package, str(tmp_path)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["Figure"]
    assert (tmp_path / "bode.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in tmp_path.iterdir()] == ["bode.png"]  # no temporary file left behind
