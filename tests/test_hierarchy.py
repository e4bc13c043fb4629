"""fit.hierarchy: the three-level normal model against dense Gaussian algebra, the table's checks,
and a known group difference recovered from simulated per-trial estimates."""

import math

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

import stance_jax  # noqa: F401  (float64)
from fit.hierarchy import (
    GroupError,
    Quantity,
    Trial,
    TrialTable,
    compare_groups,
    simulated_study,
    subject_log_density,
    subject_of,
    subject_posterior,
)
from fit.hierarchy.trials import leg_values, sway_values


def _subject(seed=0, n=4):
    rng = np.random.default_rng(seed)
    z, variance = rng.normal(size=n), rng.uniform(0.1, 0.5, n)
    observed = np.array([True, True, False, True][:n])
    return z, variance, observed


def test_subject_log_density_is_the_dense_marginal():
    z, variance, observed = _subject()
    mu, sigma2 = 0.3, 0.7
    dense = scipy.stats.multivariate_normal(
        np.full(observed.sum(), mu), np.diag(variance[observed]) + sigma2
    ).logpdf(z[observed])
    ours = subject_log_density(
        jnp.asarray(z), jnp.asarray(variance), jnp.asarray(observed), jnp.asarray(mu), sigma2
    )
    assert float(ours) == pytest.approx(dense, rel=1e-12)


def test_subject_posterior_is_gaussian_conditioning():
    """theta ~ N(mu, s2), z_i = theta + e_i: the conditional by the joint covariance's blocks."""
    z, variance, observed = _subject(1)
    mu, sigma2 = -0.2, 0.4
    zo, vo = z[observed], variance[observed]
    cross = np.full(zo.size, sigma2)
    joint = np.diag(vo) + sigma2
    mean = mu + cross @ np.linalg.solve(joint, zo - mu)
    var = sigma2 - cross @ np.linalg.solve(joint, cross)
    m, v = subject_posterior(
        jnp.asarray(z), jnp.asarray(variance), jnp.asarray(observed), jnp.asarray(mu), sigma2
    )
    assert (float(m), float(v)) == pytest.approx((mean, var), rel=1e-12)


def _trial(source, subject, group, value, se=0.01):
    return Trial(source, subject, group, {"tau": value}, {"tau": se})


def test_a_subject_in_two_groups_is_refused():
    trials = [_trial("a", "s1", "A", 0.2), _trial("b", "s1", "B", 0.2), _trial("c", "s2", "A", 0.2)]
    with pytest.raises(GroupError, match="subject 's1' has trials in groups 'A' and 'B' .b."):
        TrialTable.from_trials(trials, [Quantity("tau", "s")])


def test_a_quantity_one_subject_determines_is_refused():
    trials = [_trial("a", "s1", "A", 0.2), _trial("b", "s2", "A", 0.2, se=math.inf)]
    with pytest.raises(GroupError, match="'tau' is determined in fewer than two subjects"):
        TrialTable.from_trials(trials, [Quantity("tau", "s")])


def test_log_quantities_enter_by_the_delta_method_and_undetermined_trials_drop_out():
    trials = [_trial("a", "s1", "A", 0.2, 0.02), _trial("b", "s1", "A", -1.0)]
    trials += [_trial("c", "s2", "A", 0.25, 0.05)]
    table = TrialTable.from_trials(trials, [Quantity("tau", "s")])
    assert table.observed[0].tolist() == [[True, False], [True, False]]
    assert table.z[0, :, 0] == pytest.approx(np.log([0.2, 0.25]))
    assert np.sqrt(table.error_variance[0, :, 0]) == pytest.approx([0.1, 0.2])


@pytest.mark.parametrize(
    ("name", "pattern", "subject"),
    [
        ("data/control_3_trial_2.tsv", None, "control_3"),
        ("data/p07.csv", None, "p07"),
        ("x/S12-visit2.tsv", r"(S\d+)-visit", "S12"),
        ("x/S12-visit2.tsv", r"(?P<visit>v\w+)?(?P<subject>S\d+)", "S12"),
    ],
)
def test_subject_of_file_names(name, pattern, subject):
    assert subject_of(name, *([pattern] if pattern else [])) == subject


