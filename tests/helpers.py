"""What several test files share: the lists they parametrize over, tolerances and small helpers.

Import with ``from helpers import ...`` (``tests/`` is on ``sys.path``, as for ``notebooks.py``).

The lists of models and integrators are built on first use (module ``__getattr__``), not at import,
so that a test file which needs only a tolerance or :func:`linear_trace` does not import the model
and solver packages, and a change to those packages breaks only the tests that use the lists:

* :data:`MODELS` (and :data:`MODEL_IDS`): the ankle models, ``FullModel()``, ``QuasiStaticModel()``
  and the quasi-static plant under the delayed PD controller at :data:`PD_GAINS`;
* :data:`INTEGRATORS` (and :data:`INTEGRATOR_IDS`): the ``SolverSettings`` variants of
  ``stance_jax.solver`` (``DEFAULT``, ``FORWARD``, ``QUASISTATIC``) and ``ExpAB2()``;
* :data:`OBJECTIVES` (and :data:`OBJECTIVE_IDS`): builders ``trace -> (objective, free)`` of the
  fit objectives, one of each kind; :data:`FIT_SOLVERS` (and :data:`FIT_SOLVER_IDS`): Fisher
  scoring, an optimistix minimiser and two optax optimisers;
* :data:`TIGHT`: the tight adaptive reference (Rodas5 at rtol 1e-11), against which solvers are
  checked.

Use them as ``@pytest.mark.parametrize("model", helpers.MODELS, ids=helpers.MODEL_IDS)`` after
``import helpers``.
"""

import numpy as np

# ----------------------------------------------------------------------- tolerances and settings

TIGHT_RTOL = 1e-11
TIGHT_ATOL = 1e-14
TIGHT_MAX_STEPS = 1_000_000
"""The tight reference solve (:data:`TIGHT`): it agrees with CVODES at rtol 1e-12 to ~1e-10 rad
(docs/benchmarks.md)."""

# ----------------------------------------------------------- the delayed PD controller's truth

PD_GAINS = (400.0, 250.0, 0.15)
"""K_p (N m/rad), K_d (N m s/rad) and tau (s) of the synthetic closed loops: a stable,
physiological delayed PD controller."""

ACTIVE_TRUTH = {
    "stiffness_scale": 0.15,
    "control_stiffness": PD_GAINS[0],
    "control_damping": PD_GAINS[1],
    "control_delay": PD_GAINS[2],
    "noise_corner_hz": 0.5,
    "noise_torque": 3.0,
    "measurement_noise": 1e-4,
}
"""The parameters of the synthetic closed-loop traces that the active fits are tested on."""

# ------------------------------------------------------------------------------ fit objectives


def _fit_solvers():
    import optax
    import optimistix as optx

    from fit import FisherScoring

    return {
        "fisher-scoring": FisherScoring(),
        "bfgs": optx.BFGS(rtol=1e-10, atol=1e-8),
        "adam": optax.adam(0.3),
        "sgd": optax.sgd(0.5),
    }


def _objectives():
    """Builders ``trace -> (objective, free)`` of the fit objectives, one per kind."""
    import fit
    from stance_jax.model import ClosedLoop, QuasiStaticModel

    return {
        "trajectory": lambda trace: (
            fit.TrajectoryObjective.from_trace(trace, model=QuasiStaticModel()),
            [fit.Scale("stiffness"), fit.Scale("damping"), fit.Nuisance("alpha0")],
        ),
        "stochastic": lambda trace: (
            fit.StochasticObjective.from_trace(trace),
            [fit.Scale("stiffness"), fit.Scale("damping")],
        ),
        "stochastic-closed-loop": lambda trace: (
            fit.StochasticObjective.from_trace(
                trace, model=ClosedLoop(QuasiStaticModel(), pd_controller())
            ),
            [fit.Scale("stiffness"), fit.ControlGain("stiffness"), fit.ControlGain("delay")],
        ),
    }


def stochastic_objective(free, base, controller=None, *, data=None, noise_corner_hz=None):
    """The :class:`fit.StochasticObjective` of the free quantities ``free`` (values, the noise
    nuisances among them) under ``controller``
    (None: passive; ``data``: 20 samples of zeros at 20 Hz where only the model matters), as
    ``fit_trace`` builds it."""
    import jax.numpy as jnp

    from fit import ParameterSpace, StochasticData, StochasticObjective
    from fit.active import feedback_model

    model, noise = feedback_model(free, controller, noise_corner_hz)
    data = StochasticData(jnp.zeros(20), jnp.asarray(0.05), jnp.ones(20)) if data is None else data
    return StochasticObjective(ParameterSpace(list(free)), base, data, model=model, noise=noise)


# ------------------------------------------------------------------------------------ helpers


def linear_trace(sde, noise, meas, dt, n, seed):
    """Exact samples of the linear SDE (a stable closed loop), started from rest, 200 samples
    discarded, plus white measurement noise of SD ``meas``."""
    from fit.kalman import discretise

    Ad, Qd = (np.asarray(x) for x in discretise(sde, noise, dt))
    w, V = np.linalg.eigh(Qd)
    L = V * np.sqrt(np.clip(w, 0, None))
    rng = np.random.default_rng(seed)
    x, out = np.zeros(Ad.shape[0]), []
    for _ in range(n + 200):
        x = Ad @ x + L @ rng.normal(size=len(x))
        out.append(x[0])
    return np.asarray(out[200:]) + meas * rng.normal(size=n)


def pd_controller(**options):
    """``DelayedPD`` at :data:`PD_GAINS` (``options``: ``integral``, ``pade_order``)."""
    from stance_jax.model import DelayedPD

    return DelayedPD(*PD_GAINS, **options)


# ----------------------------------------------------------------- lists built on first use


def _models():
    from stance_jax.model import ClosedLoop, FullModel, QuasiStaticModel

    return {
        "full": FullModel(),
        "quasistatic": QuasiStaticModel(),
        "closed-loop": ClosedLoop(QuasiStaticModel(), pd_controller()),
    }


def _integrators():
    from stance_jax import solver

    return {
        "default": solver.DEFAULT,
        "forward": solver.FORWARD,
        "quasistatic": solver.QUASISTATIC,
        "expab2": solver.ExpAB2(),
    }


def _tight():
    from stance_jax.solver import SolverSettings

    return SolverSettings(rtol=TIGHT_RTOL, atol=TIGHT_ATOL, max_steps=TIGHT_MAX_STEPS)


_LAZY = {
    "MODELS": lambda: list(_models().values()),
    "MODEL_IDS": lambda: list(_models()),
    "INTEGRATORS": lambda: list(_integrators().values()),
    "INTEGRATOR_IDS": lambda: list(_integrators()),
    "TIGHT": _tight,
    "FIT_SOLVERS": lambda: list(_fit_solvers().values()),
    "FIT_SOLVER_IDS": lambda: list(_fit_solvers()),
    "OBJECTIVES": lambda: list(_objectives().values()),
    "OBJECTIVE_IDS": lambda: list(_objectives()),
}


def __getattr__(name):
    if name in _LAZY:
        value = globals()[name] = _LAZY[name]()
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
