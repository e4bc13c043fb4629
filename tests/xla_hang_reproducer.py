"""Reproducer of the XLA CPU hang (docs/troubleshooting.md); runnable on its own.

    python tests/xla_hang_reproducer.py --variant stance-vmap --config default

Variants (docs/troubleshooting.md has the runs and their counts): ``stance-vmap``, the batched
stability_table of December 2026, the one that deadlocks on jax 0.10.2 (both XLA pool workers
blocked in jaxlib's batched LU, ``ParallelBatchMap``) with JAX's defaults and not with
``--pjrt-nproc 1`` (benchmarks/xla_hang.py); ``lapack-pair`` (two batched LU solves per call),
``eig-bisect`` (a vmapped ``lax.while_loop`` bisection on ``eigvals``, with ``--callback`` in the
loop) and ``callback-loop`` (jax-ml/jax#25861 in small), candidates that did not deadlock; ``lu``
(one batched LU) measures the pool's share of LAPACK work: the ``done`` line gives the pool's
threads and their CPU time.  Many calls are dispatched before blocking.  The configuration is
applied *before* jax is imported:

``--config package``  OPENBLAS_NUM_THREADS=1, ``--xla_cpu_multi_thread_eigen=false``, synchronous
                      CPU dispatch, PJRT_NPROC=1 (what tests/conftest.py sets);
``--config default``  none of these (JAX's defaults; any inherited setting is removed);
``--openblas-threads N``, ``--single-thread-eigen``, ``--sync-dispatch``, ``--pjrt-nproc N`` set one
at a time (``--pjrt-nproc 1``: one thread in XLA's CPU pool, which removes the LAPACK deadlock).

Prints the configuration, the versions, each round's time, and checks every root against
numpy (an independent computation), exiting 1 on a wrong answer.  A hang shows as no
``done`` line: run it under a timeout (tests/test_xla_hang.py does).  SIGUSR1 dumps the
Python stacks of every thread.
"""

import argparse
import faulthandler
import os
import signal
import sys
import time

VARIANTS = ("lapack-pair", "eig-bisect", "callback-loop", "stance-vmap", "lu")
POOL = "tf_XLAEigen"
"""Name of the threads of XLA's CPU intra-op pool, where jaxlib's LAPACK kernels fan out."""


def pool_threads() -> dict:
    """CPU seconds of each thread of XLA's CPU pool in this process (``/proc/self/task``), by id."""
    found = {}
    for task in os.listdir("/proc/self/task"):
        try:
            with (
                open(f"/proc/self/task/{task}/comm") as comm,
                open(f"/proc/self/task/{task}/stat") as stat,
            ):
                if comm.read().strip() == POOL:
                    fields = stat.read().rsplit(")", 1)[1].split()
                    found[int(task)] = (int(fields[11]) + int(fields[12])) / os.sysconf(
                        "SC_CLK_TCK"
                    )
        except OSError:  # a thread that ended meanwhile
            pass
    return found


def parse(argv):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--variant", choices=VARIANTS, default="stance-vmap")
    parser.add_argument(
        "--callback",
        choices=("none", "debug", "equinox"),
        default="equinox",
        help="callback inside the loop body (eig-bisect only)",
    )
    parser.add_argument("--config", choices=("package", "default"), default="default")
    parser.add_argument("--openblas-threads", type=int, default=None)
    parser.add_argument("--single-thread-eigen", action="store_true")
    parser.add_argument("--sync-dispatch", action="store_true")
    parser.add_argument(
        "--pjrt-nproc", type=int, default=None, help="threads of XLA's CPU pool (PJRT_NPROC)"
    )
    parser.add_argument("--batch", type=int, default=64, help="vmapped points")
    parser.add_argument("--size", type=int, default=6, help="matrix size")
    parser.add_argument("--rounds", type=int, default=20, help="calls dispatched before blocking")
    parser.add_argument("--repeats", type=int, default=5, help="times the rounds are repeated")
    return parser.parse_args(argv)


