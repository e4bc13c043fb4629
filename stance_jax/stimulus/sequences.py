"""Maximal-length ternary sequences (m-sequences over GF(3)), the states of a PRTS.

A shift register of ``n`` stages with a modulo-3 adder in its feedback runs the recurrence
``a[k + n] = -(c a[k + j] + b a[k]) mod 3`` of the characteristic polynomial
``x^n + c x^j + b`` over GF(3).  When that polynomial is primitive, the register passes through
all ``3^n - 1`` non-zero states before it repeats (Lidl & Niederreiter 1997, *Finite Fields*,
ch. 8): the sequence is an m-sequence.  Read with ``0, 1, 2 -> 0, +1, -1`` it is the
pseudorandom ternary sequence of Davies (1970, *System Identification for Self-Adaptive
Control*, ch. 3) that Peterka (2002, J Neurophysiol 88:1097) used for his tilt stimuli.

Properties (derived in ``docs/stimuli.md``, checked in ``tests/test_stimulus.py``): each
non-zero value occurs ``3^(n-1)`` times per period and 0 occurs ``3^(n-1) - 1`` times; the
second half-period is the negated first (``u[k + N/2] = -u[k]``), so a PRTS has power only at
odd harmonics; the periodic autocorrelation is ``2 * 3^(n-1)`` at lag 0, its negative at lag
``N/2`` and zero at every other lag.
"""

import functools

import numpy as np
from jaxtyping import Int

PRIMITIVE_TRINOMIALS: dict[int, tuple[int, int, int]] = {
    2: (1, 1, 2),
    3: (1, 2, 1),
    4: (1, 1, 2),
    5: (1, 2, 1),
    6: (1, 1, 2),
    7: (2, 2, 1),
    8: (3, 2, 2),
    9: (4, 2, 1),
}
"""``stages n -> (j, c, b)`` of a primitive trinomial ``x^n + c x^j + b`` over GF(3); the
tests verify each by its register's period ``3^n - 1``.  Five stages: ``x^5 + 2x + 1``."""


def polynomial(stages: int) -> str:
    """The feedback polynomial of ``stages`` as text, e.g. ``"x^5 + 2x + 1"``."""
    j, c, b = PRIMITIVE_TRINOMIALS[_checked(stages)]
    middle = f"{'' if c == 1 else c}x{'' if j == 1 else f'^{j}'}"
    return f"x^{stages} + {middle} + {b}"


def _checked(stages) -> int:
    if (
        isinstance(stages, bool)
        or not isinstance(stages, int)
        or stages not in PRIMITIVE_TRINOMIALS
    ):
        raise ValueError(
            f"stages = {stages!r}; expected an integer in {sorted(PRIMITIVE_TRINOMIALS)} "
            "(the stages with a primitive polynomial in PRIMITIVE_TRINOMIALS)"
        )
    return stages


@functools.cache
def _sequence(stages: int) -> np.ndarray:
    j, c, b = PRIMITIVE_TRINOMIALS[stages]
    period = 3**stages - 1
    a = np.zeros(period + stages, dtype=np.int64)
    a[:stages] = 1  # the register starts with every stage at 1
    for k in range(period):
        a[k + stages] = (-(c * a[k + j] + b * a[k])) % 3
    sequence = np.where(a[:period] == 2, -1, a[:period])
    sequence.flags.writeable = False
    return sequence


def ternary_m_sequence(stages: int = 5) -> Int[np.ndarray, "N"]:
    """One period, ``N = 3^stages - 1`` values in ``{-1, 0, +1}``, of the register of ``stages``
    stages started with every stage at 1 (``0, 1, 2 -> 0, +1, -1``)."""
    return _sequence(_checked(stages))
