"""The grid of a sweep: its axes checked and flattened to per-point parameters.

A sweep is the outer product of named axes, in the order given (row-major):

* ``"stiffness_scale"``, ``"damping_scale"``: multiply every tissue stiffness / damping;
* ``"condition"``: names of :data:`stance_jax.model.conditions.CONDITIONS` (their scales multiply
  the two above);
* any name of :data:`stance_jax.model.names.PARAMETER_NAMES` (``"k_b_CD"``, ``"m"``, ``"d_AB"``,
  ...): the value replaces the base value, *before* the scales (so ``k_b_CD`` = 1e5 at stiffness
  scale 0.5 simulates 5e4);
* ``"seed"``: integer seeds of the perturbation torque (``jax.random.PRNGKey(seed)``);
* ``"control_stiffness"``, ``"control_damping"``, ``"control_delay"``, ``"control_integral"``,
  ``"control_proprioceptive_weight"``, ``"control_visual_weight"``: a gain of the sweep's
  :class:`~stance_jax.model.control.DelayedPD` (K_p N m/rad, K_d N m s/rad, tau s, K_i
  N m/(rad s), the sensory weights W_P and W_V), replacing the controller's value.

Everything here runs on the host, before anything is compiled.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..memory import check_memory
from ..model.conditions import CONDITIONS
from ..model.control import AbstractController, DelayedPD
from ..model.names import PARAMETER_NAMES, UNITS, ParameterError, split_name
from ..model.params import ANGLE_SIGN, Params, thesis_parameters
from ..model.params import set as set_parameter

SCALE_AXES = ("stiffness_scale", "damping_scale")
CONDITION_AXIS = "condition"
SEED_AXIS = "seed"
CONTROL_AXES = {
    f"control_{gain}": gain
    for gain in (
        "stiffness",
        "damping",
        "delay",
        "integral",
        "proprioceptive_weight",
        "visual_weight",
    )
}
"""Axis name -> the :class:`~stance_jax.model.control.DelayedPD` field it sets."""
BYTES_PER_POINT = 1000
"""Host memory a sweep holds per point at its peak: the plan, the chunks' metrics and their
concatenation, the Dataset, with room for writing its file (the measured shares: docs/sweeps.md)."""


class SweepError(ValueError):
    """A sweep specification is invalid; raised before anything is compiled."""


def _axis_values(name: str, values) -> np.ndarray:
    if isinstance(values, (str, bytes)) or not isinstance(values, (Sequence, np.ndarray)):
        raise SweepError(f"axis {name!r}: expected a sequence of values, got {values!r}")
    if len(values) == 0:
        raise SweepError(f"axis {name!r}: no values (an empty range)")
    if name == CONDITION_AXIS:
        unknown = [v for v in values if v not in CONDITIONS]
        if unknown:
            raise SweepError(
                f"axis 'condition': unknown condition(s) {unknown}; "
                f"expected names from: {', '.join(CONDITIONS)}"
            )
        array = np.asarray(list(values), dtype=object).astype(str)
    elif name == SEED_AXIS:
        array = np.asarray(values)
        if array.dtype.kind not in "iu" or np.any(array < 0) or np.any(array >= 2**32):
            raise SweepError(f"axis 'seed': expected integers in [0, 2**32), got {list(values)}")
        array = array.astype(np.int64)
    elif name in SCALE_AXES or name in PARAMETER_NAMES or name in CONTROL_AXES:
        try:
            array = np.asarray(values, dtype=np.float64)
        except (TypeError, ValueError):
            raise SweepError(f"axis {name!r}: expected numbers, got {list(values)!r}") from None
        if array.ndim != 1 or not np.all(np.isfinite(array)):
            raise SweepError(f"axis {name!r}: expected finite numbers, got {list(values)!r}")
        if name in SCALE_AXES and np.any(array < 0):
            raise SweepError(f"axis {name!r}: scales must not be negative, got {list(values)!r}")
    else:
        raise SweepError(
            f"unknown sweep axis {name!r}; expected 'stiffness_scale', 'damping_scale', "
            f"'condition', 'seed', a controller gain ({', '.join(CONTROL_AXES)}) or a parameter "
            f"name ({', '.join(PARAMETER_NAMES)})"
        )
    if len(np.unique(array)) != len(array):
        raise SweepError(f"axis {name!r}: repeated values in {list(values)!r}")
    return array


def linspace_axis(text: str, name: str = "range") -> np.ndarray:
    """Parse ``"START:STOP:N"`` (N >= 1 points, START <= STOP; N = 1 needs START == STOP)."""
    parts = text.split(":")
    if len(parts) != 3:
        raise SweepError(f"{name}: {text!r} is not START:STOP:N")
    try:
        start, stop = float(parts[0]), float(parts[1])
        n = int(parts[2])
    except ValueError:
        raise SweepError(
            f"{name}: {text!r} is not START:STOP:N with numbers START, STOP and an integer N"
        ) from None
    if not (math.isfinite(start) and math.isfinite(stop)):
        raise SweepError(f"{name}: {text!r} has a non-finite bound")
    if n < 1:
        raise SweepError(f"{name}: {text!r} asks for N = {n} points; expected N >= 1")
    if stop < start:
        raise SweepError(f"{name}: {text!r} is reversed (STOP < START)")
    if n > 1 and stop == start:
        raise SweepError(f"{name}: {text!r} is an empty range (START == STOP) with N = {n} > 1")
    if n == 1 and stop != start:
        raise SweepError(f"{name}: {text!r} has N = 1 but START != STOP; give START:START:1")
    return np.linspace(start, stop, n)


@dataclasses.dataclass(frozen=True)
class Plan:
    """The validated grid flattened to per-point numbers (host numpy arrays, row-major order)."""

    axes: dict  # name -> checked values, in the order given
    names: tuple  # the swept parameter names
    values: np.ndarray  # (points, len(names)) parameter values, SI
    stiffness: np.ndarray  # (points,) stiffness scale, conditions included
    damping: np.ndarray  # (points,) damping scale, conditions included
    seeds: np.ndarray  # (points,)
    control_names: tuple = ()  # the swept controller gains (axis names of CONTROL_AXES)
    control_values: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 0)))

    @classmethod
    def from_axes(cls, axes: Mapping[str, Sequence | np.ndarray], base: Params, seed: int) -> Plan:
        """Check ``axes`` and every point of their grid (see :func:`validate_axes`)."""
        if not isinstance(axes, Mapping) or not axes:
            raise SweepError(
                "a sweep needs at least one axis, e.g. {'stiffness_scale': [0.25, 0.5]}"
            )
        axes = {name: _axis_values(name, values) for name, values in axes.items()}
        check_size(math.prod(len(v) for v in axes.values()))
        index = np.meshgrid(*(np.arange(len(v)) for v in axes.values()), indexing="ij")
        flat = {name: values[i.ravel()] for (name, values), i in zip(axes.items(), index)}
        n = index[0].size
        stiffness = flat.get("stiffness_scale", np.ones(n))
        damping = flat.get("damping_scale", np.ones(n))
        if CONDITION_AXIS in flat:
            stiffness = stiffness * np.array(
                [CONDITIONS[c].stiffness_scale for c in flat[CONDITION_AXIS]]
            )
            damping = damping * np.array(
                [CONDITIONS[c].damping_scale for c in flat[CONDITION_AXIS]]
            )
        names = tuple(name for name in axes if name in PARAMETER_NAMES)
        values = np.stack([flat[name] for name in names], axis=1) if names else np.zeros((n, 0))
        seeds = flat[SEED_AXIS] if SEED_AXIS in flat else np.full(n, seed, dtype=np.int64)
        _validate_points(base, names, values)
        control_names = tuple(name for name in axes if name in CONTROL_AXES)
        control_values = (
            np.stack([flat[name] for name in control_names], axis=1)
            if control_names
            else np.zeros((n, 0))
        )
        return cls(axes, names, values, stiffness, damping, seeds, control_names, control_values)

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(v) for v in self.axes.values())

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    def label(self, index: int) -> dict:
        """``{axis: value}`` of the point at flat ``index`` (Python scalars)."""
        position = np.unravel_index(index, self.shape)
        return {name: values[k].item() for (name, values), k in zip(self.axes.items(), position)}

    def parameters(self, base: Params, index: np.ndarray) -> Params:
        """The batch of ``Params`` of the points at the flat indices ``index``."""
        return _point_parameters(
            base,
            self.names,
            jnp.asarray(self.values[index]),
            jnp.asarray(self.stiffness[index]),
            jnp.asarray(self.damping[index]),
        )

    def controllers(self, controller: AbstractController, index: np.ndarray):
        """The batch of controllers of the points at ``index``: ``controller`` with its gains
        broadcast along a leading points axis and the swept ones set (``Passive()`` as given)."""
        if not isinstance(controller, DelayedPD):
            return controller
        fields = {
            gain: jnp.broadcast_to(jnp.asarray(value, jnp.float64), (len(index),))
            for gain in CONTROL_AXES.values()
            if (value := getattr(controller, gain)) is not None
        }
        for j, name in enumerate(self.control_names):
            fields[CONTROL_AXES[name]] = jnp.asarray(self.control_values[index, j])
        # tree_at, not the constructor: its fields are annotated as one controller's scalars
        return eqx.tree_at(
            lambda c: [getattr(c, gain) for gain in fields], controller, list(fields.values())
        )


def check_controller(plan: Plan, controller: AbstractController) -> None:
    """:class:`SweepError` unless every point of ``plan`` gives ``controller`` valid gains: swept
    gains need a :class:`~stance_jax.model.control.DelayedPD` (``control_integral`` one with an
    integral term), a positive delay, sensory weights in [0, 1] summing to at most 1."""
    if not plan.control_names:
        return
    if not isinstance(controller, DelayedPD):
        raise SweepError(
            f"sweep axes {list(plan.control_names)} set controller gains; expected "
            f"controller=DelayedPD(...), got {controller!r}"
        )
    if "control_integral" in plan.control_names and controller.integral is None:
        raise SweepError(
            "sweep axis 'control_integral': the controller has no integral term; give it one "
            "(DelayedPD(..., integral=0.0))"
        )
    column = dict(zip(plan.control_names, plan.control_values.T))
    if "control_delay" in column and np.any(column["control_delay"] <= 0):
        raise SweepError(
            f"sweep axis 'control_delay': {float(column['control_delay'].min())!r} s; expected "
            "positive delays"
        )
    weights = ("control_proprioceptive_weight", "control_visual_weight")
    for name in weights:
        if name in column and np.any((column[name] < 0) | (column[name] > 1)):
            bad = column[name][(column[name] < 0) | (column[name] > 1)][0]
            raise SweepError(f"sweep axis {name!r}: {float(bad)!r}; expected weights in [0, 1]")
    total = column.get(weights[0], controller.proprioceptive_weight) + column.get(
        weights[1], controller.visual_weight
    )
    if np.any(np.asarray(total) > 1):
        point = int(np.argmax(np.asarray(total) > 1)) if np.ndim(total) else 0
        raise SweepError(
            f"sweep point {plan.label(point)}: proprioceptive + visual weight = "
            f"{float(np.ravel(total)[point]):g}; expected at most 1 (the vestibular weight is 1 "
            "minus their sum)"
        )


def check_size(points: int, bytes_per_point: int = BYTES_PER_POINT, what: str = "a sweep") -> None:
    """:class:`~stance_jax.memory.MemoryLimitError` if ``points`` points of ``bytes_per_point``
    would not fit."""
    check_memory(f"{what} of {points:,} points", points * bytes_per_point)


def validate_axes(axes: Mapping[str, Sequence | np.ndarray], base: Params | None = None) -> int:
    """Check a grid as :func:`~stance_jax.sweep.sweep` does (names, values, every point's geometry);
    return its size."""
    return Plan.from_axes(axes, thesis_parameters() if base is None else base, 0).size


GEOMETRY_STEMS = ("d", "r", "alpha", "rest_angle")
"""Parameters of a unit's attachment geometry (:func:`_validate_points` checks each combination)."""
GEOMETRY_BLOCK = 1024
"""Distinct geometries checked at once (about 20 kB each while checked)."""


def _validate_points(
    base: Params, names: tuple[str, ...], values: np.ndarray, angle_range=(-0.5, 0.5)
) -> None:
    """``params.validate`` for every point, vectorised: signs per value, unit lengths per distinct
    geometry (in blocks of :data:`GEOMETRY_BLOCK`)."""
    for j, name in enumerate(names):
        stem, _ = split_name(name)
        column = values[:, j]
        if stem in ("m", "h", "I_zz", "g", "d", "r", "m_a") and np.any(column <= 0):
            raise ParameterError(
                f"sweep axis {name!r}: value {float(column[column <= 0][0])!r} must be positive"
            )
        if stem not in ("alpha", "rest_angle") and np.any(column < 0):
            raise ParameterError(
                f"sweep axis {name!r}: value {float(column[column < 0][0])!r} must not be negative"
            )
    columns = [j for j, name in enumerate(names) if split_name(name)[0] in GEOMETRY_STEMS]
    if columns:
        rows, first = np.unique(values[:, columns], axis=0, return_index=True)
    else:
        rows, first = np.zeros((1, 0)), np.zeros(1, dtype=int)
    swept = [names[j] for j in columns]
    bad = np.concatenate(
        [
            _bad_units(base, swept, rows[k : k + GEOMETRY_BLOCK], angle_range)
            for k in range(0, len(rows), GEOMETRY_BLOCK)
        ]
    )
    if np.any(bad):
        row = min(np.flatnonzero(bad.any(axis=1)), key=lambda k: first[k])  # of the first point
        point, unit = int(first[row]), int(np.flatnonzero(bad[row])[0])
        geometry = _geometry(base, swept, rows[row : row + 1])
        d, r, alpha = (float(geometry[stem][0, unit]) for stem in ("d", "r", "alpha"))
        label = {n: float(v) for n, v in zip(names, values[point])}
        raise ParameterError(
            f"sweep point {label}: unit {UNITS[unit]} (d={d!r} m, r={r!r} m, alpha={alpha!r} rad) "
            f"has no real positive length for sway angles in {angle_range} rad"
        )


def _geometry(base: Params, names: list[str], rows: np.ndarray) -> dict[str, np.ndarray]:
    """``{stem: (rows, 4)}``: the base geometry with ``names`` set to each row's values."""
    geometry = {
        stem: np.tile(np.asarray(getattr(base.geometry, stem), dtype=float), (len(rows), 1))
        for stem in GEOMETRY_STEMS
    }
    for j, name in enumerate(names):
        stem, unit = split_name(name)
        geometry[stem][:, unit] = rows[:, j]
    return geometry


def _bad_units(base: Params, names: list[str], rows: np.ndarray, angle_range) -> np.ndarray:
    """``(rows, 4)``: whether a unit has no real positive length (3.1)-(3.2) at some angle of
    ``angle_range``."""
    geometry = _geometry(base, names, rows)
    d, r = geometry["d"], geometry["r"]
    angles = np.concatenate(
        [
            np.broadcast_to(np.linspace(*angle_range, 201)[:, None, None], (201,) + d.shape),
            geometry["rest_angle"][None],
        ],
        axis=0,
    )
    squared = d**2 + r**2 - 2 * d * r * np.cos(angles + ANGLE_SIGN * geometry["alpha"])
    return ~np.all(squared > 1e-12, axis=0)


def point_parameters(
    base: Params,
    names: tuple[str, ...],
    values: Float[Array, "points k"],
    stiffness: Float[Array, " points"],
    damping: Float[Array, " points"],
) -> Params:
    """A batch of ``Params`` (leading axis = points): names set to ``values``, then scaled."""

    def one(v, s, c):
        p = base
        for j, name in enumerate(names):
            p = set_parameter(p, name, v[j])
        return p.scaled(s, c)

    return jax.vmap(one)(values, stiffness, damping)


_point_parameters = eqx.filter_jit(point_parameters)
