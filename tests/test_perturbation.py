"""The chapter 7 perturbation and the band-limited noise torque; Figures 7.1-7.4 from
alpha(0) = 0.0002 rad."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stance_jax.model.perturbation import band_limited_noise, thesis_perturbation
from sweep_cases import CHAPTER7, conditions_sweep


def test_thesis_perturbation_is_the_thesis_sine_with_a_phase_redrawn_every_period():
    v = thesis_perturbation(jax.random.PRNGKey(3), 3000.0)
    period = 1 / 0.3
    assert v.phases.shape == (900,)
    w = np.asarray(v.phases)
    # w ~ N(0, 0.5): sample variance within 4 standard errors (0.5 sqrt(2/n)) of 0.5, mean near 0
    assert abs(w.var() - 0.5) < 4 * 0.5 * np.sqrt(2 / w.size)
    assert abs(w.mean()) < 4 * np.sqrt(0.5 / w.size)
    t = np.linspace(0.0, 40.0, 4001)
    k = np.floor(t / period).astype(int)
    expected = 0.01 * np.sin(2 * np.pi * 0.3 * t + w[k])
    np.testing.assert_allclose(
        np.asarray(jax.vmap(v)(jnp.asarray(t))), expected, rtol=0, atol=1e-15
    )
    # same key, same torque; another key, another torque
    again = thesis_perturbation(jax.random.PRNGKey(3), 3000.0)
    np.testing.assert_array_equal(np.asarray(again.phases), w)
    assert not np.allclose(np.asarray(thesis_perturbation(jax.random.PRNGKey(4), 3000.0).phases), w)


def test_thesis_perturbation_single_draw_and_vmap_over_keys():
    once = thesis_perturbation(jax.random.PRNGKey(0), 100.0, redraw_period=float("inf"))
    assert once.phases.shape == (1,)
    t = jnp.linspace(0.0, 100.0, 101)
    np.testing.assert_allclose(
        np.asarray(jax.vmap(once)(t)),
        0.01 * np.sin(2 * np.pi * 0.3 * np.asarray(t) + float(once.phases[0])),
        atol=1e-15,
    )
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(3, dtype=jnp.uint32))
    batch = jax.vmap(lambda k: thesis_perturbation(k, 20.0))(keys)
    assert batch.phases.shape == (3, 6)
    np.testing.assert_array_equal(
        np.asarray(batch.phases[1]),
        np.asarray(thesis_perturbation(jax.random.PRNGKey(1), 20.0).phases),
    )
    with pytest.raises(ValueError, match="duration"):
        thesis_perturbation(jax.random.PRNGKey(0), -1.0)


def test_band_limited_noise_has_its_std_band_and_gaussian_shape():
    noise = band_limited_noise(
        jax.random.PRNGKey(5), 2000.0, std=0.02, cutoff_hz=0.5, sample_rate=10.0
    )
    x = np.asarray(noise.values)
    assert abs(x.std() - 0.02) < 0.02 * 0.05  # expected variance std^2 (2 % standard error here)
    assert abs(x.mean()) < 1e-12  # the mean bin is removed
    spectrum = np.abs(np.fft.rfft(x)) ** 2
    f = np.fft.rfftfreq(x.size, 0.1)
    assert spectrum[f > 0.5].sum() < 1e-20 * spectrum.sum()  # nothing above the cutoff
    kurtosis = np.mean((x - x.mean()) ** 4) / x.var() ** 2
    assert abs(kurtosis - 3.0) < 0.3  # Gaussian
    np.testing.assert_array_equal(
        x,
        np.asarray(
            band_limited_noise(
                jax.random.PRNGKey(5), 2000.0, std=0.02, cutoff_hz=0.5, sample_rate=10.0
            ).values
        ),
    )
    assert float(noise(0.05)) == pytest.approx(
        0.5 * (x[0] + x[1]), abs=1e-15
    )  # linear interpolation
    with pytest.raises(ValueError, match="twice"):
        band_limited_noise(jax.random.PRNGKey(0), 10.0, cutoff_hz=6.0, sample_rate=10.0)
    with pytest.raises(ValueError, match="resolution"):
        band_limited_noise(jax.random.PRNGKey(0), 1.0, cutoff_hz=0.5, sample_rate=10.0)


def test_chapter7_damped_full_stiffness_stays_bounded_and_settles():
    ds = conditions_sweep().sel(condition="damped-100")
    alpha0 = CHAPTER7["alpha0"]
    assert bool(ds.ok) and bool(ds.stable)
    # Figure 7.1A: bounded by the initial lean (0.0002 rad) and converging: the fitted envelope
    # decays at a rate near the sway mode's -Re(lambda) = 0.013727 1/s
    assert float(ds.peak_sway_rad) <= alpha0 * 1.02
    assert 0.5 * 0.013727 < float(ds.decay_rate_per_s) < 1.5 * 0.013727
    # Figures 7.2-7.3: gravity about 0.06 N m, internal torque about 0.30 N m, internal >> gravity
    assert float(ds.peak_gravity_torque_Nm) == pytest.approx(0.064, rel=0.05)
    assert float(ds.peak_internal_torque_Nm) == pytest.approx(0.31, rel=0.05)
    # Figure 7.4: CD >> EF > GH >> AB (thesis 0.24, 0.04, 0.03, 0.0004 N m)
    ab, cd, ef, gh = ds.peak_unit_torque_Nm.values
    assert cd > 3 * ef and ef > gh and gh > 3 * ab
    assert cd == pytest.approx(0.24, rel=0.05)


def test_chapter7_without_damping_does_not_settle():
    ds = conditions_sweep()
    undamped, damped = ds.sel(condition="stiffness-only"), ds.sel(condition="damped-100")
    assert bool(undamped.ok) and not bool(
        undamped.stable
    )  # conservative: not asymptotically stable
    assert abs(float(undamped.linear_decay_rate_per_s)) < 1e-9
    # the envelope does not decay: its fitted rate is far below the damped one
    assert abs(float(undamped.decay_rate_per_s)) < 0.25 * float(damped.decay_rate_per_s)
    # and the sway keeps its size: RMS over 20 s near alpha0 / sqrt(2) (a sine of amplitude alpha0),
    # above the damped one
    assert float(undamped.rms_sway_rad) > 0.9 * CHAPTER7["alpha0"] / np.sqrt(2)
    assert float(undamped.rms_sway_rad) > float(damped.rms_sway_rad)
    assert float(undamped.peak_sway_rad) >= CHAPTER7["alpha0"]
