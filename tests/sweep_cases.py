"""Sweeps shared by tests/test_sweep*.py and tests/test_perturbation.py, computed once per session.

The chapter 7 cases use the same chunk shape (2 points), duration, sampling and torque type,
so they share one compiled program: the six conditions of section 1.3.4 and Table 5.2's four
stiffness levels from alpha(0) = 0.0002 rad under the chapter 7 perturbation.  The failing
case (noise torque, a step limit) is a second program, shared with the two-device subprocess.
"""

import functools

from stance_jax.model.conditions import CONDITIONS
from stance_jax.model.perturbation import NoisePerturbation, ThesisPerturbation
from stance_jax.solver import SolverSettings
from stance_jax.sweep import sweep

CHAPTER7 = dict(
    duration=20.0,
    alpha0=2e-4,
    perturbation=ThesisPerturbation(),
    seed=7,
    chunk_size=2,
    progress=False,
)
STIFFNESS_LEVELS = [1.0, 0.75, 0.5, 0.25]
"""Table 5.2: 100, 75, 50 and 25 % of K_o (with damping)."""


@functools.cache
def conditions_sweep():
    return sweep({"condition": list(CONDITIONS)}, **CHAPTER7)


@functools.cache
def stiffness_sweep():
    return sweep({"stiffness_scale": STIFFNESS_LEVELS}, **CHAPTER7)


FAILING_CONDITIONS = ["damped-100", "stiffness-only", "damped-75", "damped-50"]
FAILING = dict(CHAPTER7, perturbation=NoisePerturbation(), settings=SolverSettings(max_steps=2000))
"""Band-limited noise (0.01 N m, 1 Hz) and at most 2,000 steps: the damped conditions need
1,100-1,400 steps for 20 s, stiffness-only (undamped tendon modes) over 4,000, so it fails."""


@functools.cache
def failing_sweep():
    return sweep({"condition": FAILING_CONDITIONS}, **FAILING)
