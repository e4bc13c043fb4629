"""Make ``data/sample_release.csv``: a synthetic release (return-from-lean) trace.

The model with the thesis parameters (``data/thesis_parameters.json``) at stiffness scale
``STIFFNESS_SCALE`` and damping scale ``DAMPING_SCALE`` is released from ``ALPHA0`` rad with
the thesis initial condition (static tendon balance, at rest) and simulated for ``DURATION``
seconds (Kvaerno5, rtol 1e-9); the angle is sampled at ``RATE`` Hz and white Gaussian noise
of standard deviation ``NOISE_RAD`` (NumPy generator seed ``SEED``) is added.  Columns:
``time_s,angle_rad``.  ``stance fit data/sample_release.csv --objective trajectory --free
stiffness_scale,damping_scale`` recovers the two scales.

Run: ``python data/make_sample_release.py [--overwrite]``.
"""

import argparse
import pathlib

import numpy as np

import stance_jax
from stance_jax.simulate import simulate
from stance_jax.solver import SolverSettings

STIFFNESS_SCALE = 0.8
DAMPING_SCALE = 3.0
ALPHA0 = 0.01
DURATION = 10.0
RATE = 100.0
NOISE_RAD = 2e-5
SEED = 20261213
PATH = pathlib.Path(__file__).with_name("sample_release.csv")


def make() -> np.ndarray:
    params = stance_jax.thesis_parameters().scaled(STIFFNESS_SCALE, DAMPING_SCALE)
    solution = simulate(params, ALPHA0, DURATION, sample_rate=RATE,
                        settings=SolverSettings(rtol=1e-9, atol=1e-12))
    noise = np.random.default_rng(SEED).normal(0.0, NOISE_RAD, len(solution.t))
    return np.column_stack([np.asarray(solution.t), np.asarray(solution.alpha) + noise])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--overwrite", action="store_true")
    args = parser.parse_args()
    if PATH.exists() and not args.overwrite:
        raise SystemExit(f"{PATH} exists; pass --overwrite to replace it")
    table = make()
    tmp = PATH.with_name(PATH.name + ".partial")
    np.savetxt(tmp, table, delimiter=",", header="time_s,angle_rad", comments="", fmt=["%.2f", "%.10e"])
    tmp.replace(PATH)
    print(f"wrote {PATH} ({len(table)} rows)")


if __name__ == "__main__":
    main()
