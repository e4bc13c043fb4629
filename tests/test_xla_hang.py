"""The XLA CPU hang (issue 13, item 7; docs/troubleshooting.md).

The reproducer (tests/xla_hang_reproducer.py) runs in a subprocess under a timeout, with the
package's test configuration and with JAX's defaults (slow).  The guard: no public batched program
puts a host callback inside a loop, and none of the ``throw=False`` linear and closed-loop ones has
a host callback at all -- checked on the jaxprs (tracing only, nothing is compiled).
"""

import dataclasses
import pathlib
import subprocess
import sys

import jax
import jax.numpy as jnp
import pytest

from stance_jax import closed_loop as cl
from stance_jax import linear
from stance_jax.model import DelayedPD, FullModel, QuasiStaticModel, ZeroTorque
from stance_jax.model.equilibrium import equilibrium
from stance_jax.sweep.run import evaluate_point
from xla_hang_reproducer import bisect_max_real_part

REPRODUCER = pathlib.Path(__file__).with_name("xla_hang_reproducer.py")
LOOPS = ("while", "scan")
TIMEOUT_S = 50


def host_callbacks(closed_jaxpr) -> list[tuple[str, bool]]:
    """``(primitive, inside_a_loop)`` for every host callback in a jaxpr and its sub-jaxprs."""
    found = []

    def walk(jaxpr, in_loop):
        for eqn in jaxpr.eqns:
            if "callback" in eqn.primitive.name:
                found.append((eqn.primitive.name, in_loop))
            for value in eqn.params.values():
                for sub in value if isinstance(value, (list, tuple)) else [value]:
                    sub = getattr(sub, "jaxpr", sub)
                    if hasattr(sub, "eqns"):
                        walk(sub, in_loop or eqn.primitive.name in LOOPS)

    walk(closed_jaxpr.jaxpr, False)
    return found


def run_reproducer(*args: str) -> str:
    try:
        proc = subprocess.run([sys.executable, str(REPRODUCER), *args], capture_output=True, text=True,
                              timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"xla_hang_reproducer {' '.join(args)} gave no result in {TIMEOUT_S} s: the hang is back "
                    f"on jax {jax.__version__} (docs/troubleshooting.md); output: {exc.stdout!r}")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc.stdout


# ------------------------------------------------------------------------ the reproducer


@pytest.mark.slow
def test_reproducer_finishes_under_the_package_configuration():
    out = run_reproducer("--variant", "eig-bisect", "--config", "package", "--repeats", "3")
    assert "'openblas_threads': 1, 'multi_thread_eigen': False, 'async_dispatch': False" in out
    assert f"jax={jax.__version__}" in out
    assert "done in" in out and ", 0 wrong results" in out  # every root checked against numpy


@pytest.mark.slow
@pytest.mark.parametrize("variant", [["--variant", "eig-bisect", "--callback", "equinox"],
                                     ["--variant", "lapack-pair", "--size", "18", "--rounds", "500"],
                                     ["--variant", "callback-loop", "--rounds", "100"]],
                         ids=["eig-bisect", "lapack-pair", "callback-loop"])
def test_reproducer_finishes_under_jax_defaults(variant):
    """JAX's defaults (async dispatch, multithreaded Eigen, OpenBLAS's own threads): these small
    variants did not deadlock on jax/jaxlib 0.10.2 (docs/troubleshooting.md has the counts, and the
    one deadlock, of variant stance-vmap); fails if they do."""
    out = run_reproducer(*variant, "--config", "default", "--repeats", "3")
    assert "'multi_thread_eigen': True, 'async_dispatch': True" in out
    assert ", 0 wrong results" in out


# ------------------------------------------------------------------------ the guard