def configure(args):
    """Environment and flags, set before jax (and numpy, whose OpenBLAS reads the variable) load."""
    package = args.config == "package"
    os.environ.pop("OPENBLAS_NUM_THREADS", None)
    os.environ.pop("PJRT_NPROC", None)
    nproc = 1 if package and args.pjrt_nproc is None else args.pjrt_nproc
    if nproc is not None:
        os.environ["PJRT_NPROC"] = str(nproc)
    flags = [
        f for f in os.environ.get("XLA_FLAGS", "").split() if "xla_cpu_multi_thread_eigen" not in f
    ]
    threads = 1 if package and args.openblas_threads is None else args.openblas_threads
    if threads is not None:
        os.environ["OPENBLAS_NUM_THREADS"] = str(threads)
    single_eigen = package or args.single_thread_eigen
    if single_eigen:
        flags.append("--xla_cpu_multi_thread_eigen=false")
    os.environ["XLA_FLAGS"] = " ".join(flags)
    sync = package or args.sync_dispatch
    return dict(
        openblas_threads=threads or "default",
        multi_thread_eigen=not single_eigen,
        async_dispatch=not sync,
        pjrt_nproc=nproc or "default",
    )


def bisect_max_real_part(callback, iterations=60):
    """Root s of max Re eig(M - s I) + offset in [-20, 20], by a vmapped lax.while_loop."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    def f(s, m, c):  # eig(M - s I) = eig(M) - s, written so that the eigenvalues stay in the loop
        return jnp.max(jnp.linalg.eigvals(m - s * jnp.eye(m.shape[0])).real) + c

    def one(m, c):
        def body(state):
            i, lo, hi = state
            mid = 0.5 * (lo + hi)
            value = f(mid, m, c)
            if callback == "debug":
                jax.debug.callback(lambda v: None, value)
            elif callback == "equinox":
                value = eqx.error_if(value, ~jnp.isfinite(value), "eigenvalue not finite")
            up = value > 0
            return i + 1, jnp.where(up, mid, lo), jnp.where(up, hi, mid)

        _, lo, hi = jax.lax.while_loop(lambda st: st[0] < iterations, body, (0, -20.0, 20.0))
        return 0.5 * (lo + hi)

    return jax.jit(jax.vmap(one))


def run_lapack_pair(args, check):
    """Two independent batched LU solves in one program (the thunks XLA runs side by side), many
    calls."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    rng = np.random.default_rng(0)
    shape = (args.batch, args.size, args.size)
    a1, a2 = (
        rng.standard_normal(shape) + args.size * np.eye(args.size) for _ in range(2)
    )  # well conditioned
    b = rng.standard_normal((args.batch, args.size))
    expected = np.linalg.solve(a1, b[..., None])[..., 0] + np.linalg.solve(a2, b[..., None])[..., 0]
    fn = jax.jit(
        lambda x, y, r: (
            jnp.linalg.solve(x, r[..., None])[..., 0] + jnp.linalg.solve(y, r[..., None])[..., 0]
        )
    )
    x, y, r = jnp.asarray(a1), jnp.asarray(a2), jnp.asarray(b)

    def round_():
        outs = [fn(x, y, r) for _ in range(args.rounds)]
        return outs[-1].block_until_ready()

    return round_, lambda out: check(np.max(np.abs(np.asarray(out) - expected)) < 1e-9)


def run_eig_bisect(args, check):
    import jax.numpy as jnp
    import numpy as np

    rng = np.random.default_rng(0)
    matrices = rng.standard_normal((args.batch, args.size, args.size))
    offsets = rng.uniform(-1, 1, args.batch)
    expected = np.max(np.linalg.eigvals(matrices).real, axis=-1) + offsets
    fn = bisect_max_real_part(args.callback)
    m, c = jnp.asarray(matrices), jnp.asarray(offsets)

    def round_():
        outs = [fn(m, c + 0.0 * k) for k in range(args.rounds)]  # dispatched without blocking
        return outs[-1].block_until_ready()

    return round_, lambda out: check(np.max(np.abs(np.asarray(out) - expected)) < 1e-9)


