"""The ``--controller`` options of the sub-commands: their defaults, parsing and the controller
value they ask for."""

from __future__ import annotations

import argparse
import math

from ..model.control import DEFAULT_PD
from ._common import CommandError, bounded, finite_float, integer

CONTROLLERS = ("passive", "pd")
"""The command line's ``--controller`` names."""

PD_DEFAULTS = {
    "control_stiffness": float(DEFAULT_PD.stiffness),
    "control_damping": float(DEFAULT_PD.damping),
    "control_delay": float(DEFAULT_PD.delay),
}
"""SI values of ``--controller pd`` options not given, those of
:data:`~stance_jax.model.control.DEFAULT_PD` (K_p N m/rad, K_d N m s/rad, tau s); a command may
read them as starts."""

_CONTROL_OPTIONS = ("control_stiffness", "control_damping", "control_delay", "control_integral")
_WEIGHT_OPTIONS = ("proprioceptive_weight", "visual_weight")
"""Sensory weights, W_P and W_V of ``DelayedPD`` (default 0: the sensed angle is the sway angle)."""

GAIN_LIMIT = 1e5
"""``--control-stiffness`` and ``--control-integral`` lie in 0..1e5 (SI; 156 m g h for the thesis
body): at 1e300 a simulation ran 57 s to its step limit and the linearisation reported rounding
noise."""
DAMPING_LIMIT = 1e4
"""``--control-damping`` at most 1e4 N m s/rad: the loop's gain crossover, near K_d / I (176 rad/s
for the thesis body), stays inside the 1e-2..1e3 rad/s that the exact-delay analysis searches
(:func:`~stance_jax.analysis.closed_loop.exact_unstable_roots`); at 1e5 it lies beyond and the loop
was called stable."""
DELAY_LIMIT = 10.0
"""``--control-delay`` at most 10 s (neural delays are 0.1-0.2 s; at 5 s the loop has 10 unstable
roots)."""

GAIN_RANGES = {
    "control_stiffness": (0.0, GAIN_LIMIT, "N m/rad"),
    "control_damping": (0.0, DAMPING_LIMIT, "N m s/rad"),
    "control_delay": (0.0, DELAY_LIMIT, "s"),
    "control_integral": (0.0, GAIN_LIMIT, "N m/(rad s)"),
    "control_proprioceptive_weight": (0.0, 1.0, ""),
    "control_visual_weight": (0.0, 1.0, ""),
}
"""The range of each gain on the command line (ends included; a delay must also be positive), as
``--control-*`` options and as ``stance sweep --param control_*=...`` axes."""

PADE_ORDERS = range(1, 13)
"""``--pade-order`` values: from order 13 on, the Pade coefficients span more than 1e16, beyond
double precision."""


def pade_order(text: str) -> int:
    """A Pade order in :data:`PADE_ORDERS`."""
    value = integer(text)
    if value not in PADE_ORDERS:
        raise argparse.ArgumentTypeError(
            f"{text!r} is outside {PADE_ORDERS.start}..{PADE_ORDERS.stop - 1}"
        )
    return value


def add_controller_arguments(parser) -> None:
    """``--controller``, ``--control-stiffness``, ``--control-damping``, ``--control-delay``,
    ``--control-integral``, ``--proprioceptive-weight``, ``--visual-weight``, ``--pade-order``
    (read back by :func:`controller_from_args`)."""
    group = parser.add_argument_group("active control (delayed feedback on the sway angle)")
    group.add_argument(
        "--controller",
        choices=CONTROLLERS,
        default="passive",
        metavar="NAME",
        help="passive (no feedback, the default) or pd: u = -(K_p alpha(t - tau) + "
        "K_d alpha'(t - tau) + K_i int alpha), a torque about both ankles",
    )
    group.add_argument(
        "--control-stiffness",
        type=bounded(0.0, GAIN_LIMIT, "N m/rad"),
        metavar="NM_PER_RAD",
        help=f"K_p in N m/rad, 0..{GAIN_LIMIT:g} (default {PD_DEFAULTS['control_stiffness']:g})",
    )
    group.add_argument(
        "--control-damping",
        type=bounded(0.0, DAMPING_LIMIT, "N m s/rad"),
        metavar="NMS_PER_RAD",
        help=f"K_d in N m s/rad, 0..{DAMPING_LIMIT:g} (default {PD_DEFAULTS['control_damping']:g})",
    )
    group.add_argument(
        "--control-delay",
        type=bounded(0.0, DELAY_LIMIT, "s"),
        metavar="S",
        help=f"feedback delay tau in s, above 0 and at most {DELAY_LIMIT:g} (default "
        f"{PD_DEFAULTS['control_delay']:g})",
    )
    group.add_argument(
        "--control-integral",
        type=bounded(0.0, GAIN_LIMIT, "N m/(rad s)"),
        metavar="X",
        help=f"K_i in N m/(rad s), 0..{GAIN_LIMIT:g} (default: no integral term)",
    )
    group.add_argument(
        "--proprioceptive-weight",
        type=finite_float,
        metavar="W_P",
        help="weight of the body-to-surface angle in the sensed angle alpha - W_P s - W_V v, "
        "0..1 (default 0)",
    )
    group.add_argument(
        "--visual-weight",
        type=finite_float,
        metavar="W_V",
        help="weight of the body-to-scene angle, 0..1, W_P + W_V at most 1 (default 0)",
    )
    group.add_argument(
        "--pade-order",
        type=pade_order,
        metavar="N",
        help=f"order of the Pade approximation of the delay, {PADE_ORDERS.start}.."
        f"{PADE_ORDERS.stop - 1} (default 4)",
    )


