"""stance_jax.analysis.frf against an independently simulated closed loop of known response.

The loop: an inverted pendulum J theta'' = m g h theta + u + w under delayed PD control of the
body-to-surface angle, u = (K_p (r - theta) + K_d (r' - theta')) e^{-s tau} (a surface tilt r,
the controller's input, as in Peterka 2002), the delay a (6, 6) Pade approximant, w white torque
noise that the recorded torque u does not contain.  Sway per tilt is then PC / (1 + PC), torque
per tilt C / (1 + PC), with P = 1 / (J s^2 - m g h), C = (K_p + K_d s) Pade(s): closed forms
evaluated here from polynomials, never from the project's model.  ``scipy.signal.lsim``
integrates the hand-built state space exactly for inputs linear between its samples.
"""

import control
import numpy as np
import pytest
import scipy.signal

from stance_jax.analysis.frf import frf_estimate, model_frf, model_frf_band

J, MGH, KP, KD, TAU = 66.0, 640.0, 900.0, 250.0, 0.15
PERIOD, FS = 20.0, 100.0
LINES = np.arange(1, 61)  # harmonics 0.05 .. 3 Hz
AMPLITUDE = np.radians(0.1)  # per line; Schroeder phases keep the crest factor low
PHASES = -np.pi * LINES * (LINES - 1) / LINES.size
PADE_NUM, PADE_DEN = control.pade(TAU, 6)
FREQS = LINES / PERIOD


def _s(f):
    return 2j * np.pi * np.asarray(f)


def plant(f):
    return 1.0 / (J * _s(f) ** 2 - MGH)


def controller(f):
    s = _s(f)
    return (KP + KD * s) * np.polyval(PADE_NUM, s) / np.polyval(PADE_DEN, s)


def sway_per_tilt(f):
    loop = plant(f) * controller(f)
    return loop / (1 + loop)


def torque_per_tilt(f):
    return controller(f) / (1 + plant(f) * controller(f))


def sway_per_noise(f):
    return plant(f) / (1 + plant(f) * controller(f))


def closed_loop():
    """States [theta, theta', delay]; inputs [r, r', w]; outputs [theta, u]."""
    Ad, Bd, Cd, Dd = scipy.signal.tf2ss(PADE_NUM, PADE_DEN)
    q = Ad.shape[0]
    gains = np.array([-KP, -KD])  # v = K_p (r - theta) + K_d (r' - theta')
    A = np.zeros((2 + q, 2 + q))
    B = np.zeros((2 + q, 3))
    A[0, 1] = 1.0
    A[2:, :2] = np.outer(Bd[:, 0], gains)
    A[2:, 2:] = Ad
    B[2:, :2] = -np.outer(Bd[:, 0], gains)
    u_state = np.concatenate([Dd[0, 0] * gains, Cd[0]])
    u_input = np.array([-Dd[0, 0] * gains[0], -Dd[0, 0] * gains[1], 0.0])
    A[1] = u_state / J
    A[1, 0] += MGH / J
    B[1] = u_input / J
    B[1, 2] += 1.0 / J
    C = np.stack([np.eye(2 + q)[0], u_state])
    D = np.stack([np.zeros(3), u_input])
    return A, B, C, D


def simulate(cycles, fs_sim, *, tilt=1.0, noise_sd=0.0, seed=0):
    """(time, tilt, sway, torque) at FS from zero initial state; noise_sd per fs_sim sample."""
    t = np.arange(round(cycles * PERIOD * fs_sim)) / fs_sim
    w = 2 * np.pi * FREQS
    arg = np.outer(t, w) + PHASES
    r = tilt * AMPLITUDE * np.sin(arg).sum(1)
    r_dot = tilt * AMPLITUDE * (w * np.cos(arg)).sum(1)
    noise = noise_sd * np.random.default_rng(seed).standard_normal(t.size)
    _, out, _ = scipy.signal.lsim(closed_loop(), np.stack([r, r_dot, noise], 1), t)
    step = round(fs_sim / FS)
    return t[::step], r[::step], out[::step, 0], out[::step, 1]


@pytest.fixture(scope="module")
def exact():
    """Eight noise-free cycles integrated at 1 kHz."""
    return simulate(8, 1000.0)


