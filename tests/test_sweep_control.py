"""Sweeps under delayed feedback and a known stimulus: the controller's gains as axes, the exact
delay's stability verdict against the critical delay, the stimulus at every point against
``simulate``, the quasi-static closed loop's check, and the refusals."""

import json

import numpy as np
import pytest

import stance_jax
from stance_jax import sweep as sw
from stance_jax.analysis import closed_loop as cl
from stance_jax.analysis import simulation_metrics as metrics
from stance_jax.cli import main
from stance_jax.model import FullModel, QuasiStaticModel
from stance_jax.model.control import ClosedLoop, DelayedPD
from stance_jax.model.equilibrium import equilibrium
from stance_jax.model.inputs import ZeroTorque
from stance_jax.simulate import simulate
from stance_jax.stimulus import Multisine, SurfaceTilt, VisualTilt

THESIS = stance_jax.thesis_parameters()
PD = DelayedPD(640.0, 250.0, 0.1, visual_weight=0.2)
"""The command line's default gains (K_p 1 m g h, K_d 250 N m s/rad) with a visual weight."""
VISUAL = VisualTilt(Multisine.design(20.0, 0.05, 3.0, slope=1.0, rms=0.01))
DURATION = 2.0


@pytest.fixture(scope="module")
def critical_delay():
    """The exact loop's critical delay at the thesis body (0.143 s; python-control checks the
    formula in test_closed_loop.py)."""
    return float(cl.critical_delay(cl.linear_plant(THESIS), PD))


@pytest.fixture(scope="module")
def delays(critical_delay):
    return [0.1, critical_delay - 0.01, critical_delay + 0.01, 5.0]


@pytest.fixture(scope="module")
def closed_sweep(delays):
    return sw.sweep(
        {"control_delay": delays, "control_visual_weight": [0.0, 0.2]},
        controller=PD,
        stimulus=VISUAL,
        duration=DURATION,
        model=FullModel(),
        progress=False,
    )


def test_stability_is_the_exact_delays_across_the_critical_delay(closed_sweep, critical_delay):
    assert 0.13 < critical_delay < 0.16
    assert closed_sweep.attrs["failed_points"] == 0
    for w in (0.0, 0.2):  # the weights of a still scene do not change the loop's stability
        point = closed_sweep.sel(control_visual_weight=w)
        np.testing.assert_array_equal(point.stable.values, [True, True, False, False])
        assert point.unstable_roots.values[0] == 0 and point.unstable_roots.values[2] == 2
        # at 5 s the order-4 Pade loop calls it stable; the exact delay has 10 roots on the right
        assert point.unstable_roots.values[3] == 10 and bool(point.pade_stable.values[3])
    assert sw.metadata(closed_sweep)["controller"]["control_stiffness_Nm_per_rad"] == 640.0
    assert sw.metadata(closed_sweep)["stimulus"]["kind"] == "visual"


@pytest.mark.parametrize("weight", [0.0, 0.2])
def test_each_point_is_simulate_of_its_closed_loop(closed_sweep, weight):
    """A visual tilt enters only the sensed angle: at W_V = 0 the point is the loop without it."""
    controller = DelayedPD(640.0, 250.0, 0.1, visual_weight=weight)
    torque = VISUAL if weight else ZeroTorque()
    solution = simulate(
        THESIS, duration=DURATION, model=ClosedLoop(FullModel(), controller), torque=torque
    )
    point = closed_sweep.sel(control_delay=0.1, control_visual_weight=weight)
    expected = metrics.trajectory_metrics(solution, equilibrium(THESIS)[0])
    for name in metrics.TRAJECTORY_METRICS:
        np.testing.assert_allclose(float(point[name]), float(expected[name]), rtol=1e-6)
    if weight:
        other = closed_sweep.sel(control_delay=0.1, control_visual_weight=0.0)
        assert abs(float(point.rms_sway_rad) / float(other.rms_sway_rad) - 1) > 0.01