def pade_disagreement(order: int, growth: float, roots: float | int) -> list[str]:
    """The warning, if any, that the order-``order`` Pade closed loop (largest real part ``growth``,
    1/s) and the exact delay (``roots`` in the right half-plane) disagree on stability."""
    if not (math.isfinite(growth) and math.isfinite(roots)) or (growth < 0) == (roots == 0):
        return []
    exact = "stable" if roots == 0 else f"unstable ({roots:.0f} roots in the right half-plane)"
    return [
        f"the order-{order} Pade closed loop is {'stable' if growth < 0 else 'unstable'} "
        f"(largest real part {growth:.4g} 1/s) but with the exact delay it is {exact}: the "
        "verdict is the exact delay's, and a simulation runs the Pade loop; a higher "
        "--pade-order (at most 12) comes closer"
    ]


def controller_from_args(args, defaults=None):
    """The controller value the arguments ask for: :class:`~stance_jax.model.control.Passive` or
    :class:`~stance_jax.model.control.DelayedPD` (bad values: :class:`CommandError`, status 2).

    ``defaults`` (keys as :data:`PD_DEFAULTS`) replaces :data:`PD_DEFAULTS` for options not given,
    e.g. a fit's start values."""
    defaults = PD_DEFAULTS if defaults is None else defaults
    from ..model.control import DelayedPD, Passive

    options = _CONTROL_OPTIONS + _WEIGHT_OPTIONS + ("pade_order",)
    given = [name for name in options if getattr(args, name, None) is not None]
    if args.controller == "passive":
        if given:
            options = ", ".join("--" + name.replace("_", "-") for name in given)
            raise CommandError(f"{options} need(s) --controller pd (the controller is passive)")
        return Passive()
    values = {
        name: getattr(args, name) if getattr(args, name) is not None else defaults.get(name)
        for name in _CONTROL_OPTIONS
    }
    if not values["control_delay"] > 0:
        raise CommandError(
            f"--control-delay = {values['control_delay']!r} s; expected a positive delay"
        )
    weights = _sensory_weights(args)
    try:
        return DelayedPD(
            stiffness=values["control_stiffness"],
            damping=values["control_damping"],
            delay=values["control_delay"],
            integral=values["control_integral"],
            **weights,
            **({} if args.pade_order is None else {"pade_order": args.pade_order}),
        )
    except ValueError as error:
        raise CommandError(f"--controller pd: {error}") from None


def _sensory_weights(args) -> dict:
    """``--proprioceptive-weight`` and ``--visual-weight`` as ``DelayedPD`` keywords (those given),
    each in [0, 1] and their sum at most 1 (else :class:`CommandError`, status 2)."""
    weights = {name: getattr(args, name, None) for name in _WEIGHT_OPTIONS}
    weights = {name: value for name, value in weights.items() if value is not None}
    for name, value in weights.items():
        if not 0 <= value <= 1:
            option = "--" + name.replace("_", "-")
            raise CommandError(f"{option} {value:g}: expected a sensory weight from 0 to 1")
    if sum(weights.values()) > 1:
        raise CommandError(
            f"--proprioceptive-weight + --visual-weight = {sum(weights.values()):g}: expected at "
            "most 1 (the vestibular weight is 1 minus their sum)"
        )
    return weights