@pytest.fixture(scope="module")
def long_run():
    """Forty cycles at 200 Hz, tilt and unit torque noise apart (the loop is linear)."""
    t, r, y, u = simulate(40, 200.0)
    _, _, y_w, u_w = simulate(40, 200.0, tilt=0.0, noise_sd=1.0, seed=7)
    return r, y, u, y_w, u_w


def noisy(long_run, noise_sd, cycles=40):
    r, y, u, y_w, u_w = long_run
    m = int(cycles * PERIOD * FS)
    return r[:m], (y + noise_sd * y_w)[:m], (u + noise_sd * u_w)[:m]


def noise_dft_power(noise_sd, fs_sim, f):
    """E|Y_k|^2 of one cycle's DFT of the noise sway: N fs S(f), S = sd^2 / fs_sim |T_w|^2."""
    return PERIOD * FS * FS * noise_sd**2 / fs_sim * np.abs(sway_per_noise(f)) ** 2


# ---------------------------------------------------------------------------- model_frf


def test_model_frf_matches_python_control():
    rng = np.random.default_rng(3)
    A = rng.standard_normal((5, 5)) - 3 * np.eye(5)
    B, C, D = rng.standard_normal((5, 2)), rng.standard_normal((3, 5)), rng.standard_normal((3, 2))
    f = np.geomspace(0.01, 30.0, 40)
    ours = np.asarray(model_frf(A, B, C, D, frequencies_hz=f))
    oracle = control.ss(A, B, C, D).frequency_response(2 * np.pi * f).complex
    np.testing.assert_allclose(ours, np.moveaxis(oracle, -1, 0), rtol=1e-10, atol=0)
    no_d = np.asarray(model_frf(A, B, C, frequencies_hz=f))
    np.testing.assert_allclose(no_d, ours - D, rtol=1e-10, atol=1e-12)


def test_simulated_loop_is_the_closed_form_and_python_control():
    """The hand-built state space that lsim integrates has the oracle's response."""
    G = np.asarray(model_frf(*closed_loop(), frequencies_hz=FREQS))
    sway = G[:, 0, 0] + _s(FREQS) * G[:, 0, 1]  # r' = s r
    torque = G[:, 1, 0] + _s(FREQS) * G[:, 1, 1]
    np.testing.assert_allclose(sway, sway_per_tilt(FREQS), rtol=1e-10)
    np.testing.assert_allclose(torque, torque_per_tilt(FREQS), rtol=1e-10)
    np.testing.assert_allclose(G[:, 0, 2], sway_per_noise(FREQS), rtol=1e-10)
    P = control.tf(1, [J, 0, -MGH])
    Cs = control.tf([KD, KP], 1) * control.tf(PADE_NUM, PADE_DEN)
    oracle = control.feedback(P * Cs, 1).frequency_response(2 * np.pi * FREQS).complex
    np.testing.assert_allclose(sway, oracle, rtol=1e-10)


def test_model_frf_band_first_order_analytic():
    """G = k / (s + a): d ln|G| = dk/k - a da/(a^2 + w^2), d arg G = w da/(a^2 + w^2)."""
    k, a, sk, sa = 2.0, 3.0, 0.1, 0.4
    f = np.array([0.1, 0.5, 2.0])
    w = 2 * np.pi * f

    def make(p):
        return p["a"] * -np.ones((1, 1)), p["k"] * np.ones((1, 1)), np.ones((1, 1)), None

    band = model_frf_band(make, {"a": a, "k": k}, np.diag([sa**2, sk**2]), f, 0.95)
    sd_ln = np.sqrt((sk / k) ** 2 + (a * sa / (a**2 + w**2)) ** 2)
    sd_arg = w * sa / (a**2 + w**2)
    gain = k / np.sqrt(a**2 + w**2)
    np.testing.assert_allclose(band.gain, gain, rtol=1e-12)
    np.testing.assert_allclose(band.gain_high, gain * np.exp(1.959963984540054 * sd_ln), rtol=1e-10)
    np.testing.assert_allclose(band.gain_low, gain * np.exp(-1.959963984540054 * sd_ln), rtol=1e-10)
    np.testing.assert_allclose(
        band.phase_high_deg - band.phase_deg, np.degrees(1.959963984540054 * sd_arg), rtol=1e-10
    )
    np.testing.assert_allclose(band.phase_deg, -np.degrees(np.arctan(w / a)), rtol=1e-12)
    with pytest.raises(ValueError, match="covariance"):
        model_frf_band(make, {"a": a, "k": k}, np.eye(3), f)


