"""Shared fixtures.  Importing stance_jax enables float64; every test is checked not to
change JAX's global configuration (x64, platform, debug flags) behind the others' backs."""

import os
import pathlib

# One OpenBLAS thread and single-threaded Eigen keep LAPACK and XLA from oversubscribing the 2-core
# machine (and avoid the upstream Eigen-pool hangs of docs/troubleshooting.md); both must be set
# before numpy and jax are imported (kernels inherit them).  The deadlock seen here was jaxlib
# 0.10's LAPACK fan-out (docs/troubleshooting.md).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# One thread in XLA's CPU intra-op pool: jaxlib 0.10's batched LAPACK kernels then never fan out and
# wait on the pool, which is what deadlocked (docs/troubleshooting.md).  Subprocesses inherit it.
os.environ.setdefault("PJRT_NPROC", "1")
# XLA's loop emitters instead of its fusion emitters: the suite is mostly compilation, which they
# cut by 31 % (docs/benchmarks.md, "The test suite's time"); results agree to round-off.
for _flag in ("--xla_cpu_multi_thread_eigen=false", "--xla_cpu_use_fusion_emitters=false"):
    if _flag.split("=")[0] not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_flag}".strip()

import jax  # noqa: E402
import pytest  # noqa: E402

import stance_jax  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"
_WATCHED = (
    "jax_enable_x64",
    "jax_platforms",
    "jax_debug_nans",
    "jax_disable_jit",
    "jax_default_matmul_precision",
)

# The test processes compile without JAX's persistent cache: twice on 18 December 2026 a worker died
# inside it (an abort in executable.serialize(), a segfault in its read back;
# docs/troubleshooting.md), and one shared by the whole run saved 8 s of its 27 minutes (the tests'
# programs are distinct; docs/benchmarks.md). The `stance` subprocesses the tests start keep theirs.
jax.config.update("jax_enable_compilation_cache", False)
# Run CPU computations inline: asynchronous dispatch plus callbacks in batched loops is a known
# way to deadlock JAX's CPU runtime (jax-ml/jax#25861); set once for the session.
jax.config.update("jax_cpu_enable_async_dispatch", False)


@pytest.fixture(autouse=True)
def _no_config_leaks():
    before = {name: getattr(jax.config, name) for name in _WATCHED}
    yield
    after = {name: getattr(jax.config, name) for name in _WATCHED}
    changed = {k: (before[k], after[k]) for k in _WATCHED if before[k] != after[k]}
    for name, (old, _) in changed.items():
        jax.config.update(name, old)
    assert not changed, f"test changed global JAX configuration: {changed}"


MAP_BUDGET = 30_000
"""Memory mappings a test process may hold at the end of a module before its compiled programs
are released: every XLA CPU executable keeps its code and data in mappings of their own, and a
process that reaches the kernel's ``vm.max_map_count`` (65,530 by default) dies inside XLA's
compiler with a segmentation fault (docs/troubleshooting.md)."""


def memory_maps() -> int:
    """The memory mappings of this process (the lines of ``/proc/self/maps``; 0 where absent)."""
    try:
        with open("/proc/self/maps") as maps:
            return sum(1 for _ in maps)
    except OSError:
        return 0


def release_compiled_programs(budget: int = MAP_BUDGET) -> bool:
    """Drop JAX's compiled programs where this process holds more than ``budget`` mappings;
    whether it did."""
    if memory_maps() <= budget:
        return False
    jax.clear_caches()
    return True


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """After each module, :func:`release_compiled_programs` (programs shared across modules are
    kept until the budget is reached)."""
    yield
    release_compiled_programs()


@pytest.fixture(scope="session")
def thesis():
    return stance_jax.thesis_parameters()


@pytest.fixture(scope="session")
def shared_data():
    """Path to ../shared/data (real recordings); skips where the folder is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real recordings not present at {SHARED_DATA}")
    return SHARED_DATA
