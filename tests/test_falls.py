"""Falls as events (docs/model.md, "Falls"): a simulation stops where the centre of mass leaves the
base of support, says when, and reports metrics up to the fall; a fall is a result, not a
failure."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stance_jax.cli import main
from stance_jax.memory import MemoryLimitError
from stance_jax.model import Auto, FullModel
from stance_jax.model.falls import AngleLimit, BaseOfSupport
from stance_jax.model.params import thesis_parameters
from stance_jax.simulate import check_sampling, sample_times, simulate, solve
from stance_jax.sweep import sweep

MODEL = FullModel()


@pytest.fixture(scope="module")
def thesis():
    return thesis_parameters()


@pytest.fixture(scope="module")
def soft(thesis):
    """10 % stiffness: below the critical stiffness, so the body falls forward within seconds."""
    return thesis.scaled(0.1, 1.0)


def _free_fall_crossing(params, alpha0, limit_of_x, duration=3.0, rate=2000.0):
    """When ``limit_of_x(h sin alpha)`` first changes sign on a dense trajectory solved without
    fall detection (linear interpolation between samples 0.5 ms apart)."""
    sol = simulate(params, alpha0, duration, sample_rate=rate, falls=None)
    x = float(params.body.h) * np.sin(np.asarray(sol.alpha))
    margin = limit_of_x(x)
    i = int(np.flatnonzero(margin <= 0)[0])
    t = np.asarray(sol.t)
    return t[i - 1] + margin[i - 1] / (margin[i - 1] - margin[i]) * (t[i] - t[i - 1])


def test_the_base_of_support_is_the_farthest_attachment_on_each_side(thesis):
    toe, heel = BaseOfSupport().edges(thesis)
    d = np.asarray(thesis.geometry.d)
    assert float(toe) == pytest.approx(d[0]) == pytest.approx(0.12847)
    assert float(heel) == pytest.approx(d[1:].max()) == pytest.approx(0.07976)
    limits = BaseOfSupport().describe(thesis)
    assert limits["forward_limit_rad"] == pytest.approx(math.asin(0.12847 / 0.87))
    assert limits["backward_limit_rad"] == pytest.approx(math.asin(0.07976 / 0.87))


def test_a_soft_ankle_falls_forward_where_the_centre_of_mass_passes_the_toe(soft):
    sol = simulate(soft, 0.01, 20.0)
    assert bool(sol.fell) and bool(sol.ok)
    expected = _free_fall_crossing(soft, 0.01, lambda x: 0.12847 - x)
    assert float(sol.fall_time) == pytest.approx(expected, abs=2e-4)
    standing = np.asarray(sol.standing)
    assert np.all(np.isnan(np.asarray(sol.state)[~standing]))
    assert np.all(np.isfinite(np.asarray(sol.state)[standing]))
    summary = sol.summary()
    assert summary["fell"] and summary["fall_direction"] == "forward"
    assert summary["fall_time_s"] == pytest.approx(expected, abs=2e-4)
    assert summary["alpha_max_rad"] <= math.asin(0.12847 / 0.87)


def test_a_backward_lean_falls_past_the_heel(soft):
    sol = simulate(soft, -0.01, 20.0)
    expected = _free_fall_crossing(soft, -0.01, lambda x: x + 0.07976)
    assert bool(sol.fell) and sol.summary()["fall_direction"] == "backward"
    assert float(sol.fall_time) == pytest.approx(expected, abs=2e-4)


def test_a_stated_angle_limit_stops_at_that_angle(soft):
    sol = simulate(soft, 0.01, 20.0, falls=AngleLimit(0.05))
    h = float(soft.body.h)
    expected = _free_fall_crossing(soft, 0.01, lambda x: 0.05 - np.arcsin(x / h))
    assert float(sol.fall_time) == pytest.approx(expected, abs=2e-4)
    assert float(np.nanmax(np.asarray(sol.alpha))) <= 0.05


def test_without_a_fall_the_event_changes_nothing(thesis):
    """The same steps and the same states to round-off (bit for bit under XLA's default fusion
    emitters; 3.5e-13 apart under the loop emitters of tests/conftest.py)."""
    with_falls = simulate(thesis, 0.01, 10.0)
    without = simulate(thesis, 0.01, 10.0, falls=None)
    assert not bool(with_falls.fell) and math.isinf(float(with_falls.fall_time))
    np.testing.assert_allclose(
        np.asarray(with_falls.state), np.asarray(without.state), rtol=0, atol=1e-11
    )
    assert int(with_falls.num_steps) == int(without.num_steps)


@pytest.mark.slow
def test_the_fall_time_is_differentiable(soft):
    """d(fall time)/d(stiffness scale) through the event's root find equals a central difference."""
    ts = sample_times(5.0, 10.0)

    def fall_time(scale):
        params = soft.scaled(scale, 1.0)
        return solve(MODEL, params, MODEL.initial_state(0.01, params), ts).fall_time

    grad = float(jax.jit(jax.grad(fall_time))(1.0))
    step = 1e-4
    central = (float(fall_time(1.0 + step)) - float(fall_time(1.0 - step))) / (2 * step)
    assert grad > 0  # a stiffer ankle falls later
    assert grad == pytest.approx(central, rel=1e-3)


