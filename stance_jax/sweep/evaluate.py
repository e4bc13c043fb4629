"""Evaluating points: the pure point function, and a chunk of points sharded over devices.

Every point is evaluated by the same pure function (equilibrium, ``jax.jacfwd`` state space,
diffrax solve from the thesis initial condition, :mod:`stance_jax.analysis.simulation_metrics`),
``vmap``-ed over a chunk of points; the trajectory comes from the model it is given, the
linearisation always uses the full model.  Under a controller other than ``Passive()`` both are
of the closed loop (:class:`~stance_jax.model.control.ClosedLoop`, each point its own gains) and
the stability verdict is the exact delay's
(:func:`~stance_jax.analysis.closed_loop.exact_unstable_roots`); a stimulus, shared by every
point, adds to each point's torque.  Each chunk is padded to a multiple of the device count and
sharded over the local devices along a 1-D mesh axis ``"points"``; every device runs the same
jitted program on its shard (see :func:`_evaluate_chunk`), so the numbers do not depend on the
device count.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from jaxtyping import Array, Float

from ..analysis import closed_loop as cl
from ..analysis import simulation_metrics as mx
from ..analysis.linear import StateSpace, state_space
from ..model import FullModel
from ..model.base import AbstractAnkleModel
from ..model.control import AbstractController, ClosedLoop, Passive
from ..model.equilibrium import equilibrium, static_residual
from ..model.falls import DEFAULT_FALLS, AbstractFallCriterion
from ..model.inputs import SummedInputs, ZeroTorque
from ..model.params import Params
from ..model.perturbation import AbstractPerturbation
from ..simulate import solve
from ..solver import AbstractIntegrator
from ..stimulus.kinds import AbstractStimulus
from .grid import Plan

POINT_AXIS = "points"
"""Name of the 1-D device-mesh axis the points are sharded over."""
EQUILIBRIUM_TOLERANCE = 1e-8
"""Largest static acceleration (rad/s^2, m/s^2) accepted at a found equilibrium."""


def point_torques(perturbation: AbstractPerturbation | None, seeds, duration: float):
    """A batch of torque inputs, one per point, from ``jax.random.PRNGKey(seed)``."""
    keys = jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds, dtype=jnp.uint32))
    if perturbation is None:
        return jax.vmap(lambda k: ZeroTorque())(keys)
    return jax.vmap(lambda k: perturbation.torque(k, duration))(keys)


def evaluate_point(
    params: Params,
    torque,
    alpha0,
    ts: Float[Array, " n"],
    *,
    model: AbstractAnkleModel,
    settings: AbstractIntegrator,
    falls: AbstractFallCriterion | None = DEFAULT_FALLS,
    controller: AbstractController = Passive(),
    stimulus: AbstractStimulus | None = None,
) -> dict[str, Array]:
    """Equilibrium, state space, solve and trajectory metrics of one point (pure; vmapped by
    sweeps).

    ``model`` simulates the trajectory from rest at ``alpha0`` (tendon balance), stopping at a fall
    by ``falls``; the equilibrium and state space are the full model's.  A ``controller`` other
    than ``Passive()`` closes the loop of both (the state space is the Pade closed loop assembled
    from the plant's, :func:`~stance_jax.analysis.closed_loop.assemble`; ``unstable_roots`` the
    exact delay's); ``stimulus`` adds to ``torque``.
    """
    z_eq = equilibrium(params, throw=False)  # NaN where Levenberg-Marquardt did not converge
    plant = FullModel(friction=model.friction)
    ss = state_space(params, z_eq, model=plant)
    residual = static_residual(z_eq[:9], (params, jnp.asarray(0.0)))
    linear_ok = (jnp.max(jnp.abs(residual)) < EQUILIBRIUM_TOLERANCE) & jnp.all(jnp.isfinite(ss.A))
    closed = {}
    if not isinstance(controller, Passive):  # the closed loop from the plant's linearisation
        model = ClosedLoop(model, controller)
        linear = cl.plant_at(ss, plant)
        loop = cl.assemble(linear, controller)
        ss = StateSpace(
            A=loop.A,
            B=loop.B,
            C=loop.C,
            D=loop.D,
            z_eq=jnp.concatenate([z_eq, controller.steady_state(z_eq[0], 0.0)]),
        )
        closed = {"unstable_roots": cl.exact_unstable_roots(linear, controller)}
    if stimulus is not None:
        torque = SummedInputs((stimulus, torque))
    z0 = model.initial_state(alpha0, params)
    solution = solve(model, params, z0, ts, torque, settings=settings, falls=falls)
    out = mx.trajectory_metrics(solution, z_eq[0])
    out.update(
        solve_ok=solution.ok,
        linear_ok=linear_ok,
        num_steps=solution.num_steps,
        fell=solution.fell,
        fall_time_s=jnp.where(solution.fell, solution.fall_time, jnp.nan),
        A=ss.A,
        B=ss.B,
        z_eq=ss.z_eq,
        **closed,
    )
    return out


@eqx.filter_jit
def _evaluate_local(params, torques, controllers, stimulus, alpha0, ts, model, settings, falls):
    return jax.vmap(
        lambda p, u, c: evaluate_point(
            p,
            u,
            alpha0,
            ts,
            model=model,
            settings=settings,
            falls=falls,
            controller=c,
            stimulus=stimulus,
        )
    )(params, torques, controllers)


def _evaluate_chunk(params, torques, controllers, stimulus, alpha0, ts, model, settings, falls):
    """Evaluate a chunk sharded over the mesh ``"points"`` axis, one local program per device.

    Each addressable shard is ``vmap``-ed by the same jitted program on its own device; the
    calls are dispatched asynchronously, so the devices run concurrently, and the outputs are
    reassembled into arrays with the inputs' ``NamedSharding``.  Unlike one SPMD-partitioned
    ``jit``, which XLA compiles differently from the one-device program (``docs/sweeps.md``,
    "Devices"), this gives a device the program of a one-device run with the same per-device
    batch: the numbers do not depend on the device count.
    """
    leaves = jax.tree.leaves((params, torques, controllers))
    sharding = leaves[0].sharding
    devices = [shard.device for shard in leaves[0].addressable_shards]

    def local(tree, device):
        return jax.tree.map(
            lambda x: next(s.data for s in x.addressable_shards if s.device == device), tree
        )

    outputs = [
        _evaluate_local(
            local(params, d),
            local(torques, d),
            local(controllers, d),
            jax.device_put(stimulus, d),
            jax.device_put(alpha0, d),
            jax.device_put(ts, d),
            model,
            settings,
            falls,
        )
        for d in devices
    ]
    n = leaves[0].shape[0]
    return jax.tree.map(
        lambda *xs: jax.make_array_from_single_device_arrays(
            (n,) + xs[0].shape[1:], sharding, list(xs)
        ),
        *outputs,
    )


@jax.jit
def _linear_chunk(A, B, z_eq, linear_ok):
    def one(a, b, z, good):
        ss = StateSpace(
            A=jnp.where(good, a, -jnp.eye(a.shape[0])),
            B=b,
            C=jnp.zeros((1, a.shape[0])).at[0, 0].set(1.0),
            D=jnp.zeros((1, 1)),
            z_eq=z,
        )
        values = mx.linear_metrics(ss)
        return {
            k: jnp.where(good, v, jnp.nan if k != "stable" else False) for k, v in values.items()
        }

    return jax.vmap(one)(A, B, z_eq, linear_ok)


def points_sharding(devices) -> NamedSharding:
    """Shard along a 1-D mesh axis :data:`POINT_AXIS` of ``devices`` (default: every local
    device)."""
    devices = list(jax.local_devices() if devices is None else devices)
    return NamedSharding(Mesh(np.asarray(devices), (POINT_AXIS,)), PartitionSpec(POINT_AXIS))


def run_chunk(
    plan: Plan,
    base: Params,
    start: int,
    stop: int,
    chunk: int,
    sharding,
    ts,
    alpha0,
    torques_of,
    model,
    settings,
    falls,
    controller: AbstractController = Passive(),
    stimulus: AbstractStimulus | None = None,
) -> dict[str, np.ndarray]:
    """The results of the points ``start:stop`` of ``plan``, evaluated as one chunk of ``chunk``
    points (padded with the last point) sharded by ``sharding``; linear metrics on the CPU, the
    stability verdict the exact delay's under a controller."""
    index = np.minimum(np.arange(start, start + chunk), stop - 1)  # pad with the last point
    params, torques, controllers = jax.device_put(
        (
            plan.parameters(base, index),
            torques_of(plan.seeds[index]),
            plan.controllers(controller, index),
        ),
        sharding,
    )
    alpha0 = jnp.asarray(alpha0, dtype=jnp.float64)
    out = _evaluate_chunk(
        params, torques, controllers, stimulus, alpha0, ts, model, settings, falls
    )
    cpu = jax.local_devices(backend="cpu")[0]
    linear_out = _linear_chunk(
        *jax.device_put((out.pop("A"), out.pop("B"), out.pop("z_eq"), out["linear_ok"]), cpu)
    )
    out.update(linear_out)
    out = {k: np.asarray(v)[: stop - start] for k, v in out.items()}
    if "unstable_roots" in out:  # the Pade loop's verdict kept beside the exact delay's
        out["pade_stable"] = out["stable"]
        out["stable"] = out["linear_ok"] & (out["unstable_roots"] == 0)
    out["ok"] = out["solve_ok"] & out["linear_ok"]
    return out
