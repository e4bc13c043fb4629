"""Write ``06_active_control.ipynb`` (without outputs): ``python notebooks/make_06_active_control.py``."""

import pathlib

import nbformat as nbf

cells = [
    nbf.v4.new_markdown_cell("""# 06 — Passive vs active control on the recorded sway

Notebook 04 showed that the passive ankle model cannot explain quiet stance: it needs a stiffness
barely above the gravitational one and still misses the spectrum by a factor ~3.  Here the same
recordings are fitted with **delayed neural feedback** closing the loop,
`u(t) = -(K_p alpha(t - tau) + K_d alpha'(t - tau))` (`DelayedPD`, 4th-order Padé delay), on the
quasi-static ankle model, driven by white torque noise and observed with white measurement noise.
The likelihood is the exact Kalman likelihood of the closed loop, at 5 Hz (the readers' 10 Hz
low-pass makes the full-rate trace smoother than white measurement noise allows); see
`docs/fitting.md`, sections *Active control*, *Measurement model* and *Identifiability*.

Free: `stiffness_scale` (passive tissue), `control_stiffness` K_p, `control_damping` K_d,
`control_delay` tau, plus the nuisances `noise_torque` and `measurement_noise`.  Quiet stance does
not separate passive from neural stiffness (their estimates are -0.999 correlated, *Identifiability*),
so an active fit gives `stiffness_scale` its default prior: passive elastic stiffness 0.6 +/- 0.45 m g h (log-normal)
(`fit.active.PASSIVE_STIFFNESS_PRIOR_MGH`, spanning the literature's 0.07-0.91 m g h).  The passive model
(free `stiffness_scale`, no prior) is fitted to the same 5 Hz samples for the comparison.  Every
trace is fitted on the thesis body (`base=thesis_parameters()`): m g h = 640 N m/rad, the passive
elastic stiffness 3129 N m/rad x `stiffness_scale` (`FitResult.derived`, `fit.derived`).  Without
`base`, `fit_batch` would fit each force-plate subject on their own body (`docs/subjects.md`; m g h
361-642 N m/rad); the prior, 0.6 m g h of each body, then differs between subjects, and the batch
splits into one optimisation per subject.

**Data (CC-BY 4.0, read from `../shared/data`, not part of this repository):**
* motion capture: BMClab "BMC" teaching repository (Marcos Duarte, Federal University of ABC),
  `data/postureData.txt` — quiet standing, 60 s at 100 Hz;
* force plates: dos Santos, Fukuchi, Fukuchi & Duarte (2017), "A data set with kinematic and
  ground reaction forces of human balance", PeerJ 5:e3626 (eyes open, rigid surface), as
  re-exported per limb by rikasd/zIP_poststroke; 10 older adults x 3 trials of 60 s.

With `STANCE_QUICK=1` (the tests) the mocap trial and the first trial of subjects 0 and 1 are fitted;
otherwise all 31 recordings."""),
    nbf.v4.new_code_cell("""%matplotlib inline
import os, pathlib, time
os.environ.setdefault("PJRT_NPROC", "1")  # no LAPACK deadlock: docs/troubleshooting.md
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import pandas as pd
import matplotlib.pyplot as plt

from stance_jax.cli._common import setup_compilation_cache
from stance_jax.io import read_trace
from stance_jax.model import thesis_parameters
from stance_jax.model.control import DelayedPD
from stance_jax.analysis.sway_metrics import sway_metrics
import fit

setup_compilation_cache()
QUICK = os.environ.get("STANCE_QUICK") == "1"
DATA = pathlib.Path.cwd().resolve().parent.parent / "shared" / "data"
assert DATA.is_dir(), f"real recordings not found at {DATA}: this notebook needs ../shared/data"
FREE = [fit.Scale("stiffness"), fit.ControlGain("stiffness"), fit.ControlGain("damping"),
        fit.ControlGain("delay")]
CONTROLLER = DelayedPD(600.0, 200.0, 0.15)   # the start values of K_p, K_d, tau
THESIS = thesis_parameters()   # one body for every trace: one vmapped batch"""),
    nbf.v4.new_markdown_cell("""## The recordings

The mocap angle is the sagittal angle of the centre of mass about the mean ankle centre; the
force-plate angle is estimated from the horizontal force by zero-point-to-zero-point double
integration (`stance_jax.io.read_forceplate`).  Both are low-passed at 10 Hz by the readers."""),
    nbf.v4.new_code_cell("""forceplate = sorted((DATA / "forceplate").glob("control_*_trial_*.tsv"))
if QUICK:
    forceplate = [DATA / "forceplate" / f"control_{s}_trial_0.tsv" for s in range(2)]
files = [DATA / "mocap" / "bmc_posture_quiet_standing.csv"] + forceplate
traces = [read_trace(f) for f in files]
names = [f.stem for f in files]
print(f"{len(traces)} recordings, {min(len(t.angle_rad) / t.sample_rate for t in traces):.1f}-"
      f"{max(len(t.angle_rad) / t.sample_rate for t in traces):.1f} s at {traces[0].sample_rate:.0f} Hz")"""),
    nbf.v4.new_markdown_cell("""## Fits: one vmapped batch each

`fit_batch(..., compare=True)` fits the active model to every trace in one vmapped BFGS
optimisation (three starts of the delay, 0.15, 0.08 and 0.25 s), then the passive model to the same
5 Hz samples, and attaches the comparison (log-likelihood, AIC, BIC, spectral misfit).  The passive
fit is repeated with the same arguments to get its spectra and sway metrics for the figures; it
must reproduce the comparison's passive log-likelihood."""),
    nbf.v4.new_code_cell("""t0 = time.perf_counter()
active = fit.fit_batch(traces, FREE, "stochastic", controller=CONTROLLER, compare=True, base=THESIS)
print(f"active + passive batch fits of {len(traces)} traces: {time.perf_counter() - t0:.0f} s")
passive = fit.fit_batch(traces, [fit.Scale("stiffness")], "stochastic", sample_rate=5.0, base=THESIS)
mgh = THESIS.body.m * THESIS.body.g * THESIS.body.h   # 75 kg x 9.81 m/s^2 x 0.87 m
for a, p in zip(active, passive):
    assert abs(a.options["body"]["mgh_Nm_per_rad"] - mgh) < 1e-9 * mgh and a.options["body"]["source"] == "given"
    assert abs(a.options["likelihood_sample_rate_Hz"] - 5.0) < 1e-6 and a.options["samples"] == p.options["samples"]
    assert abs(p.log_likelihood - a.comparison["passive"]["log_likelihood"]) < 1e-6 * abs(p.log_likelihood)
for name, a in zip(names, active):
    c = a.comparison
    print(f"AIC {name}: log L passive {c['passive']['log_likelihood']:.6f} (k={len(c['passive']['free'])}) "
          f"active {c['active']['log_likelihood']:.6f} (k={len(c['active']['free'])}) dAIC {c['delta_aic']:.6f}")"""),
    nbf.v4.new_markdown_cell("""## The table

Per trial: K_p, the passive elastic stiffness and their sum (the total stiffness that holds the body
up against m g h), in m g h, with standard errors by the delta method on the fit's covariance
(`FitResult.derived`); K_d, tau, the torque noise intensity sigma_w (N m s^0.5) and the measurement
noise with their standard errors; dAIC = AIC(active) - AIC(passive) (negative favours the active
model) and the passive fit's `stiffness_scale` (critical: 0.2046); the rms log10 ratio of measured
to model spectrum below 1 Hz for both models, beside the misfit expected of the true model from the
Welch estimate's scatter alone (the floor, `fit.goodness.spectrum_floor`)."""),
    nbf.v4.new_code_cell("""def pm(value, se, fmt=".3g"):
    return f"{value:{fmt}} ± {se:.2g}"

rows, numbers = [], []
for name, a, p in zip(names, active, passive):
    e, s, d, c = a.estimates, a.std_errors, a.derived, a.comparison
    numbers.append({"trial": name, "converged": a.converged, "Kp_mgh": d["control"]["per_mgh"],
                    "passive_mgh": d["passive_elastic"]["per_mgh"], "total_mgh": d["total"]["per_mgh"],
                    "Kd": e["control_damping"], "Kd_mgh_s": d["control_damping"]["per_mgh"], "tau": e["control_delay"],
                    "noise": e["noise_torque"], "meas": e["measurement_noise"], "dAIC": c["delta_aic"],
                    "misfit_active": c["active"]["spectrum_log10_rms_ratio_below_1Hz"],
                    "misfit_passive": c["passive"]["spectrum_log10_rms_ratio_below_1Hz"],
                    "floor": a.goodness["spectrum_log10_rms_floor_below_1Hz"],
                    "stable": a.goodness["upright_stable"],
                    "determined": bool(np.all(np.isfinite(list(s.values()))))})
    n = numbers[-1]
    rows.append({"trial": name,
                 "K_p/mgh": pm(n["Kp_mgh"], d["control"]["std_error_per_mgh"]),
                 "passive/mgh": pm(n["passive_mgh"], d["passive_elastic"]["std_error_per_mgh"]),
                 "total/mgh": pm(n["total_mgh"], d["total"]["std_error_per_mgh"]),
                 "K_d (N m s/rad)": pm(n["Kd"], s["control_damping"]),
                 "tau (s)": pm(n["tau"], s["control_delay"]),
                 "sigma_w": pm(n["noise"], s["noise_torque"]),
                 "meas. noise (rad)": pm(n["meas"], s["measurement_noise"]),
                 "dAIC": f"{n['dAIC']:.1f}",
                 "passive fit: k": pm(p.estimates["stiffness_scale"], p.std_errors["stiffness_scale"], ".4f"),
                 "misfit<1Hz act/pas (floor)":
                     f"{n['misfit_active']:.2f} / {n['misfit_passive']:.2f} ({n['floor']:.2f})",
                 "converged": "yes" if a.converged else "no"})
table, num = pd.DataFrame(rows).set_index("trial"), pd.DataFrame(numbers).set_index("trial")
with pd.option_context("display.width", 250, "display.max_columns", 20):
    print(table.to_string())
print()
for name, a in zip(names, active):
    if not a.converged:
        print(f"not converged: {name}: {a.message}")
    elif not num.determined[name]:
        undetermined = [k for k, se in a.std_errors.items() if not np.isfinite(se)]
        print(f"converged, but not determined: {name}: "
              + ", ".join(f"{k} {a.estimates[k]:.3g} ± {a.std_errors[k]:.2g}" for k in undetermined))"""),
    nbf.v4.new_markdown_cell("""## What the table shows (asserted below)

Numbers of the full run (31 recordings; the quick run's are in its outputs):

* The active model wins by AIC on every trial (31 of 31, dAIC -194 to -39).  Its spectral misfit
  below 1 Hz is below the passive one on every trial and below half of it wherever the fit converged;
  its median, 0.22 rms log10 (passive 0.80), is *below the floor* (0.24): the misfit a true model would show from the Welch
  estimate's scatter alone, for 60 s at 5 Hz.  The issue's target of 0.15 lies below that floor.
* 24 of 31 fits converge, 19 with every group determined (finite standard errors, none at a bound;
  the others run the measurement noise to zero).  Issue target: 28 of 30 force-plate trials — not met.
* In the determined fits the delay lies in 0.12-0.31 s (Peterka's 0.1-0.35 s; Maurer & Peterka
  2005: 0.15-0.2 s) and K_d in 148-277 N m s/rad = 0.23-0.43 m g h s: within the lower part of
  Peterka-model toolboxes' 0.3-0.77 m g h s or below it, below Pasma et al. 2017 (314-592 N m s/rad)
  (`../shared/LITERATURE.md`).
* The total stiffness is determined to 1-4 % and lies at 1.01-1.20 m g h (median 1.04): above m g h
  (the loop is stable) but at or below the low end of Peterka's 1.2-1.7 m g h — quiet stance without
  perturbations puts it just above the gravitational stiffness, as the passive fits of notebook 04 did.
  Its split into K_p and passive tissue is the prior's: their standard errors are those of the prior
  (log-normal, 0.6 +/- 0.45 m g h)."""),
    nbf.v4.new_code_cell("""wins = int((num.dAIC < 0).sum())
print(f"active preferred by AIC on {wins} of {len(num)} trials; dAIC {num.dAIC.min():.1f} to {num.dAIC.max():.1f}")
print(f"median misfit below 1 Hz: active {num.misfit_active.median():.3f}, passive {num.misfit_passive.median():.3f}, "
      f"floor {num.floor.median():.3f} (issue target: active <= 0.15)")
good = num[num.converged & num.determined]
print(f"converged: {int(num.converged.sum())} of {len(num)}, of which every group determined (finite standard "
      f"errors, none at a bound): {len(good)} (issue target: 28 of 30 force-plate trials)")
print(f"determined fits: tau {good.tau.min():.3f}-{good.tau.max():.3f} s, K_d {good.Kd.min():.0f}-{good.Kd.max():.0f} "
      f"N m s/rad ({good.Kd_mgh_s.min():.2f}-{good.Kd_mgh_s.max():.2f} m g h s), total stiffness "
      f"{good.total_mgh.min():.3f}-{good.total_mgh.max():.3f} m g h (median {good.total_mgh.median():.3f})")
assert (num.dAIC < 0).all()
assert (num.misfit_active < num.misfit_passive).all()
assert (num.misfit_active[num.converged] < 0.5 * num.misfit_passive[num.converged]).all()
assert num.misfit_active.median() < num.floor.median()
assert len(good) >= 0.5 * len(num)
assert good.tau.between(0.1, 0.35).all()
assert good.Kd_mgh_s.between(0.15, 0.77).all()
assert good.stable.all() and good.total_mgh.between(1.0, 1.25).all() and good.total_mgh.median() < 1.1"""),
    nbf.v4.new_markdown_cell("""### Between-trial reproducibility per subject

Mean and standard deviation over each force-plate subject's trials (the determined fits only; one
trial per subject in quick mode, so no SD there)."""),
    nbf.v4.new_code_cell("""plates = good[good.index.str.startswith("control_")]
subject = plates.index.str.rsplit("_trial_", n=1).str[0]
per_subject = plates.groupby(subject)[["Kp_mgh", "passive_mgh", "total_mgh", "Kd", "tau", "noise"]].agg(["mean", "std"])
per_subject.insert(0, ("trials", ""), plates.groupby(subject).size())
with pd.option_context("display.width", 250, "display.max_columns", 20):
    print(per_subject.to_string(float_format=lambda x: f"{x:.3g}"))
spread = plates.groupby(subject)[["total_mgh", "Kd", "tau"]].std().median()
print("median within-subject SD: total stiffness %.3f m g h, K_d %.0f N m s/rad, tau %.3f s" % tuple(spread))"""),
    nbf.v4.new_markdown_cell("""## Spectra

Welch spectrum of the 5 Hz samples against the fitted models' spectra (measurement noise included).
The passive model is one resonance; the closed loop under delayed feedback follows the broad decay
of the recordings."""),
    nbf.v4.new_code_cell("""shown = [0, 1, 2]
fig, axes = plt.subplots(1, len(shown), figsize=(4.2 * len(shown), 3.6), sharey=True)
for ax, i in zip(axes, shown):
    ca, cp = active[i].curves, passive[i].curves
    ax.loglog(ca["frequency_Hz"], ca["measured_psd"], color="k", lw=1, label="measured (Welch)")
    ax.loglog(cp["frequency_Hz"], cp["model_psd"], "--", label=f"passive (misfit {num.misfit_passive.iloc[i]:.2f})")
    ax.loglog(ca["frequency_Hz"], ca["model_psd"], label=f"active (misfit {num.misfit_active.iloc[i]:.2f})")
    ax.set_title(names[i], fontsize=9); ax.set_xlabel("frequency (Hz)")
    ax.legend(fontsize=7)
axes[0].set_ylabel("PSD (rad$^2$/Hz)")
fig.suptitle("Quiet standing, BMClab and dos Santos et al. 2017 (CC-BY 4.0)", fontsize=10)
fig.tight_layout()
plt.show()"""),
    nbf.v4.new_markdown_cell("""## Sway metrics (Prieto et al. 1996)

`stance_jax.analysis.sway_metrics.sway_metrics` of each recording at its own 100 Hz (angle in degrees),
then the same metrics of the fitted models: the mean over 20 exact simulations of each fitted
linear SDE of the same length and sampling (`goodness["sway_metrics"]`, `fit.goodness`), of the
sway angle alone (*latent*: the readers' low-pass makes the real measurement error smooth, so
white measurement noise at 100 Hz would overstate the mean velocity).  Asserted: the passive
model's RMS sway is more than 4 times the recorded on every trial, the active model's within a
factor 2."""),
    nbf.v4.new_code_cell("""DEG = 180.0 / np.pi
ANGLES = ("rms", "mean_distance", "range", "mean_velocity")
SHOWN = ("rms", "range", "mean_velocity", "mean_frequency", "median_frequency", "frequency_95")

def in_degrees(metrics):
    return {k: v * DEG if k in ANGLES else v for k, v in metrics.items()}

recorded = {name: sway_metrics(np.asarray(t.angle_rad), t.sample_rate) for name, t in zip(names, traces)}
for name, a in zip(names, active):   # the fits' own copy of the recording's metrics is the same
    assert all(abs(a.goodness["sway_metrics"]["recording"][k] - recorded[name][k]) <= 1e-9 * abs(recorded[name][k])
               for k in SHOWN)
metrics = pd.DataFrame({name: in_degrees(m) for name, m in recorded.items()}).T[list(SHOWN)]
print("recordings (deg, deg/s, Hz):")
print(metrics.to_string(float_format=lambda x: f"{x:.3f}"))
print(f"mocap rms {metrics.loc['bmc_posture_quiet_standing', 'rms']:.5f} deg")"""),
    nbf.v4.new_code_cell("""def model_row(result):
    sm = result.goodness["sway_metrics"]
    return None if sm["latent_mean"] is None else in_degrees(sm["latent_mean"])

side = []
for name, a, p in zip(names, active, passive):
    for label, row in (("recording", in_degrees(recorded[name])), ("passive", model_row(p)),
                       ("active", model_row(a))):
        side.append({"trial": name, "": label} | ({k: row[k] for k in SHOWN} if row else {k: np.nan for k in SHOWN}))
side = pd.DataFrame(side).set_index(["trial", ""])
print("recording vs models at their estimates (latent sway, mean of 20 simulations; NaN: unstable model, or torque noise fitted to zero):")
print(side.to_string(float_format=lambda x: f"{x:.3f}"))
ratio = {label: np.nanmedian([side.loc[(n, label), "median_frequency"] / side.loc[(n, "recording"), "median_frequency"]
                              for n in names]) for label in ("passive", "active")}
print("median over trials of model / recorded F50: passive %.2f, active %.2f" % (ratio["passive"], ratio["active"]))
rms = {label: np.array([side.loc[(n, label), "rms"] / side.loc[(n, "recording"), "rms"] for n in names])
       for label in ("passive", "active")}
print("model / recorded RMS: passive %.2f-%.2f, active %.2f-%.2f" % (*np.nanpercentile(rms["passive"], [0, 100]),
                                                                    *np.nanpercentile(rms["active"], [0, 100])))
# the passive model matches the sway's short-term increments only: its stationary sway is several times too large
assert np.nanmin(rms["passive"]) > 4  # NaN: no stationary latent sway to simulate (see the table)
assert np.nanmin(rms["active"]) > 0.5 and np.nanmax(rms["active"]) < 2"""),
    nbf.v4.new_markdown_cell("""## Reading the results

* Delayed PD feedback explains quiet stance far better than the passive ankle: the AIC prefers it on
  every recording, the spectral misfit falls by a factor 3-4 to the Welch floor, and the model's sway
  metrics match the recordings' (full run: RMS 0.57-1.00 times the recorded; median power
  frequency, median ratio 1.03), where the passive model's stationary sway is 4.9-9.0 times too
  large (it matches the short-term increments only, with a mode barely above the critical stiffness).
* The controller is physiological and reproducible: within a subject the trials agree to a median
  SD of 0.004 m g h in total stiffness, 12 N m s/rad in K_d and 0.027 s in tau, against subject means
  of 154-256 N m s/rad and 0.18-0.31 s.
* What quiet stance cannot give is the split of the stiffness into tissue and neural feedback
  (`docs/fitting.md`, *Identifiability*): here it comes from the prior.
* Fits that fail either run the measurement noise to zero (9 of the 31 in the full run: at 5 Hz the
  force-plate angle, a double integral of the shear force, carries no white error to detect; low-pass
  torque noise does not change that, `docs/fitting.md`) or stop at a short delay (0.06-0.09 s) on a flat
  likelihood, short of the optimum (3 of the 31)."""),
]

nb = nbf.v4.new_notebook(
    cells=cells,
    metadata={"kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"}},
)
path = pathlib.Path(__file__).with_name("06_active_control.ipynb")
nbf.write(nb, path)
print(f"wrote {path}")
