"""Write ``07_perturbed_stance.ipynb`` (without outputs): ``python notebooks/make_07_perturbed_stance.py``."""

import pathlib

import nbformat as nbf

cells = [
    nbf.v4.new_markdown_cell("""# 07 — Perturbed stance: a known stimulus separates passive from neural stiffness

Quiet sway cannot tell the passive tissue stiffness from the neural stiffness K_p: both act on the
same angle, and their estimates correlate at -0.999 (`docs/fitting.md`, *Identifiability*; notebook
06 had to take the split from a prior).  A known stimulus changes that.  Here a trial is simulated
under a **support-surface tilt**, written to CSV with its stimulus column, read back and fitted with
the **known-input likelihood** (`docs/fitting.md`, *Perturbed stance*), and the fitted model's
frequency response is set beside the nonparametric one (`docs/frequency_response.md`).

1. the stimuli: Peterka's PRTS and a multisine, their spectra and crest factors (`docs/stimuli.md`);
2. 120 s of stance under a surface-tilt multisine (0.5 deg rms of forced sway) and white torque noise,
   simulated by diffrax on the nonlinear quasi-static closed loop; CSV out and back in;
3. the fit of stiffness scale, K_p, K_d, tau and the proprioceptive weight W_P, with standard errors,
   and the correlation of passive and neural stiffness beside quiet stance's;
4. the Bode plot: sway per tilt, measured (with its 95 % band) and fitted (with its band);
5. where to read which stimulus identifies what.

Everything is synthetic and runs in a few minutes; nothing is read from `../shared/data`."""),
    nbf.v4.new_code_cell("""%matplotlib inline
import os, pathlib, tempfile, time, warnings
os.environ.setdefault("PJRT_NPROC", "1")  # no LAPACK deadlock: docs/troubleshooting.md
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import numpy as np
import matplotlib.pyplot as plt

from stance_jax.cli._common import setup_compilation_cache
from stance_jax.analysis.frf import frf_estimate, model_frf, model_frf_band
from stance_jax.analysis.linear import state_space
from stance_jax.io import read_trace, write_csv_trace
from stance_jax.io.trace import StimulusRecord, Trace
from stance_jax.model import QuasiStaticModel
from stance_jax.model.control import ClosedLoop, DelayedPD
from stance_jax.model.inputs import SummedInputs
from stance_jax.model.params import thesis_parameters
from stance_jax.model.perturbation import white_torque_noise
from stance_jax.simulate import solve
from stance_jax.solver import SolverSettings
from stance_jax.stimulus import PRTS, Multisine, SurfaceTilt
import diffrax as dfx
import fit
from fit.derived import gravitational_stiffness, passive_elastic_stiffness
from fit.perturbed import KnownInput, input_matrix, response

setup_compilation_cache()
T_START = time.perf_counter()
DEG = 180.0 / np.pi"""),
    nbf.v4.new_markdown_cell("""## 1. The stimuli

Peterka's **PRTS** (pseudorandom ternary sequence): 242 states of 0.25 s from a 5-stage shift
register, a 60.5 s cycle; the sequence is the tilt's *velocity*, so the waveform is piecewise linear
and its power, at the odd harmonics of 1/60.5 s only, falls as 1/f.  A **multisine**: the odd
harmonics of 1/20 s in 0.05-3 Hz with equal amplitudes and Schroeder phases (a chirp per half period,
a low crest factor).  Amplitudes |X_k| are those of the sinusoids that make up one period."""),
    nbf.v4.new_code_cell("""prts = PRTS(peak_to_peak=np.radians(2.0))
multisine = Multisine.design(20.0, 0.05, 3.0, rms=np.radians(0.5))
fig, axes = plt.subplots(2, 2, figsize=(11, 5.5))
for row, (label, signal) in enumerate((("PRTS (velocity), 2 deg p-p", prts),
                                       ("multisine, odd lines 0.05-3 Hz, 0.5 deg rms", multisine))):
    t = np.arange(0.0, signal.period_s, 0.01)
    axes[row, 0].plot(t, DEG * np.asarray(signal(jnp.asarray(t))), lw=0.8)
    axes[row, 0].set_ylabel("tilt (deg)"); axes[row, 0].set_title(label, fontsize=9)
    f, X = signal.spectrum()
    axes[row, 1].loglog(f, DEG * np.abs(X), ".", ms=3)
    top = DEG * np.abs(X).max()
    axes[row, 1].set_ylim(1e-5 * top, 3 * top)
    axes[row, 1].set_ylabel("|X_k| (deg)")
    print(f"{label}: period {signal.period_s:.1f} s, {len(f)} lines {f.min():.4f}-{f.max():.2f} Hz, "
          f"rms {DEG * signal.rms():.3f} deg, crest factor {signal.crest_factor():.2f}")
axes[1, 0].set_xlabel("time (s)"); axes[1, 1].set_xlabel("frequency (Hz)")
fig.tight_layout()
plt.show()"""),
    nbf.v4.new_markdown_cell("""## 2. A simulated trial under a surface tilt

The truth is the quiet-stance recovery's (`benchmarks/recovery.py`): the thesis body with stiffness
scale 0.15 (passive elastic stiffness 469 N m/rad = 0.73 m g h), delayed PD feedback K_p 400 N m/rad
(0.62 m g h), K_d 250 N m s/rad, tau 0.15 s (4th-order Padé), and Peterka's proprioceptive weight
W_P = 0.7: the controller senses alpha - 0.7 s, while the tissue sees alpha - s (the feet turn with
the surface) and gravity alpha.  The multisine is scaled so that the linear forced response of the
loop (`fit.perturbed.response`) has 0.5 deg rms after its first cycle.

The trial: diffrax's solve of the nonlinear closed loop under the tilt plus white torque noise
(intensity 2 N m s^0.5, drawn at 50 Hz; the solver steps to every knot of it), 120 s at 100 Hz, and
white measurement noise of 1e-4 rad.  The trace carries its stimulus; `write_csv_trace` writes it as
the column `surface_tilt_rad`, and the CSV reader reads it back as the trace's `stimulus`."""),
    nbf.v4.new_code_cell("""TRUTH = {"stiffness_scale": 0.15, "control_stiffness": 400.0, "control_damping": 250.0,
         "control_delay": 0.15, "control_proprioceptive_weight": 0.7}
NOISE, MEASUREMENT, RATE, DURATION, SEED = 2.0, 1e-4, 100.0, 120.0, 8
params = thesis_parameters().scaled(TRUTH["stiffness_scale"], 1.0)
mgh = float(gravitational_stiffness(params))
loop = ClosedLoop(QuasiStaticModel(), DelayedPD(TRUTH["control_stiffness"], TRUTH["control_damping"],
                                                TRUTH["control_delay"], proprioceptive_weight=TRUTH["control_proprioceptive_weight"]))
ts = jnp.arange(0.0, DURATION, 1.0 / RATE)
A = state_space(params, jnp.zeros(loop.n_states), model=loop).A
G = input_matrix(loop, params, SurfaceTilt)

def forced_sway(signal):
    # the linear forced response of the loop at the truth, from rest, on the 100 Hz grid
    known = KnownInput(signal(ts), jnp.asarray(1.0 / RATE), kind=SurfaceTilt, stride=1)
    return np.asarray(response(A, G, known))

per_radian = forced_sway(Multisine.design(20.0, 0.05, 3.0, rms=1.0))[ts >= 20.0].std()
tilt = Multisine.design(20.0, 0.05, 3.0, rms=np.radians(0.5) / per_radian)
alpha_u = forced_sway(tilt)
print(f"surface tilt {DEG * tilt.rms():.3f} deg rms (crest factor {tilt.crest_factor():.2f}) for "
      f"{DEG * alpha_u[ts >= 20.0].std():.3f} deg rms of forced sway; passive elastic stiffness "
      f"{float(passive_elastic_stiffness(params)) / mgh:.3f} m g h, K_p {TRUTH['control_stiffness'] / mgh:.3f} m g h")

t0 = time.perf_counter()
noise = white_torque_noise(jax.random.PRNGKey(SEED), DURATION + 1.0, intensity=NOISE, sample_rate=50.0)
knots = dfx.ClipStepSizeController(dfx.PIDController(rtol=1e-6, atol=1e-9), step_ts=np.arange(0.0, DURATION + 1.0, 0.02))
with warnings.catch_warnings():  # SolverSettings holds its controller (and so the knots) as static
    warnings.filterwarnings("ignore", message="A JAX array is being set as static")
    settings = SolverSettings(loop.default_settings.solver, stepsize_controller=knots, max_steps=200_000)
solution = solve(loop, params, loop.state_from_sway(0.0, 0.0, params), ts,
                 SummedInputs((SurfaceTilt(tilt), noise)), settings=settings, falls=None)
assert solution.ok
angle = np.asarray(solution.state[:, 0]) + MEASUREMENT * np.random.default_rng(SEED).normal(size=len(ts))
print(f"simulated {DURATION:.0f} s in {time.perf_counter() - t0:.1f} s ({int(solution.num_steps)} steps): "
      f"sway {DEG * angle.std():.3f} deg rms, of which not forced {DEG * (angle - alpha_u).std():.3f} deg")

trial = Trace(np.asarray(ts), angle, "simulated surface-tilt trial", {},
              StimulusRecord("surface", np.asarray(tilt(ts)), "surface_tilt_rad"))
folder = pathlib.Path(tempfile.mkdtemp())
path = write_csv_trace(trial, folder / "tilt_trial.csv")
print(path.read_text().splitlines()[0])
trace = read_trace(path)
assert trace.stimulus.kind == "surface" and trace.stimulus.column == "surface_tilt_rad"
assert np.array_equal(trace.angle_rad, angle) and np.array_equal(trace.stimulus.values, trial.stimulus.values)
print(f"read back: {len(trace.angle_rad)} samples at {trace.sample_rate:.0f} Hz, stimulus {trace.stimulus.kind} "
      f"({trace.stimulus.column}), {DEG * trace.stimulus.values.std():.3f} deg rms")

fig, ax = plt.subplots(figsize=(11, 3))
shown = np.asarray(ts) < 40.0
ax.plot(np.asarray(ts)[shown], DEG * trace.stimulus.values[shown], lw=0.8, label="surface tilt")
ax.plot(np.asarray(ts)[shown], DEG * angle[shown], lw=0.8, label="sway")
ax.plot(np.asarray(ts)[shown], DEG * alpha_u[shown], lw=0.8, ls="--", label="forced sway (linear)")
ax.set_xlabel("time (s)"); ax.set_ylabel("deg"); ax.legend(fontsize=8, ncol=3)
fig.tight_layout()
plt.show()"""),
    nbf.v4.new_markdown_cell("""## 3. The fit with the known input

`fit_trace(..., objective="stochastic")` sees the trace's stimulus and uses the known-input
likelihood at 10 Hz: the Kalman filter runs on the angle less the model's forced response.  Free:
the stiffness scale (with a flat prior, `Scale("stiffness", prior=Flat())`, so that the data and not
the active fits' default prior decide the split), K_p, K_d, tau and W_P, plus the noise nuisances.
The controller gives the start values (not the truth).  Standard errors from the Fisher information;
`derived` gives the passive elastic stiffness and K_p in m g h.  This is one noise realisation
(seed 8), in which every estimate lies within one standard error of the truth; another (seed 7)
puts W_P 2.9 and K_d 2.2 standard errors off.  How often the intervals cover the truth over many
seeds is measured by `benchmarks/perturbed_recovery.py`."""),
    nbf.v4.new_code_cell("""FREE = [fit.Scale("stiffness", prior=fit.Flat()), fit.ControlGain("stiffness"), fit.ControlGain("damping"),
        fit.ControlGain("delay"), fit.ControlGain("proprioceptive_weight")]
START = DelayedPD(600.0, 200.0, 0.12, proprioceptive_weight=0.5)
t0 = time.perf_counter()
result = fit.fit_trace(trace, FREE, objective="stochastic", controller=START, method=fit.FisherScoring())
print(f"fit: {time.perf_counter() - t0:.0f} s, converged {result.converged} ({result.message}), "
      f"likelihood at {result.options['likelihood_sample_rate_Hz']:.0f} Hz, {result.options['samples']} samples")
assert result.converged
names = list(result.estimates)
for name in names:
    e, s = result.estimates[name], result.std_errors[name]
    truth = TRUTH.get(name)
    z = "" if truth is None else f" truth {truth:<6g} (estimate - truth) / SE {(e - truth) / s:+.2f}"
    print(f"{name:30s} {e:<10.6g} ± {s:<10.3g}{z}")
d = result.derived
corr = np.asarray(result.correlation)
perturbed_corr = corr[names.index("stiffness_scale"), names.index("control_stiffness")]
print(f"passive elastic {d['passive_elastic']['per_mgh']:.3f} ± {d['passive_elastic']['std_error_per_mgh']:.3f} m g h "
      f"(truth {float(passive_elastic_stiffness(params)) / mgh:.3f}), K_p {d['control']['per_mgh']:.3f} ± "
      f"{d['control']['std_error_per_mgh']:.3f} m g h, total {d['total']['per_mgh']:.3f} ± {d['total']['std_error_per_mgh']:.3f} m g h")
print(f"corr(passive, K_p) under the surface tilt: {perturbed_corr:.3f}")"""),
    nbf.v4.new_markdown_cell("""### Against quiet stance

The same trial less its forced response at the truth is the sway the stimulus did not cause: quiet
stance of the same body and noise.  Its expected information at the truth (free: stiffness scale,
K_p, K_d, tau and the nuisances; W_P is unseen without a tilt) gives the correlation a quiet-stance fit
would have: the split is not determined, as in `docs/fitting.md` (-0.999)."""),
    nbf.v4.new_code_cell("""quiet_trace = Trace(trace.time_s, trace.angle_rad - alpha_u, "the trial less its forced sway", {})
quiet = fit.StochasticObjective.from_trace(quiet_trace, model=loop, sample_rate=10.0)
space = fit.ParameterSpace(quiet.free_quantities(FREE[:4]))
quiet = quiet.bind(space)
at_truth = quiet.start_values({n: TRUTH[n] for n in names[:4]}) | {"noise_torque": NOISE, "measurement_noise": MEASUREMENT}
information = np.asarray(quiet.linearise(jnp.asarray(space.to_internal(at_truth))).information)
covariance = np.linalg.inv(information)
quiet_corr = covariance[0, 1] / np.sqrt(covariance[0, 0] * covariance[1, 1])
quiet_se = np.sqrt(covariance[0, 0])  # of log(stiffness_scale): the relative standard error
print(f"corr(passive, K_p): quiet stance {quiet_corr:.4f} (relative SE of the stiffness scale {quiet_se:.2g}), "
      f"under the surface tilt {perturbed_corr:.3f} "
      f"(relative SE {result.std_errors['stiffness_scale'] / result.estimates['stiffness_scale']:.2g})")
assert quiet_corr < -0.99 and perturbed_corr > quiet_corr"""),
    nbf.v4.new_markdown_cell("""## 4. Bode plot: sway per tilt

Nonparametric: `frf_estimate` cuts the 100 Hz record into the six 20 s cycles of the multisine, drops
the first (the transient), and averages the cross-spectra at the 30 excited lines; the band is its
95 % confidence disc (F(2, 8)).  Model: the fitted loop's transfer function from the tilt to the
angle, `C (iw - A)^-1 (G0 + iw G1 - w^2 G2)` at the estimates, with its delta-method 95 % band from
the fit's covariance (`model_frf_band`)."""),
    nbf.v4.new_code_cell("""est = frf_estimate(RATE, trace.stimulus.values, trace.angle_rad, period_s=tilt.period_s, skip_cycles=1)
C = jnp.zeros(loop.n_states).at[0].set(1.0)

def tilt_to_sway(theta):
    # the linear loop at (stiffness scale, K_p, K_d, tau, W_P): the proper realisation of C (sI - A)^-1 (G0 + s G1 + s^2 G2)
    model = ClosedLoop(QuasiStaticModel(), DelayedPD(theta[1], theta[2], theta[3], proprioceptive_weight=theta[4]))
    p = thesis_parameters().scaled(theta[0], 1.0)
    A = state_space(p, jnp.zeros(model.n_states), model=model).A
    G = input_matrix(model, p, SurfaceTilt)
    B = G[:, 0] + A @ G[:, 1] + A @ A @ G[:, 2]
    D = C @ G[:, 1] + C @ A @ G[:, 2]
    return A, B[:, None], C[None, :], D[None, None]

theta = jnp.asarray([result.estimates[n] for n in names[:5]])
se = np.asarray([result.std_errors[n] for n in names[:5]])
band = model_frf_band(tilt_to_sway, theta, corr[:5, :5] * np.outer(se, se), est.frequency_hz)
truth_frf = model_frf(*tilt_to_sway(jnp.asarray([TRUTH[n] for n in names[:5]])), frequencies_hz=est.frequency_hz)[:, 0, 0]
inside = (est.gain_low <= np.asarray(band.gain)) & (np.asarray(band.gain) <= est.gain_high)
truth_inside = (est.gain_low <= np.abs(truth_frf)) & (np.abs(truth_frf) <= est.gain_high)
print(f"{len(est.frequency_hz)} lines {est.frequency_hz.min():.2f}-{est.frequency_hz.max():.2f} Hz, {est.n_cycles} cycles, "
      f"median coherence {np.median(est.coherence):.2f}")
print(f"fitted gain inside the nonparametric 95 % band at {inside.sum()} of {len(inside)} lines "
      f"(the truth's at {truth_inside.sum()})")
for i in np.searchsorted(est.frequency_hz, [0.05, 0.25, 0.55, 1.05, 2.05, 2.95]):
    print(f"  {est.frequency_hz[i]:.2f} Hz: gain {est.gain[i]:.3f} [{est.gain_low[i]:.3f}, {est.gain_high[i]:.3f}], "
          f"phase {est.phase_deg[i]:6.1f} deg; model {float(band.gain[i]):.3f}, {float(band.phase_deg[i]):6.1f} deg")

fig, (g_ax, p_ax) = plt.subplots(2, 1, figsize=(7.5, 6), sharex=True)
f = est.frequency_hz
g_ax.errorbar(f, est.gain, yerr=[est.gain - est.gain_low, est.gain_high - est.gain], fmt="o", ms=3,
              lw=0.8, color="k", label="nonparametric (95 % band)")
g_ax.fill_between(f, band.gain_low, band.gain_high, alpha=0.3, color="C1")
g_ax.plot(f, band.gain, color="C1", label="fitted model (95 % band)")
g_ax.plot(f, np.abs(truth_frf), ":", color="C2", label="truth")
g_ax.set_xscale("log"); g_ax.set_yscale("log"); g_ax.set_ylabel("gain (rad/rad)"); g_ax.legend(fontsize=8)
p_ax.errorbar(f, est.phase_deg, yerr=[est.phase_deg - est.phase_low_deg, est.phase_high_deg - est.phase_deg],
              fmt="o", ms=3, lw=0.8, color="k")
p_ax.fill_between(f, band.phase_low_deg, band.phase_high_deg, alpha=0.3, color="C1")
p_ax.plot(f, band.phase_deg, color="C1")
p_ax.plot(f, np.degrees(np.unwrap(np.angle(truth_frf))), ":", color="C2")
p_ax.set_ylabel("phase (deg)"); p_ax.set_xlabel("frequency (Hz)")
fig.suptitle("sway per surface tilt", fontsize=10)
fig.tight_layout()
plt.show()
print(f"notebook run time so far {time.perf_counter() - T_START:.0f} s")"""),
    nbf.v4.new_markdown_cell("""## 5. Which stimulus identifies what

One trial of one stimulus is an example, not a design.  `docs/identifiability_stimuli.md`
(`python benchmarks/stimulus_identifiability.py`) gives the expected standard errors of every
parameter for quiet stance and for PRTS and multisine stimuli of each kind (external torque, surface
tilt, visual tilt) at equal 0.5 deg forced sway over 60, 180 and 600 s.  In short: quiet stance
determines the total stiffness but not its split (corr -1.000); a torque separates passive from neural
stiffness only through the delay, so only stimuli with power at 1-3 Hz do it; a surface tilt informs
the split at every frequency once W_P is known, because the tissue senses alpha - s and the controller
alpha - W_P s.  Peterka's velocity PRTS, whose power lies mostly below 0.5 Hz, does not separate them."""),
]

nb = nbf.v4.new_notebook(
    cells=cells,
    metadata={"kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"}},
)
path = pathlib.Path(__file__).with_name("07_perturbed_stance.ipynb")
nbf.write(nb, path)
print(f"wrote {path}")
