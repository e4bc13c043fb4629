"""Stimulus signals and kinds (stance_jax.stimulus), checked against first principles: the
m-sequence's period, balance and autocorrelation from GF(3) arithmetic, spectra against an
independent FFT of a finely sampled period, rms by quadrature, rates against jax.grad and finite
differences."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stance_jax
from stance_jax.model.inputs import AbstractInput
from stance_jax.stimulus import (
    KINDS,
    PRTS,
    ExternalTorque,
    Multisine,
    RecordedSignal,
    SurfaceTilt,
    VisualTilt,
    from_record,
    schroeder_phases,
    ternary_m_sequence,
)
from stance_jax.stimulus.sequences import PRIMITIVE_TRINOMIALS

STAGES = sorted(PRIMITIVE_TRINOMIALS)


def _fine_fft(signal, period, samples):
    """Amplitudes ``2 DFT / M`` of ``samples`` midpoint samples of one period (the half-sample
    shift taken out), bin m at m / period."""
    t = (np.arange(samples) + 0.5) * period / samples
    x = np.asarray(signal(t))
    return 2 * np.fft.fft(x) / samples * np.exp(-1j * np.pi * np.arange(samples) / samples)


# --- the ternary m-sequence -------------------------------------------------------------------


@pytest.mark.parametrize("n", STAGES)
def test_the_register_visits_every_nonzero_state_so_its_polynomial_is_primitive(n):
    a = ternary_m_sequence(n) % 3  # back to GF(3): -1 -> 2
    period = 3**n - 1
    assert a.shape == (period,)
    cyclic = np.concatenate([a, a[:n]])
    windows = {tuple(cyclic[k : k + n]) for k in range(period)}
    # N distinct windows, none all-zero: the register's states are all 3^n - 1 non-zero states,
    # so the period is exactly 3^n - 1 and x^n + c x^j + b is primitive.
    assert len(windows) == period and (0,) * n not in windows
    j, c, b = PRIMITIVE_TRINOMIALS[n]
    assert np.all((cyclic[n:] + c * cyclic[j : j + period] + b * cyclic[:period]) % 3 == 0)


def test_five_stages_use_x5_2x_1_and_give_peterkas_cycle():
    assert PRIMITIVE_TRINOMIALS[5] == (1, 2, 1)
    signal = PRTS(0.01)
    assert signal.parameters()["polynomial"] == "x^5 + 2x + 1"
    assert len(signal.states()) == 242 and signal.period_s == pytest.approx(60.5)


@pytest.mark.parametrize("n", STAGES)
def test_each_nonzero_value_occurs_3_to_the_n_minus_1_times(n):
    u = ternary_m_sequence(n)
    assert np.sum(u == 1) == np.sum(u == -1) == 3 ** (n - 1)
    assert np.sum(u == 0) == 3 ** (n - 1) - 1


@pytest.mark.parametrize("n", [3, 5, 7])
def test_the_autocorrelation_is_a_spike_at_zero_and_its_negative_at_half_a_period(n):
    u = ternary_m_sequence(n).astype(float)
    period = len(u)
    r = np.array([u @ np.roll(u, lag) for lag in range(period)])
    expected = np.zeros(period)
    expected[0], expected[period // 2] = 2 * 3 ** (n - 1), -2 * 3 ** (n - 1)
    np.testing.assert_array_equal(r, expected)


# --- PRTS ------------------------------------------------------------------------------------


@pytest.mark.parametrize("velocity", [True, False])
def test_a_prts_has_power_only_at_odd_harmonics(velocity):
    signal = PRTS(1.0, velocity=velocity)
    n = len(signal.states())
    x = _fine_fft(signal, signal.period_s, 32 * n)
    odd = np.abs(x[1 : 4 * n : 2])
    even = np.abs(x[2 : 4 * n : 2])
    assert np.max(even) < 1e-12 * np.max(odd)
    assert np.min(odd[: n // 2]) > 1e-6 * np.max(odd)  # every odd line below 1/state_s is excited
    f, _ = signal.spectrum()
    np.testing.assert_allclose(f * signal.period_s, np.arange(1, n, 2))


@pytest.mark.parametrize("velocity, rtol", [(True, 1e-6), (False, 2e-4)])
def test_the_prts_spectrum_equals_an_fft_of_a_finely_sampled_cycle(velocity, rtol):
    signal = PRTS(0.04, state_s=0.2, velocity=velocity)
    n = len(signal.states())
    f, amplitudes = signal.spectrum()
    x = _fine_fft(signal, signal.period_s, 64 * n)
    harmonics = np.rint(f * signal.period_s).astype(int)
    np.testing.assert_allclose(x[harmonics], amplitudes, atol=rtol * np.max(np.abs(amplitudes)))


def test_the_ternary_lines_are_flat_before_the_sinc_envelope():
    signal = PRTS(1.0, velocity=False)
    f, amplitudes = signal.spectrum()
    m = f * signal.period_s
    flat = np.abs(amplitudes) / np.sinc(m / len(signal.states()))
    # |DFT_m| = 2 * 3^((n-1)/2) at every odd m (from the autocorrelation), times (1/2) 2 / N
    np.testing.assert_allclose(flat, 2 * 3**2 / 242, rtol=1e-12)


def test_the_velocity_prts_returns_to_zero_after_every_cycle():
    signal = PRTS(0.05)
    nodes = np.arange(243) * signal.state_s
    first = np.asarray(signal(nodes))
    second = np.asarray(signal(nodes + signal.period_s))
    assert first[0] == 0 and abs(first[-1]) < 1e-15
    np.testing.assert_allclose(second, first, atol=1e-15)
    assert np.sum(signal.states()) == 0
    assert np.ptp(first) == pytest.approx(0.05, rel=1e-12)


def test_the_velocity_prts_integrates_its_states():
    signal = PRTS(0.03, state_s=0.25)
    k = np.arange(242)
    early, late = (k + 0.2) * signal.state_s, (k + 0.8) * signal.state_s
    slopes = (np.asarray(signal(late)) - np.asarray(signal(early))) / (0.6 * signal.state_s)
    step = signal.peak_to_peak / (np.ptp(np.cumsum(signal.states())) * signal.state_s)
    np.testing.assert_allclose(slopes, step * signal.states(), atol=1e-12)


def test_the_position_prts_takes_the_states_scaled_to_its_peak_to_peak():
    signal = PRTS(0.02, velocity=False)
    t = (np.arange(242) + 0.5) * signal.state_s
    np.testing.assert_allclose(np.asarray(signal(t)), 0.01 * signal.states())
    assert np.all(np.asarray(signal.rate(t)) == 0)


@pytest.mark.parametrize("velocity", [True, False])
def test_the_prts_rate_is_the_derivative_and_its_acceleration_zero(velocity):
    signal = PRTS(0.04, velocity=velocity)
    t = (np.arange(0, 242, 7) + 0.37) * signal.state_s  # inside states
    grad = jax.vmap(jax.grad(signal))(jnp.asarray(t))
    h = 1e-6
    fd = (np.asarray(signal(t + h)) - np.asarray(signal(t - h))) / (2 * h)
    np.testing.assert_allclose(np.asarray(signal.rate(t)), grad, atol=1e-12)
    np.testing.assert_allclose(np.asarray(signal.rate(t)), fd, atol=1e-8)
    assert np.all(np.asarray(signal.acceleration(t)) == 0)


def test_prts_amplitudes_vmap_and_differentiate():
    t = jnp.array([1.3, 17.9, 44.1])
    unit = PRTS(1.0)(t)
    batch = jax.jit(jax.vmap(lambda a: PRTS(a)(t)))(jnp.array([0.01, 0.02]))
    np.testing.assert_allclose(batch, jnp.outer(jnp.array([0.01, 0.02]), unit), rtol=1e-14)
    np.testing.assert_allclose(jax.grad(lambda a: PRTS(a)(t[1]))(0.03), unit[1], rtol=1e-14)


@pytest.mark.parametrize("velocity", [True, False])
def test_the_prts_rms_and_crest_factor_equal_quadrature(velocity):
    signal = PRTS(0.04, velocity=velocity)
    t = (np.arange(242 * 400) + 0.5) * signal.period_s / (242 * 400)
    x = np.asarray(signal(t))
    rms = np.sqrt(np.mean(x**2))
    assert signal.rms() == pytest.approx(rms, rel=1e-5)
    assert signal.crest_factor() == pytest.approx(np.max(np.abs(x)) / rms, rel=1e-4)


# --- multisines ------------------------------------------------------------------------------


@pytest.mark.parametrize("lines", ["odd", "all"])
@pytest.mark.parametrize("slope", [0.0, 1.0, 2.0])
def test_a_designed_multisine_has_its_lines_amplitudes_and_rms(lines, slope):
    signal = Multisine.design(40.0, 0.1, 1.5, lines=lines, slope=slope, rms=0.02)
    m = np.asarray(signal.harmonics)
    expected = np.arange(4, 61) if lines == "all" else np.arange(5, 61, 2)
    np.testing.assert_array_equal(m, expected)  # 0.1 Hz = harmonic 4, 1.5 Hz = harmonic 60
    f, amplitudes = signal.spectrum()
    ratio = np.abs(amplitudes) / f**slope
    np.testing.assert_allclose(ratio, ratio[0], rtol=1e-12)
    x = _fine_fft(signal, signal.period_s, 4096)
    np.testing.assert_allclose(x[m], amplitudes, atol=1e-12)
    assert np.max(np.abs(np.delete(x[:2048], m))) < 1e-12
    t = np.arange(4096) * signal.period_s / 4096  # exact quadrature for a trigonometric polynomial
    assert np.sqrt(np.mean(np.asarray(signal(t)) ** 2)) == pytest.approx(0.02, rel=1e-12)
    assert signal.rms() == pytest.approx(0.02, rel=1e-12)


def test_schroeder_phases_of_a_flat_spectrum_follow_the_closed_form():
    k = np.arange(30)
    np.testing.assert_allclose(schroeder_phases(np.ones(30)), -np.pi * k * (k + 1) / 30)


def test_schroeder_phases_give_a_low_crest_factor_and_random_phases_a_high_one():
    # A flat 30-line multisine, harmonics 1-30: 1.72 with Schroeder's phases; random phases
    # ranged 2.03-4.09 (median 2.86) over 200 seeds.
    schroeder = Multisine.design(30.0, 1 / 30, 1.0, lines="all").crest_factor()
    random = [
        Multisine.design(30.0, 1 / 30, 1.0, lines="all", phases="random", seed=s).crest_factor()
        for s in range(30)
    ]
    assert np.sqrt(2) < schroeder < 1.8
    assert schroeder < min(random) and np.median(random) > 2.4


def test_the_crest_factor_is_the_peak_over_the_rms():
    signal = Multisine(10.0, [3], [0.5], [0.3])
    assert signal.crest_factor() == pytest.approx(np.sqrt(2), rel=1e-6)


def test_the_multisine_rate_and_acceleration_are_its_derivatives():
    signal = Multisine.design(20.0, 0.1, 2.0, slope=1.0, phases="random", seed=3)
    t = jnp.linspace(0.0, 20.0, 37)
    np.testing.assert_allclose(signal.rate(t), jax.vmap(jax.grad(signal))(t), rtol=1e-12, atol=0)
    np.testing.assert_allclose(
        signal.acceleration(t), jax.vmap(jax.grad(signal.rate))(t), rtol=1e-12, atol=1e-14
    )
    h = 1e-5
    fd = (signal(t + h) - 2 * signal(t) + signal(t - h)) / h**2
    np.testing.assert_allclose(signal.acceleration(t), fd, rtol=1e-4, atol=1e-6)


def test_multisines_jit_and_vmap_over_a_batch_of_amplitudes():
    base = Multisine.design(20.0, 0.1, 1.0)
    batch = jnp.outer(jnp.array([0.5, 1.0, 2.0]), base.amplitudes)
    t = jnp.linspace(0.0, 20.0, 11)

    def evaluate(amplitudes):
        return Multisine(base.period_s, base.harmonics, amplitudes, base.phases)(t)

    out = jax.jit(jax.vmap(evaluate))(batch)
    np.testing.assert_allclose(out, jnp.array([0.5, 1.0, 2.0])[:, None] * base(t), rtol=1e-12)
    signals = jax.vmap(lambda a: Multisine(base.period_s, base.harmonics, a, base.phases))(batch)
    np.testing.assert_allclose(jax.jit(jax.vmap(lambda s: s(t)))(signals), out, rtol=1e-12)
    # and the gradient of a stimulus' value in its amplitudes is its cosines
    grad = jax.grad(lambda a: evaluate(a)[3])(base.amplitudes)
    omega = 2 * np.pi * np.asarray(base.harmonics) / base.period_s
    np.testing.assert_allclose(grad, np.cos(omega * t[3] + base.phases), rtol=1e-12, atol=1e-15)


# --- recorded signals ------------------------------------------------------------------------


def test_a_recorded_signal_interpolates_holds_and_takes_segment_slopes():
    signal = RecordedSignal([0.0, 1.0, 3.0], [0.0, 2.0, 1.0])
    t = jnp.array([-1.0, 0.5, 1.0, 2.0, 3.0, 4.0])
    np.testing.assert_allclose(signal(t), [0.0, 1.0, 2.0, 1.5, 1.0, 1.0])
    np.testing.assert_allclose(signal.rate(t), [0.0, 2.0, -0.5, -0.5, 0.0, 0.0])
    inside = jnp.array([0.5, 2.0])
    np.testing.assert_allclose(signal.rate(inside), jax.vmap(jax.grad(signal))(inside))
    assert np.all(np.asarray(signal.acceleration(t)) == 0)
    assert signal.period_s is None


def test_a_recorded_period_of_a_multisine_has_the_multisines_spectrum():
    source = Multisine.design(10.0, 0.3, 3.0, slope=1.0, phases="random", seed=1)
    t = np.arange(500) * 10.0 / 500  # one period, 50 Hz
    recorded = RecordedSignal(t, np.asarray(source(t)))
    f, amplitudes = recorded.spectrum()
    np.testing.assert_allclose(f, source.frequencies(), rtol=1e-12)
    np.testing.assert_allclose(amplitudes, source.spectrum()[1], atol=1e-12)


def test_the_recorded_rms_is_that_of_the_interpolant():
    rng = np.random.default_rng(0)
    times = np.cumsum(rng.uniform(0.01, 0.05, 200))
    signal = RecordedSignal(times, rng.normal(size=200))
    fine = np.linspace(times[0], times[-1], 400001)
    x2 = np.asarray(signal(fine)) ** 2
    rms = np.sqrt(np.sum((x2[1:] + x2[:-1]) / 2 * np.diff(fine)) / (times[-1] - times[0]))
    assert signal.rms() == pytest.approx(rms, rel=1e-6)


# --- the three kinds -------------------------------------------------------------------------


@pytest.mark.parametrize("kind", [ExternalTorque, SurfaceTilt, VisualTilt])
def test_each_kind_puts_its_signal_in_its_own_channel(kind):
    signal = Multisine.design(20.0, 0.1, 1.0, rms=0.01)
    stimulus = kind(signal)
    assert isinstance(stimulus, AbstractInput)
    t = 3.7
    s = jax.jit(lambda stim, t: stim.surroundings(t))(stimulus, t)
    value, rate, acceleration = signal(t), signal.rate(t), signal.acceleration(t)
    expected = {
        "torque": value if kind is ExternalTorque else 0.0,
        "surface": value if kind is SurfaceTilt else 0.0,
        "surface_rate": rate if kind is SurfaceTilt else 0.0,
        "surface_acceleration": acceleration if kind is SurfaceTilt else 0.0,
        "visual": value if kind is VisualTilt else 0.0,
        "visual_rate": rate if kind is VisualTilt else 0.0,
    }
    for field, want in expected.items():
        assert float(getattr(s, field)) == pytest.approx(float(want), abs=1e-15), field
    assert float(stimulus(t)) == pytest.approx(float(expected["torque"]), abs=1e-15)


def test_a_stimulus_describes_itself_as_json():
    stimulus = SurfaceTilt(PRTS(np.deg2rad(2.0)))
    described = json.loads(json.dumps(stimulus.describe()))
    assert described["kind"] == "surface" and described["unit"] == "rad"
    signal = described["signal"]
    assert signal["type"] == "PRTS" and signal["period_s"] == pytest.approx(60.5)
    assert signal["rms"] == pytest.approx(stimulus.signal.rms())
    assert signal["crest_factor"] == pytest.approx(stimulus.signal.crest_factor())
    assert signal["parameters"]["peak_to_peak"] == pytest.approx(np.deg2rad(2.0))


def test_from_record_builds_each_kind_and_names_the_known_ones():
    for name, kind in KINDS.items():
        stimulus = from_record(name, np.array([0.0, 1.0]), np.array([0.0, 0.1]))
        assert type(stimulus) is kind and stimulus.name == name
        assert float(stimulus.signal(0.5)) == pytest.approx(0.05)
    assert {k.unit for k in KINDS.values()} == {"N m", "rad"} and KINDS["torque"].unit == "N m"
    with pytest.raises(ValueError, match=r"'push'.*\['surface', 'torque', 'visual'\]"):
        from_record("push", np.array([0.0, 1.0]), np.array([0.0, 0.1]))


def test_the_stimuli_are_exported_at_the_top_level():
    assert stance_jax.PRTS is PRTS and stance_jax.SurfaceTilt is SurfaceTilt
    assert stance_jax.stimulus.from_record is from_record


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: PRTS(0.0), "peak_to_peak = 0.0"),
        (lambda: PRTS(float("nan")), "peak_to_peak = nan"),
        (lambda: PRTS(0.1, state_s=-0.25), "state_s = -0.25 s"),
        (lambda: PRTS(0.1, stages=1), r"stages = 1; expected an integer in \[2,"),
        (lambda: Multisine(0.0, [1], [1.0], [0.0]), "period_s = 0.0 s"),
        (lambda: Multisine(10.0, [2, 1], [1.0, 1.0], [0.0, 0.0]), "strictly increasing"),
        (lambda: Multisine(10.0, [1.5], [1.0], [0.0]), r"harmonics = \(1.5,\).*integers"),
        (lambda: Multisine(10.0, [1, 2], [1.0], [0.0, 0.0]), r"amplitudes has shape \(1,\)"),
        (lambda: Multisine(10.0, [1], [-1.0], [0.0]), "amplitudes non-negative"),
        (lambda: Multisine.design(10.0, 2.0, 1.0), "f_min = 2.0 Hz, f_max = 1.0 Hz"),
        (lambda: Multisine.design(10.0, 0.11, 0.19), "no odd harmonic"),
        (lambda: Multisine.design(10.0, 0.1, 1.0, phases="random"), "needs a seed"),
        (lambda: Multisine.design(10.0, 0.1, 1.0, rms=0.0), "rms = 0.0"),
        (lambda: RecordedSignal([0.0, 0.0], [1.0, 2.0]), r"times\[0:2\].*strictly increasing"),
        (lambda: RecordedSignal([0.0, 1.0], [1.0, np.inf]), "must be finite"),
        (lambda: RecordedSignal([0.0, 1.0, 2.0], [1.0, 2.0]), "same length"),
    ],
)
def test_bad_values_raise_naming_the_value_and_the_expectation(make, match):
    with pytest.raises(ValueError, match=match):
        make()