def run_callback_loop(args, check):
    """jax-ml/jax#25861 in small: a while_loop with jax.debug.callback, dispatched without
    blocking."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    seen = []

    def one(x):
        def body(v):
            jax.debug.callback(lambda i: seen.append(1), v[1])
            return v[0] + 1.0, v[1] + 1

        return jax.lax.while_loop(lambda v: v[1] < 10, body, (x, 0))[0]

    fn = jax.jit(jax.vmap(one))
    x = jnp.arange(args.batch, dtype=jnp.float64)

    def round_():
        outs = [fn(x + k) for k in range(args.rounds)]
        return outs[-1].block_until_ready()

    return round_, lambda out: check(
        np.array_equal(np.asarray(out), np.arange(args.batch) + args.rounds - 1 + 10)
    )


def run_lu(args, check):
    """A lone batched LU factorisation (``lu_factor`` of ``batch`` matrices), ``rounds`` calls."""
    import jax
    import numpy as np
    from jax.scipy.linalg import lu_factor

    rng = np.random.default_rng(0)
    a = rng.standard_normal((args.batch, args.size, args.size)) + args.size * np.eye(args.size)
    fn = jax.jit(lambda x: lu_factor(x)[0])
    x = jax.numpy.asarray(a)
    expected = np.asarray(fn(x[:1]))[0]  # the first matrix alone (a batch too small to fan out)

    def round_():
        outs = [fn(x) for _ in range(args.rounds)]
        return outs[-1].block_until_ready()

    return round_, lambda out: check(np.max(np.abs(np.asarray(out)[0] - expected)) < 1e-9)


def run_stance_vmap(args, check):
    """stability_table as before commit 79d6364: jax.vmap over the rows, an error callback in the
    equilibrium (throw=True), eigenvalues and margins' bisections in the batched program."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import stance_jax
    from stance_jax.analysis import linear

    params = stance_jax.thesis_parameters()
    scales = jnp.asarray(linear.THESIS_SCALES, dtype=jnp.float64)
    throwing = lambda p: linear.state_space(p, throw=True)  # noqa: E731 - the error callback of that time

    def one(s):  # one row, batched by vmap
        return linear.stability_table(params, scales=s[None], linearise=throwing)

    fn = jax.jit(jax.vmap(one))
    reference = linear.stability_table(params)  # lax.map: the form the package uses

    def round_():
        outs = [fn(scales) for _ in range(args.rounds)]
        return outs[-1].sway_mode.block_until_ready()

    def verify(out):
        check(
            np.allclose(
                np.asarray(out)[:, 0], np.asarray(reference.sway_mode), rtol=1e-9, equal_nan=True
            )
        )

    return round_, verify


def main(argv=None):
    args = parse(argv)
    config = configure(args)
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    import jax

    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_cpu_enable_async_dispatch", config["async_dispatch"])
    import jaxlib

    print(
        f"xla_hang_reproducer: variant={args.variant} callback={args.callback} batch={args.batch} "
        f"size={args.size} rounds={args.rounds} repeats={args.repeats} {config} "
        f"jax={jax.__version__} jaxlib={jaxlib.__version__} cpus={os.cpu_count()}",
        flush=True,
    )
    failures = []
    runner = {
        "lapack-pair": run_lapack_pair,
        "eig-bisect": run_eig_bisect,
        "callback-loop": run_callback_loop,
        "stance-vmap": run_stance_vmap,
        "lu": run_lu,
    }
    round_, verify = runner[args.variant](args, lambda ok: failures.append(not ok))
    start = time.perf_counter()
    for repeat in range(args.repeats):
        t0 = time.perf_counter()
        verify(round_())
        print(f"round {repeat}: {time.perf_counter() - t0:.2f} s", flush=True)
    pool = pool_threads()
    print(
        f"done in {time.perf_counter() - start:.1f} s, {sum(failures)} wrong results; "
        f"{len(pool)} {POOL} "
        f"thread(s), {sum(pool.values()):.2f} s CPU",
        flush=True,
    )
    return 1 if any(failures) else 0


if __name__ == "__main__":
    sys.exit(main())
