"""Start-up of the ``stance`` console script (issue 7): its programs are exported and compiled once,
then reused from the persistent cache by later runs."""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stance_jax.cli import _exported
from stance_jax.model.params import thesis_parameters
from stance_jax.simulate import simulate


def _stance(args, cache):
    env = dict(os.environ, STANCE_JAX_CACHE=str(cache))
    env.pop("EQX_ON_ERROR", None)  # the console script chooses it
    proc = subprocess.run([sys.executable, "-m", "stance_jax", *args], env=env, capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def _cache_files(cache):
    return sorted(str(p.relative_to(cache)) for p in cache.rglob("*") if p.is_file())


def test_second_run_reuses_the_exported_and_compiled_program(tmp_path):
    args = ["simulate", "--duration", "2", "--alpha0", "0.02", "--json"]
    first = _stance(args, tmp_path)
    files = _cache_files(tmp_path)
    assert len([f for f in files if f.startswith("exported/simulate-")]) == 1
    # The solve itself reached the persistent cache (it would not, with host callbacks inside).
    assert len([f for f in files if f.startswith("jit_call_exported-")]) == 1
    second = _stance(args, tmp_path)
    assert second == first
    assert _cache_files(tmp_path) == files  # nothing compiled or exported again
    reference = simulate(thesis_parameters(), 0.02, 2.0)
    assert first["alpha_final_rad"] == pytest.approx(float(reference.alpha[-1]), abs=1e-14)
    assert first["solver"]["steps"] == int(reference.num_steps)


def test_programs_with_host_callbacks_run_without_being_saved(tmp_path, monkeypatch):
    monkeypatch.setenv("EQX_ON_ERROR", "nan")

    def with_callback(x, *, scale):
        y = jax.pure_callback(lambda v: np.asarray(v) * scale, jax.ShapeDtypeStruct(x.shape, x.dtype), x)
        return {"y": y + 1.0}

    def plain(x, *, scale):
        return {"y": x * scale + 1.0}

    x = jnp.arange(3.0)
    out = _exported.call(tmp_path, "callback", with_callback, (x,), scale=2.0)
    np.testing.assert_array_equal(np.asarray(out["y"]), [1.0, 3.0, 5.0])
    assert _cache_files(tmp_path) == []
    for scale in (2.0, 3.0):  # static options are part of the key
        out = _exported.call(tmp_path, "plain", plain, (x,), scale=scale)
        np.testing.assert_array_equal(np.asarray(out["y"]), 1.0 + scale * np.arange(3.0))
    assert len(_cache_files(tmp_path)) == 2
    again = _exported.call(tmp_path, "plain", plain, (x,), scale=3.0)  # read back from the file
    np.testing.assert_array_equal(np.asarray(again["y"]), [1.0, 4.0, 7.0])
