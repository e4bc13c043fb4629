"""Start-up of the ``stance`` console script (docs/benchmarks.md, "Start-up"): its programs, the
simulation's and the fit's, are exported and compiled once, then reused from the persistent cache by
later runs."""

import json
import os
import subprocess
import sys

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fit import Scale, fit_trace, programs
from stance_jax.cli import _exported
from stance_jax.io import read_trace
from stance_jax.model.params import data_file, thesis_parameters
from stance_jax.simulate import simulate

SAMPLE = data_file("sample_release.csv")
FIT_PROGRAMS = {
    "fit.solvers.base._linearised",
    "fit.release._residuals",
    "fit.release._prior_terms",
}
"""The programs of a release fit with the default Auto() model (quasi-static fit,
full-model check)."""


def _stance(args, cache):
    env = dict(os.environ, STANCE_JAX_CACHE=str(cache))
    env.pop("EQX_ON_ERROR", None)  # the console script chooses it
    proc = subprocess.run(
        [sys.executable, "-m", "stance_jax", *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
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
        y = jax.pure_callback(
            lambda v: np.asarray(v) * scale, jax.ShapeDtypeStruct(x.shape, x.dtype), x
        )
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
    monkeypatch.setattr(_exported, "_LOADED", {})  # as in a new process
    again = _exported.call(tmp_path, "plain", plain, (x,), scale=3.0)  # read back from the file
    np.testing.assert_array_equal(np.asarray(again["y"]), [1.0, 4.0, 7.0])


def _mtimes(cache):
    return {
        str(p.relative_to(cache)): p.stat().st_mtime_ns for p in cache.rglob("*") if p.is_file()
    }


@pytest.mark.slow  # a cold fit, a warm one and the library's own
def test_second_fit_run_loads_its_exported_programs(tmp_path):
    """The README's fit twice in one cache: the second run exports and compiles nothing (no file is
    added or rewritten) and prints the same JSON, with the numbers of the library's own jitted
    path."""
    args = [
        "fit",
        str(SAMPLE),
        "--objective",
        "trajectory",
        "--free",
        "stiffness_scale,damping_scale",
        "--json",
    ]
    first = _stance(args, tmp_path)
    assert first["converged"]
    files = _mtimes(tmp_path)
    assert {
        f.split("/")[1].rsplit("-", 1)[0] for f in files if f.startswith("exported/fit.")
    } == FIT_PROGRAMS
    second = _stance(args, tmp_path)
    assert second == first
    assert _mtimes(tmp_path) == files
    reference = fit_trace(
        read_trace(SAMPLE), [Scale("stiffness"), Scale("damping")]
    )  # eqx.filter_jit, no store
    for name, value in reference.estimates.items():
        assert first["estimates"][name] == pytest.approx(value, rel=1e-12, abs=1e-15)
        assert first["std_errors"][name] == pytest.approx(reference.std_errors[name], rel=1e-12)
    # and the scales data/make_sample_release.py made the recording with
    assert first["estimates"]["stiffness_scale"] == pytest.approx(0.8, rel=1e-3)
    assert first["estimates"]["damping_scale"] == pytest.approx(3.0, rel=1e-2)


def test_filter_call_keeps_non_array_leaves_static_and_refuses_addresses(tmp_path, monkeypatch):
    monkeypatch.setenv("EQX_ON_ERROR", "nan")
    monkeypatch.setattr(_exported, "_LOADED", {})

    def affine(
        x, scale
    ):  # scale, a Python float, is static (as under eqx.filter_jit): part of the key
        return {"y": x * scale + 1.0}

    x = jnp.arange(3.0)
    for scale in (2.0, 3.0):
        out = _exported.filter_call(tmp_path, "affine", affine, (x, scale))
        np.testing.assert_array_equal(
            np.asarray(out["y"]), np.asarray(eqx.filter_jit(affine)(x, scale)["y"])
        )
    assert len(_cache_files(tmp_path)) == 2
    monkeypatch.setattr(_exported, "_LOADED", {})
    exports = []
    monkeypatch.setattr(
        jax.export, "export", lambda *a, **k: exports.append(a) or pytest.fail("exported again")
    )
    again = _exported.filter_call(tmp_path, "affine", affine, (x, 3.0))  # from the file, not traced
    np.testing.assert_array_equal(np.asarray(again["y"]), [1.0, 4.0, 7.0])

    class Opaque:  # its repr names an address: no key another process could find
        pass

    out = _exported.filter_call(tmp_path, "opaque", lambda x, thing: {"y": x + 1.0}, (x, Opaque()))
    np.testing.assert_array_equal(np.asarray(out["y"]), [1.0, 2.0, 3.0])
    assert len(_cache_files(tmp_path)) == 2 and not exports


def test_compiled_functions_go_through_the_store_in_use():
    @programs.compiled
    def double(x):
        return 2 * x

    seen = []

    def store(name, fn, args):
        seen.append(name)
        return fn(*args)

    assert float(double(jnp.asarray(1.5))) == 3.0  # eqx.filter_jit
    with programs.stored_by(store):
        assert float(double(jnp.asarray(2.0))) == 4.0
    assert float(double(jnp.asarray(2.5))) == 5.0
    assert seen == [
        f"{__name__}.test_compiled_functions_go_through_the_store_in_use.<locals>.double"
    ]