# ---------------------------------------------------------------------------- estimator


def test_noise_free_loop_recovered_with_unit_coherence(exact):
    t, r, y, u = exact
    est = frf_estimate(FS, r, y, period_s=PERIOD, torque=u, skip_cycles=1)
    np.testing.assert_allclose(est.frequency_hz, FREQS)  # the excited harmonics, by default
    assert est.n_cycles == 7
    assert est.coherence.min() >= 0.999 and est.torque_coherence.min() >= 0.999
    # lsim's linear interpolation of the 1 kHz tilt costs (pi f / 1 kHz)^2 / 3 < 3e-5 at 3 Hz
    np.testing.assert_allclose(est.response, sway_per_tilt(FREQS), rtol=1e-4)
    np.testing.assert_allclose(est.torque.response, torque_per_tilt(FREQS), rtol=1e-4)
    np.testing.assert_allclose(est.plant.response, plant(FREQS), rtol=1e-4)
    np.testing.assert_allclose(est.plant_direct.response, plant(FREQS), rtol=1e-4)
    timed = frf_estimate(t, r, y, period_s=PERIOD, skip_cycles=1)
    np.testing.assert_allclose(timed.response, est.response, rtol=1e-12)
    assert timed.torque is None and timed.plant is None


def test_bands_cover_the_truth_at_the_stated_rate(long_run):
    """Eight cycles (seven used): 95 % discs hold the truth at >= 90 % of the 60 lines, and
    half-radius discs (F-quantile / 4: about 59 % for F(2, 12)) at clearly fewer."""
    r, y, u = noisy(long_run, 60.0, cycles=8)
    est = frf_estimate(FS, r, y, period_s=PERIOD, torque=u, skip_cycles=1)
    assert 0.3 < np.median(est.coherence) < 0.95
    for ratio, truth in (
        (est.sway, sway_per_tilt(FREQS)),
        (est.torque, torque_per_tilt(FREQS)),
        (est.plant, plant(FREQS)),
    ):
        miss = np.abs(ratio.response - truth)
        assert np.mean(miss <= ratio.radius) >= 0.9
        assert np.mean(miss <= ratio.radius / 2) <= 0.85
        inside = (ratio.gain_low <= np.abs(truth)) & (np.abs(truth) <= ratio.gain_high)
        assert np.mean(inside) >= 0.9
        phase = np.degrees(np.angle(truth / ratio.response))
        assert np.mean(np.abs(phase) <= ratio.phase_high_deg - ratio.phase_deg) >= 0.9


def test_coherence_drops_with_noise_as_predicted(long_run):
    """gamma^2 = SNR / (1 + SNR) per line, plus the (1 - gamma^2)^2 / n bias of its estimate
    (Bendat & Piersol ch. 9), below 1 Hz where leakage of the noise sway is small."""
    low = FREQS <= 1.0
    signal = np.abs(sway_per_tilt(FREQS) * PERIOD * FS * AMPLITUDE / 2) ** 2
    means = []
    for sd in (20.0, 60.0, 120.0):
        r, y, _ = noisy(long_run, sd)
        est = frf_estimate(FS, r, y, period_s=PERIOD, skip_cycles=1)
        gamma2 = signal / (signal + noise_dft_power(sd, 200.0, FREQS))
        expected = gamma2 + (1 - gamma2) ** 2 / est.n_cycles
        assert abs(np.mean(est.coherence[low] - expected[low])) < 0.03
        means.append(np.mean(est.coherence[low]))
    assert means[0] > means[1] > means[2] and means[2] < 0.5


