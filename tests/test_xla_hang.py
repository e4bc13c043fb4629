"""The XLA CPU hang (docs/troubleshooting.md).

The fix: ``PJRT_NPROC=1`` (one thread in XLA's CPU pool, ``tf_XLAEigen``), so that jaxlib 0.10's
batched LAPACK kernels never fan out over the pool and wait on it.  Checked: it is in effect in this
process (tests/conftest.py) and in the ``stance`` console's, it is not set by importing the
package, a user's own value is kept, and without it the pool has a thread per core and takes part
of a batched LU's work (so the checks can fail).  The reproducer (tests/xla_hang_reproducer.py)
runs in a subprocess under a timeout, with the package's test configuration and with JAX's
defaults (slow).  The guard: no public batched program puts a host callback inside a loop, and
none of the ``throw=False`` linear and closed-loop ones has a host callback at all -- checked on
the jaxprs (tracing only, nothing is compiled).
"""

import dataclasses
import os
import pathlib
import re
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import pytest

from stance_jax.analysis import closed_loop as cl
from stance_jax.analysis import linear
from stance_jax.model import DelayedPD, FullModel, QuasiStaticModel, ZeroTorque
from stance_jax.model.equilibrium import equilibrium
from stance_jax.sweep.evaluate import evaluate_point
from xla_hang_reproducer import POOL, bisect_max_real_part, pool_threads

TESTS = pathlib.Path(__file__).resolve().parent
REPRODUCER = TESTS / "xla_hang_reproducer.py"
LOOPS = ("while", "scan")
TIMEOUT_S = 50
SLOW_TIMEOUT_S = 300
"""stance-vmap's two rounds took 35-45 s on 2 loaded cores (load average 9)."""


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


def run_reproducer(*args: str, timeout_s: float = TIMEOUT_S) -> str:
    try:
        proc = subprocess.run(
            [sys.executable, str(REPRODUCER), *args],
            capture_output=True,
            text=True,
            timeout=timeout_s,
        )
    except subprocess.TimeoutExpired as exc:
        pytest.fail(
            f"xla_hang_reproducer {' '.join(args)} gave no result in {timeout_s} s: "
            "the hang is back "
            f"on jax {jax.__version__} (docs/troubleshooting.md); output: {exc.stdout!r}"
        )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc.stdout


# ------------------------------------------------------------------------ PJRT_NPROC=1

POOL_AFTER = textwrap.dedent("""
    import os, sys
    sys.path.insert(0, sys.argv[1])
    import stance_jax, stance_jax.cli
    from xla_hang_reproducer import pool_threads
    print("after import:", os.environ.get("PJRT_NPROC"))
    if sys.argv[2] == "console":
        stance_jax.cli.configure_process()
    import jax.numpy as jnp
    jnp.linalg.solve(jnp.eye(3), jnp.ones(3)).block_until_ready()
    print("pool threads:", len(pool_threads()))
""")