def test_a_surface_tilt_moves_a_passive_sweep_as_simulate_does():
    tilt = SurfaceTilt(Multisine.design(20.0, 0.05, 3.0, slope=0.0, rms=0.005))
    ds = sw.sweep(
        {"stiffness_scale": [0.5, 1.0]},
        stimulus=tilt,
        duration=DURATION,
        model=FullModel(),
        progress=False,
    )
    assert "unstable_roots" not in ds and "controller" not in sw.metadata(ds)
    for scale in (0.5, 1.0):
        params = THESIS.scaled(scale, 1.0)
        solution = simulate(params, duration=DURATION, torque=tilt)
        expected = metrics.trajectory_metrics(solution, equilibrium(params)[0])
        for name in metrics.TRAJECTORY_METRICS:
            np.testing.assert_allclose(
                float(ds.sel(stiffness_scale=scale)[name]), float(expected[name]), rtol=1e-6
            )
        still = simulate(THESIS.scaled(scale, 1.0), duration=DURATION)
        assert not np.allclose(solution.internal_torque, still.internal_torque, rtol=1e-3)


def test_the_quasistatic_closed_loop_is_checked_against_the_full_one():
    ds = sw.sweep(
        {"control_stiffness": [500.0, 800.0]},
        controller=DelayedPD(640.0, 250.0, 0.12, visual_weight=0.2),
        stimulus=VISUAL,
        duration=DURATION,
        model=QuasiStaticModel(),
        progress=False,
    )
    check = sw.metadata(ds)["model_check"]
    assert check["used"] == "quasistatic" and len(check["points"]) == 2
    assert 0 < check["max_abs_diff_rad"] <= check["tolerance_rad"]
    assert bool(ds.stable.all()) and ds.attrs["failed_points"] == 0


@pytest.mark.parametrize(
    ("axes", "controller", "stimulus", "match"),
    [
        ({"control_delay": [0.1]}, None, None, r"set controller gains; expected controller="),
        ({"control_integral": [1.0]}, PD, None, r"no integral term"),
        ({"control_delay": [0.0, 0.1]}, PD, None, r"'control_delay': 0.0 s; expected positive"),
        ({"control_proprioceptive_weight": [0.5, 0.9]}, PD, None, r"weight = 1.1"),
        ({"control_visual_weight": [0.5, 1.5]}, PD, None, r"1.5; expected weights in \[0, 1\]"),
        ({"stiffness_scale": [1.0]}, "pd", None, r"controller 'pd'; expected Passive\(\)"),
        ({"stiffness_scale": [1.0]}, None, "visual", r"stimulus 'visual'; expected None"),
    ],
)
def test_bad_controllers_and_stimuli_are_refused_before_compiling(
    axes, controller, stimulus, match
):
    options = {} if controller is None else {"controller": controller}
    with pytest.raises(sw.SweepError, match=match):
        sw.sweep(axes, stimulus=stimulus, duration=1.0, progress=False, **options)


def test_command_line_sweeps_a_gain_under_a_stimulus(capsys):
    code = main(
        [
            "sweep",
            "--controller",
            "pd",
            "--param",
            "control_delay=5:5:1",
            "--stimulus",
            "multisine",
            "--stimulus-kind",
            "visual",
            "--stimulus-amplitude",
            "0.5",
            "--visual-weight",
            "0.2",
            "--duration",
            "1",
            "--model",
            "full",
            "--quiet",
            "--json",
        ]
    )
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["controller"]["visual_weight"] == 0.2
    assert out["stimulus"]["kind"] == "visual"
    (point,) = out["points"]
    assert point["unstable_roots"] == 10 and point["pade_stable"] and not point["stable"]


@pytest.mark.parametrize(
    ("arguments", "match"),
    [
        (["--param", "control_delay=0.1:0.2:2"], "expected controller=DelayedPD"),
        (["--controller", "pd", "--param", "control_damping=0:1e5:2"], "in 0..10000 N m s/rad"),
        (["--controller", "pd", "--param", "control_gain=0:1:2"], "expected a controller gain"),
    ],
)
def test_command_line_refuses_bad_gain_axes_in_one_line(capsys, arguments, match):
    assert main(["sweep", *arguments, "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0]