def test_host_callbacks_finds_a_callback_inside_a_batched_loop():
    """The inspection sees the pattern it guards against (the reproducer's program)."""
    bad = jax.make_jaxpr(bisect_max_real_part("equinox"))(jnp.zeros((2, 3, 3)), jnp.zeros(2))
    assert ("pure_callback", True) in host_callbacks(bad)
    clean = jax.make_jaxpr(bisect_max_real_part("none"))(jnp.zeros((2, 3, 3)), jnp.zeros(2))
    assert host_callbacks(clean) == []


def _plant(params):
    return cl.linear_plant(params, throw=False)


def _controller(kp):
    return DelayedPD(stiffness=kp, damping=300.0, delay=0.1, integral=None, pade_order=4)


# Each takes a batch of stiffness scales (traced) and the thesis parameters; all run under vmap
# and use throw=False where there is a choice, as the package's batched programs do.
BATCHED = {
    "equilibrium": lambda s, p: jax.vmap(lambda k: equilibrium(p.scaled(k, 1.0), throw=False))(s),
    "modes": lambda s, p: jax.vmap(lambda k: linear.modes(linear.state_space(p.scaled(k, 1.0), throw=False)))(s),
    "critical_stiffness_scale": lambda s, p: jax.vmap(
        lambda k: linear.critical_stiffness_scale(p.scaled(k, 1.0), throw=False))(s),
    "stability_table": lambda s, p: linear.stability_table(p, scales=s),
    "loop_margins": lambda s, p: jax.vmap(lambda k: cl.loop_margins(_plant(p.scaled(k, 1.0)), _controller(800.0)))(s),
    "critical_delay": lambda s, p: jax.vmap(lambda k: cl.critical_delay(_plant(p), _controller(1000.0 * k)))(s),
    "critical_delay_pade": lambda s, p: jax.vmap(
        lambda k: cl.critical_delay_pade(_plant(p), _controller(1000.0 * k), 4))(s),
    "critical_stiffness": lambda s, p: jax.vmap(lambda k: cl.critical_stiffness(
        _plant(p), dataclasses.replace(_controller(1000.0), damping=300.0 * k)))(s),
    "stability_region": lambda s, p: cl.stability_region(_plant(p), 1000.0 * s, 300.0 * s, 0.1 * s),
}


@pytest.mark.parametrize("name", sorted(BATCHED))
def test_no_host_callback_in_batched_programs(name, thesis):
    jaxpr = jax.make_jaxpr(lambda s: BATCHED[name](s, thesis))(jnp.linspace(0.3, 1.0, 3))
    assert host_callbacks(jaxpr) == [], f"{name}: host callbacks in its batched program"


@pytest.mark.parametrize("name", ["critical_stiffness_scale", "state_space"])
def test_throwing_functions_keep_callbacks_out_of_loops(name, thesis):
    """With ``throw=True`` the error callback sits after the loop, never inside it."""
    fn = {"critical_stiffness_scale": lambda p: linear.critical_stiffness_scale(p, throw=True),
          "state_space": lambda p: linear.state_space(p, throw=True).A}[name]
    jaxpr = jax.make_jaxpr(jax.vmap(lambda k: fn(thesis.scaled(k, 1.0))))(jnp.linspace(0.3, 1.0, 3))
    callbacks = host_callbacks(jaxpr)
    assert callbacks and not any(in_loop for _, in_loop in callbacks), callbacks


@pytest.mark.parametrize("model", [QuasiStaticModel(), pytest.param(FullModel(), marks=pytest.mark.slow)],
                         ids=["quasistatic", "full"])
def test_sweep_point_keeps_callbacks_out_of_loops(model, thesis):
    """A sweep's point program (diffrax's input checks are callbacks, but before its loop)."""
    def point(k):
        return evaluate_point(thesis.scaled(k, 1.0), ZeroTorque(), 0.01, jnp.linspace(0.0, 1.0, 11), model=model,
                              settings=model.default_settings)

    jaxpr = jax.make_jaxpr(jax.vmap(point))(jnp.linspace(0.3, 1.0, 3))
    assert not [c for c in host_callbacks(jaxpr) if c[1]], "a host callback inside a loop of the sweep's program"