def test_the_simulated_study_has_the_spreads_it_states():
    """2000 subjects per group: the subjects' own delays scatter by 15 % (log) about 0.18 s and
    0.21 s, and an estimate minus its trial's mean over many trials keeps the stated error."""
    trials, own = simulated_study(0, subjects=2000, trials=2)
    for group, mean in (("controls", 0.18), ("patients", 0.21)):
        logs = np.log([v for k, v in own.items() if k.startswith(group)])
        assert logs.mean() == pytest.approx(math.log(mean), abs=0.01)
        assert logs.std(ddof=1) == pytest.approx(0.15, abs=0.01)
    pairs = np.array([t.values["tau"] for t in trials]).reshape(-1, 2)
    # two trials of one subject differ by trial scatter (8 % of ~0.19 s) and two errors of 0.03 s
    expected = math.sqrt(2 * (0.08 * 0.19) ** 2 + 2 * 0.03**2)
    assert np.std(pairs[:, 0] - pairs[:, 1]) == pytest.approx(expected, rel=0.05)


def test_a_known_group_difference_is_recovered():
    """20 subjects x 3 trials per group, the delay 0.03 s longer in the second: the difference's
    95 % interval covers the truth and excludes zero; the spread's covers the 15 % simulated."""
    report, table = compare_groups(simulated_study(seed=4)[0], [Quantity("tau", "s")])
    assert report["sampler"]["converged"], report["sampler"]["message"]
    lo, hi = report["difference"]["tau"]["interval_95"]
    assert lo < 0.03 < hi and lo > 0
    for group in report["groups"].values():
        lo, hi = group["spread"]["tau"]["interval_95"]
        assert lo < 0.15 < hi
        shrinkage = [s["tau"]["shrinkage"] for s in group["subjects"].values()]
        assert 0 < min(shrinkage) and max(shrinkage) < 1
    assert report["difference_of"] == "patients - controls"


def test_sway_quantities_of_a_sine():
    """A 0.25 Hz sine of amplitude A: rms A / sqrt 2 and mean velocity 4 A f in every segment, so
    their standard errors vanish."""
    from stance_jax.io.trace import Trace

    t = np.arange(0, 80, 0.01)
    amplitude = math.radians(0.4)
    values, errors = sway_values(Trace(t, amplitude * np.sin(2 * math.pi * 0.25 * t), "sine"))
    assert values["sway_rms_deg"] == pytest.approx(0.4 / math.sqrt(2), rel=1e-3)
    assert values["sway_mean_velocity_deg_s"] == pytest.approx(4 * 0.4 * 0.25, rel=1e-3)
    assert max(errors.values()) < 1e-3 * min(values.values())


def test_sway_standard_errors_are_the_scatter_of_white_noise_segments():
    """White noise of SD s: each 20 s segment's rms scatters by about s / sqrt(2 n); the standard
    error of the mean of four is half that (within the scatter of 400 replicates' estimates)."""
    from stance_jax.io.trace import Trace

    rng = np.random.default_rng(0)
    n = 2000
    estimates = [
        sway_values(Trace(np.arange(4 * n) * 0.01, rng.normal(size=4 * n), "noise"))[1][
            "sway_rms_deg"
        ]
        for _ in range(400)
    ]
    expected = math.degrees(1.0) / math.sqrt(2 * n) / 2
    assert np.mean(estimates) == pytest.approx(expected, rel=0.1)


def test_leg_quantities_are_named_after_the_plates_and_the_first_leg():
    legs = {
        "paretic": {"weight_share": 0.4, "weight_share_std_error": 0.01, "torque_share": 0.3},
        "non-paretic": {"weight_share": 0.6, "weight_share_std_error": 0.01, "torque_share": 0.7},
        "per_leg_stiffness": {"identifiable": False},
    }
    values, errors = leg_values(legs)
    assert values["first_leg_weight_share"] == values["paretic_weight_share"] == 0.4
    assert values["non-paretic_torque_share"] == 0.7 and errors["paretic_torque_share"] == 0.0
    assert not any(k.startswith("per_leg") for k in values)