def pool_after(setup: str, **env) -> tuple[str | None, int]:
    """PJRT_NPROC after importing the package and XLA's pool threads after a first computation, in a
    fresh process whose environment lacks PJRT_NPROC (or has ``env``), after ``setup``."""
    environ = {k: v for k, v in os.environ.items() if k != "PJRT_NPROC"} | env
    proc = subprocess.run(
        [sys.executable, "-c", POOL_AFTER, str(TESTS), setup],
        env=environ,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    after_import = re.search(r"after import: (\S+)", proc.stdout).group(1)
    threads = int(re.search(r"pool threads: (\d+)", proc.stdout).group(1))
    return (None if after_import == "None" else after_import), threads


def test_one_pool_thread_in_the_test_process():
    """tests/conftest.py's PJRT_NPROC=1 reached XLA: one pool thread here."""
    jnp.linalg.solve(jnp.eye(3), jnp.ones(3)).block_until_ready()
    assert os.environ["PJRT_NPROC"] == "1"
    assert len(pool_threads()) == 1, pool_threads()


def test_without_the_setting_the_pool_has_a_thread_per_core():
    """What the checks here tell apart (JAX's default: one pool thread per core it may use)."""
    cores = len(os.sched_getaffinity(0))
    if cores < 2:
        pytest.skip("one core: the default pool has one thread too")
    assert pool_after("bare") == (None, cores)  # importing the package does not set it


def test_the_console_sets_one_pool_thread_unless_the_user_chose():
    """``stance`` (:func:`stance_jax.cli.console` runs ``configure_process`` first) gets one pool
    thread; a PJRT_NPROC the user set is kept."""
    assert pool_after("console") == (None, 1)
    assert pool_after("console", PJRT_NPROC="2") == ("2", 2)


def test_the_console_configures_the_process_before_main(monkeypatch):
    """:func:`console` calls ``configure_process`` before anything else (here: before ``main``)."""
    import stance_jax.cli as cli

    calls = []

    def exit_(status):
        raise SystemExit(status)

    monkeypatch.setattr(cli, "configure_process", lambda: calls.append("configure"))
    monkeypatch.setattr(cli, "main", lambda: calls.append("main") or 0)
    monkeypatch.setattr(cli, "_exit", exit_)
    with pytest.raises(SystemExit) as exited:
        cli.console()
    assert calls == ["configure", "main"] and exited.value.code == 0


@pytest.mark.parametrize("nproc", ["1", "default"])
def test_a_batched_lu_runs_off_the_pool_with_one_thread(nproc):
    """A batched LU big enough to fan out (4096 18x18 matrices): with PJRT_NPROC=1 the pool's
    thread does none of it (it runs on the calling thread, nothing waits on the pool); with JAX's
    default pool its threads do part of it (60 rounds, ~1 s: at 20 a loaded machine's pool did
    0.10 s, too close to the 0.05 s that counts as none)."""
    flags = ["--pjrt-nproc", "1"] if nproc == "1" else []
    out = run_reproducer(
        "--variant",
        "lu",
        "--config",
        "default",
        "--batch",
        "4096",
        "--size",
        "18",
        "--rounds",
        "60",
        "--repeats",
        "1",
        *flags,
    )
    threads, cpu = re.search(rf"(\d+) {POOL} thread\(s\), ([0-9.]+) s CPU", out).groups()
    if nproc == "1":
        assert (int(threads), float(cpu)) == (1, pytest.approx(0.0, abs=0.05)), out
    else:
        if len(os.sched_getaffinity(0)) < 2:
            pytest.skip("one core: the default pool has one thread too")
        assert int(threads) >= 2 and float(cpu) > 0.05, out


# ------------------------------------------------------------------------ the reproducer


@pytest.mark.slow
def test_stance_vmap_finishes_with_one_pool_thread():
    """The variant that deadlocked (stance-vmap: 1 in 4 runs, then 5 of 6, with JAX's defaults on
    2 cores; benchmarks/xla_hang.json has today's counts) under JAX's defaults but PJRT_NPROC=1, one
    run of two rounds (~100 s).  A pass alone is weak evidence (a hang is a matter of timing); the
    counts with and without it are the evidence, and this fails if the hang comes back under the
    fix."""
    out = run_reproducer(
        "--variant",
        "stance-vmap",
        "--config",
        "default",
        "--pjrt-nproc",
        "1",
        "--repeats",
        "2",
        timeout_s=SLOW_TIMEOUT_S,
    )
    assert "'pjrt_nproc': 1" in out and ", 0 wrong results; 1 tf_XLAEigen thread(s)" in out, out


@pytest.mark.slow
def test_reproducer_finishes_under_the_package_configuration():
    out = run_reproducer("--variant", "eig-bisect", "--config", "package", "--repeats", "3")
    assert "'openblas_threads': 1, 'multi_thread_eigen': False, 'async_dispatch': False" in out
    assert f"jax={jax.__version__}" in out
    assert "done in" in out and ", 0 wrong results" in out  # every root checked against numpy


@pytest.mark.slow
@pytest.mark.parametrize(
    "variant",
    [
        ["--variant", "eig-bisect", "--callback", "equinox"],
        ["--variant", "lapack-pair", "--size", "18", "--rounds", "500"],
        ["--variant", "callback-loop", "--rounds", "100"],
    ],
    ids=["eig-bisect", "lapack-pair", "callback-loop"],
)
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
    "modes": lambda s, p: jax.vmap(
        lambda k: linear.modes(linear.state_space(p.scaled(k, 1.0), throw=False))
    )(s),
    "critical_stiffness_scale": lambda s, p: jax.vmap(
        lambda k: linear.critical_stiffness_scale(p.scaled(k, 1.0), throw=False)
    )(s),
    "stability_table": lambda s, p: linear.stability_table(p, scales=s),
    "loop_margins": lambda s, p: jax.vmap(
        lambda k: cl.loop_margins(_plant(p.scaled(k, 1.0)), _controller(800.0))
    )(s),
    "critical_delay": lambda s, p: jax.vmap(
        lambda k: cl.critical_delay(_plant(p), _controller(1000.0 * k))
    )(s),
    "critical_delay_pade": lambda s, p: jax.vmap(
        lambda k: cl.critical_delay_pade(_plant(p), _controller(1000.0 * k), 4)
    )(s),
    "critical_stiffness": lambda s, p: jax.vmap(
        lambda k: cl.critical_stiffness(
            _plant(p), dataclasses.replace(_controller(1000.0), damping=300.0 * k)
        )
    )(s),
    "stability_region": lambda s, p: cl.stability_region(_plant(p), 1000.0 * s, 300.0 * s, 0.1 * s),
}