def test_direct_plant_estimate_is_biased_in_the_loop_and_joint_is_not(long_run):
    """Torque noise that dominates the torque (74 % of its power at 0.05 Hz) pulls S_uy / S_uu
    toward -1 / C (at 0.05 Hz P = -1.55e-3 and -1/C = -1.11e-3 rad/(N m)): it matches the
    noise-weighted mix of P and -1/C, off P by more than twice its band at every line up to
    0.5 Hz; S_ry / S_ru holds P within its band at >= 90 % of the lines."""
    r, y, u = noisy(long_run, 60.0)
    est = frf_estimate(FS, r, y, period_s=PERIOD, torque=u, skip_cycles=1)
    truth, toward = plant(FREQS), -1 / controller(FREQS)
    low = FREQS <= 0.5
    direct, joint = est.plant_direct, est.plant
    assert np.all(np.abs(direct.response - truth)[low] > 2 * direct.radius[low])
    assert np.mean(np.abs(joint.response - truth) <= joint.radius) >= 0.9
    assert np.median((np.abs(joint.response - truth) / joint.radius)[low]) < 1
    assert np.all(np.abs(direct.response / truth - 1)[low] > 0.1)
    # the weights of P and -1/C: the tilt-driven and noise-driven torque powers per line
    tilt_power = np.abs(torque_per_tilt(FREQS) * PERIOD * FS * AMPLITUDE / 2) ** 2
    noise_power = np.abs(controller(FREQS)) ** 2 * noise_dft_power(60.0, 200.0, FREQS)
    mix = (tilt_power * truth + noise_power * toward) / (tilt_power + noise_power)
    assert np.all(np.abs(direct.response / mix - 1)[low] < 0.06)
    dominated = noise_power / (tilt_power + noise_power) > 0.7
    assert np.all(dominated[:3])
    assert np.all((np.abs(direct.response - toward) / np.abs(truth - toward))[dominated] < 0.4)


def test_gain_and_unwrapped_phase_of_a_pure_delay():
    """y(t) = 2 r(t - d): gain 2, phase -360 f d deg (negative: sway lags), unwrapped."""
    d, lines = 0.5, np.arange(1, 60, 2)  # 18 deg apart: unwrapping needs steps under 180
    t = np.arange(round(3 * PERIOD * FS)) / FS
    r = np.cos(np.outer(t, 2 * np.pi * lines / PERIOD) + lines).sum(1)
    y = 2 * np.cos(np.outer(t - d, 2 * np.pi * lines / PERIOD) + lines).sum(1)
    est = frf_estimate(FS, r, y, period_s=PERIOD)
    np.testing.assert_allclose(est.frequency_hz, lines / PERIOD)
    np.testing.assert_allclose(est.gain, 2.0, rtol=1e-10)
    np.testing.assert_allclose(est.phase_deg, -360 * lines / PERIOD * d, atol=1e-8)
    assert np.all(est.gain_high - est.gain_low < 1e-8)
    sub = frf_estimate(FS, r, y, period_s=PERIOD, frequencies_hz=np.array([0.55, 0.05]))
    np.testing.assert_allclose(sub.frequency_hz, [0.55, 0.05])
    np.testing.assert_allclose(sub.response, est.response[[5, 0]], rtol=1e-12)


def _signals():
    t = np.arange(round(3 * PERIOD * FS)) / FS
    r = np.sin(2 * np.pi * 0.25 * t)
    return t, r, 0.5 * r, 3 * r


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (dict(sway=np.zeros(10)), "sway has 10 samples"),
        (dict(torque=np.zeros(10)), "torque has 10 samples"),
        (dict(torque=np.full(6000, np.nan)), "torque has non-finite"),
        (dict(stimulus=np.full(6000, np.inf)), "stimulus has non-finite"),
        (dict(period_s=40.0), "period_s = 40.0 .* 1 whole cycles"),
        (dict(skip_cycles=2), "skip_cycles = 2 leaves 1 whole cycles"),
        (dict(period_s=20.005), "period_s = 20.005 is 2000.5 sample intervals"),
        (dict(frequencies_hz=np.array([0.25, 0.3])), "no power at frequencies_hz = \\[0.3\\]"),
        (dict(frequencies_hz=np.array([0.26])), "frequencies_hz = .* harmonics"),
        (dict(frequencies_hz=np.array([60.0])), "frequencies_hz = .* between"),
        (dict(stimulus=np.zeros(6000)), "stimulus has no power at any harmonic"),
        (dict(rate=-1.0), "time_or_rate = -1.0"),
        (dict(rate=np.arange(6000) / FS + 0.003 * (np.arange(6000) > 99)), "time_or_rate .* unif"),
        (dict(confidence=1.0), "confidence = 1.0"),
        (dict(skip_cycles=-1), "skip_cycles = -1"),
    ],
)
def test_bad_input_refused_naming_the_argument(change, match):
    t, r, y, u = _signals()
    args = dict(rate=FS, stimulus=r, sway=y, torque=u, period_s=PERIOD)
    args.update(change)
    rate, stimulus, sway = args.pop("rate"), args.pop("stimulus"), args.pop("sway")
    with pytest.raises(ValueError, match=match):
        frf_estimate(rate, stimulus, sway, **args)