def test_starting_past_the_toe_is_refused(thesis):
    with pytest.raises(ValueError, match=r"alpha0 = 0.2 rad starts the body fallen.*0.1482"):
        simulate(thesis, 0.2, 1.0)


@pytest.mark.parametrize(
    "duration, rate, message",
    [
        (1e300, 100.0, "needs about"),
        (1e7, 100.0, "needs about"),
        (5.0, 1e300, "needs about"),
        (5.0, 0.01, "coarser than the sway"),
        (0.1, 2.0, "gives 1 sample"),
        (math.inf, 100.0, "positive finite"),
    ],
)
def test_impossible_sampling_is_refused_before_allocating(duration, rate, message):
    with pytest.raises(ValueError, match=message):
        check_sampling(duration, rate)


def test_the_memory_estimate_names_the_limit(monkeypatch):
    monkeypatch.setenv("STANCE_JAX_MEMORY_LIMIT", "1e6")
    with pytest.raises(
        MemoryLimitError, match=r"2e\+03 output samples .* more than the limit of 1 MB"
    ):
        check_sampling(20.0, 100.0)
    assert check_sampling(1.0, 100.0) == 101


def test_a_sweep_marks_the_points_that_fell_and_reports_metrics_up_to_the_fall(thesis):
    ds = sweep({"stiffness_scale": [0.1, 1.0]}, duration=5.0, model=FullModel(), progress=False)
    fell = ds["fell"].values
    assert fell.tolist() == [True, False]
    assert ds["ok"].values.all() and ds.attrs["fallen_points"] == 1
    expected = _free_fall_crossing(thesis.scaled(0.1, 1.0), 0.01, lambda x: 0.12847 - x)
    assert float(ds["fall_time_s"].values[0]) == pytest.approx(expected, abs=2e-4)
    assert np.isnan(ds["fall_time_s"].values[1])
    assert 0.14 < float(ds["peak_sway_rad"].values[0]) <= math.asin(0.12847 / 0.87)
    assert float(ds["peak_sway_rad"].values[1]) == pytest.approx(0.01, rel=1e-6)
    assert not bool(ds["stable"].values[0])


def _run(capsys, *argv):
    try:
        code = main(list(argv))
    except SystemExit as exit_:  # argparse refuses the arguments
        code = exit_.code
    out, err = capsys.readouterr()
    return code, out, err


def test_the_command_line_reports_a_fall_as_a_result(capsys):
    code, out, _ = _run(
        capsys, "simulate", "--stiffness-scale", "0.1", "--duration", "20", "--json"
    )
    assert code == 0
    result = json.loads(out)
    assert result["fell"] is True and result["fall_direction"] == "forward"
    assert 1.0 < result["fall_time_s"] < 2.0
    assert result["alpha_max_rad"] <= result["falls"]["forward_limit_rad"]


def test_the_step_limit_message_names_an_unstable_set(capsys):
    code, _, err = _run(
        capsys, "simulate", "--stiffness-scale", "0.1", "--duration", "20", "--max-steps", "100"
    )
    assert code == 1
    line = err.strip().splitlines()[-1]
    assert (
        "(--max-steps 100)" in line
        and "the parameter set is unstable (largest eigenvalue real part 2.3" in line
    )


@pytest.mark.parametrize(
    "argv",
    [
        ["--duration", "1e300"],
        ["--duration", "1e7"],
        ["--sample-rate", "1e300"],
        ["--sample-rate", "0.01", "--duration", "5"],
        ["--max-steps", "0"],
    ],
)
def test_impossible_simulate_requests_get_one_line_and_status_2(capsys, tmp_path, argv):
    code, out, err = _run(capsys, "simulate", *argv, "--out", str(tmp_path / "out"))
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and "error:" in err
    assert not (tmp_path / "out").exists()


def test_a_sweep_of_an_impossible_duration_is_refused(capsys):
    code, _, err = _run(capsys, "sweep", "--stiffness-scale", "0.5:1:2", "--duration", "1e300")
    assert code == 2 and "needs about" in err and len(err.strip().splitlines()) == 1


def test_the_fall_margin_is_positive_while_standing(thesis):
    toe, heel = 0.12847, 0.07976
    h = float(thesis.body.h)
    for alpha, expected in (
        (0.0, heel),
        (0.05, toe - h * math.sin(0.05)),
        (-0.05, heel - h * math.sin(0.05)),
    ):
        assert float(BaseOfSupport().margin(jnp.asarray(alpha), thesis)) == pytest.approx(expected)
    with pytest.raises(ValueError, match="BaseOfSupport.toe = -1.0 m"):
        BaseOfSupport(toe=-1.0)


@pytest.mark.slow
def test_the_quasistatic_check_compares_trajectories_up_to_the_fall(thesis):
    """A falling check point does not force the full model: both models fall, at the same time, and
    agree before it (within the tolerance of ``Auto``)."""
    ds = sweep(
        {"stiffness_scale": [0.1, 1.0]}, duration=5.0, model=Auto(min_points=2), progress=False
    )
    assert ds.attrs["model"] == "quasistatic"
    assert ds.attrs["model_check_max_abs_diff_rad"] <= Auto().tolerance
    full = simulate(thesis.scaled(0.1, 1.0), 0.01, 5.0)
    assert bool(ds["fell"].values[0])
    assert float(ds["fall_time_s"].values[0]) == pytest.approx(float(full.fall_time), abs=1e-3)