@pytest.mark.parametrize("name", sorted(BATCHED))
def test_no_host_callback_in_batched_programs(name, thesis):
    jaxpr = jax.make_jaxpr(lambda s: BATCHED[name](s, thesis))(jnp.linspace(0.3, 1.0, 3))
    assert host_callbacks(jaxpr) == [], f"{name}: host callbacks in its batched program"


@pytest.mark.parametrize("name", ["critical_stiffness_scale", "state_space"])
def test_throwing_functions_keep_callbacks_out_of_loops(name, thesis):
    """With ``throw=True`` the error callback sits after the loop, never inside it."""
    fn = {
        "critical_stiffness_scale": lambda p: linear.critical_stiffness_scale(p, throw=True),
        "state_space": lambda p: linear.state_space(p, throw=True).A,
    }[name]
    jaxpr = jax.make_jaxpr(jax.vmap(lambda k: fn(thesis.scaled(k, 1.0))))(jnp.linspace(0.3, 1.0, 3))
    callbacks = host_callbacks(jaxpr)
    assert callbacks and not any(in_loop for _, in_loop in callbacks), callbacks


@pytest.mark.parametrize(
    "model",
    [QuasiStaticModel(), pytest.param(FullModel(), marks=pytest.mark.slow)],
    ids=["quasistatic", "full"],
)
def test_sweep_point_keeps_callbacks_out_of_loops(model, thesis):
    """A sweep's point program (diffrax's input checks are callbacks, but before its loop)."""

    def point(k):
        return evaluate_point(
            thesis.scaled(k, 1.0),
            ZeroTorque(),
            0.01,
            jnp.linspace(0.0, 1.0, 11),
            model=model,
            settings=model.default_settings,
        )

    jaxpr = jax.make_jaxpr(jax.vmap(point))(jnp.linspace(0.3, 1.0, 3))
    assert not [c for c in host_callbacks(jaxpr) if c[1]], (
        "a host callback inside a loop of the sweep's program"
    )
