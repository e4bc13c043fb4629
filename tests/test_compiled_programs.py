"""Compiled programs hold memory mappings until released: the premise of tests/conftest.py's
budget, which keeps a long-lived test worker below the kernel's ``vm.max_map_count`` (a process
that reaches it dies inside XLA's compiler with a segmentation fault; docs/troubleshooting.md)."""

import gc

import jax
import jax.numpy as jnp

from conftest import MAP_BUDGET, memory_maps, release_compiled_programs

PROGRAMS = 40


@jax.jit
def _program(x):
    return jnp.sin(x) * 2.0 + x @ x.T @ x


def _compile_programs(n: int) -> None:
    for k in range(n):  # a new shape each time: a new XLA executable
        _program(jnp.ones((k + 2, 3))).block_until_ready()


def test_each_compiled_program_holds_mappings_until_caches_are_cleared():
    jax.clear_caches()
    gc.collect()
    before = memory_maps()
    _compile_programs(PROGRAMS)
    grown = memory_maps() - before
    assert grown >= PROGRAMS  # at least one mapping per executable
    assert _program._cache_size() == PROGRAMS
    assert release_compiled_programs(budget=0)
    gc.collect()
    assert _program._cache_size() == 0
    assert memory_maps() - before < 0.5 * grown


def test_programs_are_kept_below_the_budget():
    jax.clear_caches()
    _compile_programs(3)
    assert memory_maps() < MAP_BUDGET
    assert not release_compiled_programs()
    assert _program._cache_size() == 3
