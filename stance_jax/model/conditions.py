"""The six mechanical conditions of section 1.3.4 as named parameter transforms.

``minimal-damping`` keeps 100 % stiffness and multiplies every damping by 0.1: the thesis
names the condition but not its factor; at 0.1 the sway mode still decays (rate about
0.0014 s^-1) but ten times slower than with nominal damping.
"""

import equinox as eqx

from .params import Params

MINIMAL_DAMPING_FACTOR = 0.1


class Condition(eqx.Module):
    """A stiffness and damping scale applied to every tissue of every unit."""

    name: str = eqx.field(static=True)
    stiffness_scale: float
    damping_scale: float

    def apply(self, params: Params) -> Params:
        return params.scaled(self.stiffness_scale, self.damping_scale)


CONDITIONS = {
    c.name: c
    for c in (
        Condition("damped-100", 1.0, 1.0),
        Condition("damped-75", 0.75, 1.0),
        Condition("damped-50", 0.5, 1.0),
        Condition("damped-25", 0.25, 1.0),
        Condition("stiffness-only", 1.0, 0.0),
        Condition("minimal-damping", 1.0, MINIMAL_DAMPING_FACTOR),
    )
}
"""Named conditions, in the order of section 1.3.4."""


def condition(name: str) -> Condition:
    """Look up a condition by name; ``ValueError`` lists the known names."""
    if name not in CONDITIONS:
        raise ValueError(f"unknown condition {name!r}; expected one of: {', '.join(CONDITIONS)}")
    return CONDITIONS[name]
