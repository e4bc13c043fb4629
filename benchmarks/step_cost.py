"""Cost of one Rodas5 step of the model and of its reverse-mode derivative, piece by piece.

    python benchmarks/step_cost.py

Why the gradient case of ``docs/benchmarks.md`` costs ~10 forward solves: every piece of a step
(right-hand side, its ``jacfwd``, the arrow factorisation and a stage solve) is timed alone, forward
and under ``jax.grad`` w.r.t. the state and the 36 tissue parameters, in ``lax.scan`` loops of 200
steps (no diffrax machinery, no checkpointing: what remains is XLA's cost of the backward ops).
"""

from __future__ import annotations

import os

os.environ.setdefault("PJRT_NPROC", "1")  # no LAPACK deadlock: docs/troubleshooting.md

import json
import time

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp

import stance_jax
from stance_jax.model import FullModel
from stance_jax.model.params import Tissue
from stance_jax.solver import ArrowSolve, Rodas5

STEPS = 200
PARAMS = stance_jax.thesis_parameters()
TERM = dfx.ODETerm(lambda t, z, p: FullModel().rhs(t, z, p))
JACOBIAN = jax.jacfwd(lambda z: FullModel().rhs(0.0, z, PARAMS))(
    FullModel().initial_state(0.01, PARAMS)
)


def with_tissue(v):
    return eqx.tree_at(
        lambda q: q.tissue,
        PARAMS,
        Tissue(v[:12].reshape(4, 3), v[12:24].reshape(4, 3), v[24:].reshape(4, 3)),
    )


def rodas_step(z, p):
    y1, _, dense, _, _ = Rodas5(linear_solve=ArrowSolve()).step(TERM, 0.0, 1e-3, z, p, None, False)
    return y1 + 1e-9 * dense["q"].sum(axis=0)


PIECES = {
    "Rodas5 step (h = 1 ms)": rodas_step,  # the default solver: arrow linear solve
    "right-hand side": lambda z, p: FullModel().rhs(0.0, z, p),
    "its jacfwd (18 x 18)": lambda z, p: jax.jacfwd(lambda y: FullModel().rhs(0.0, y, p))(z).sum(
        axis=1
    ),
    "arrow factor + one solve": lambda z, p: ArrowSolve().solve(
        ArrowSolve().factor(JACOBIAN + jnp.diag(z), 1e3)[0], z
    ),
}


def loop(piece):
    def run(z, v):
        p = with_tissue(v)

        def body(carry, _):
            return carry + 1e-9 * piece(carry, p), None

        return jnp.sum(jax.lax.scan(body, z, None, length=STEPS)[0])

    return run


def best_time(fn, *args, repeats=7):
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    z0 = FullModel().initial_state(0.01, PARAMS)
    t = PARAMS.tissue
    v0 = jnp.concatenate([t.mass.ravel(), t.stiffness.ravel(), t.damping.ravel()])
    rows = {}
    for name, piece in PIECES.items():
        run = loop(piece)
        forward = best_time(jax.jit(run), z0, v0) / STEPS
        reverse = best_time(jax.jit(jax.grad(run, argnums=(0, 1))), z0, v0) / STEPS
        rows[name] = {
            "forward_us": forward * 1e6,
            "grad_us": reverse * 1e6,
            "ratio": reverse / forward,
        }
        print(
            f"{name:24s} forward {forward * 1e6:7.1f} us  grad {reverse * 1e6:7.1f} us  ratio "
            f"{reverse / forward:5.1f}"
        )
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
