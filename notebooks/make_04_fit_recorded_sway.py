"""Write ``04_fit_recorded_sway.ipynb`` (without outputs): ``python notebooks/make_04_fit_recorded_sway.py``."""

import pathlib

import nbformat as nbf

cells = [
    nbf.v4.new_markdown_cell("""# 04 — Fitting recorded quiet-stance sway (objective 3b)

Spontaneous sway cannot come from a passive model alone (it only decays), so we fit the
*stochastic* model of `fit.stochastic`: a white noise torque drives the model linearised about
upright, reduced exactly to its two slowest modes, observed with white measurement noise; the
likelihood comes from Kalman-filter innovations (`jax.lax.scan`), maximised by Fisher scoring.
See `docs/fitting.md` for the model, the choices and the results of the full run.

**Data (CC-BY 4.0, read from `../shared/data`, not part of this repository):**
* motion capture: BMClab "BMC" teaching repository (Marcos Duarte, Federal University of ABC),
  `data/postureData.txt` — quiet standing, 60 s at 100 Hz;
* force plates: dos Santos, Fukuchi, Fukuchi & Duarte (2017), "A data set with kinematic and
  ground reaction forces of human balance", PeerJ 5:e3626 (eyes open, rigid surface), as
  re-exported per limb by rikasd/zIP_poststroke.

With `STANCE_QUICK=1` (the tests) only the first force-plate subject is fitted."""),
    nbf.v4.new_code_cell("""import os, pathlib, glob
os.environ.setdefault("PJRT_NPROC", "1")  # no LAPACK deadlock: docs/troubleshooting.md
import numpy as np
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt

from stance_jax.cli._common import setup_compilation_cache
from stance_jax.io import read_trace
from fit import Nuisance, Scale, fit_trace, fit_batch
from fit.derived import passive_elastic_stiffness
from stance_jax.model import thesis_parameters
from stance_jax.model.anthropometry import body_of, subject_params

setup_compilation_cache()
QUICK = os.environ.get("STANCE_QUICK") == "1"
DATA = pathlib.Path.cwd().resolve().parent.parent / "shared" / "data"
assert DATA.is_dir(), f"real recordings not found at {DATA}"
RATE = 20.0  # Hz: resampled (anti-aliased) -- the sway lives below 2 Hz
FREE = [Scale("stiffness"), Scale("damping")]
# the readers low-pass the angle (8-10 Hz), so white measurement noise is not identifiable and
# runs to zero; bound it (and the damping) so the fit ends at a stated bound, not at log(0)
MEASUREMENT_NOISE = Nuisance("measurement_noise").bounded(1e-6, 1e-3)
BOUNDED = [Scale("stiffness"), Scale("damping").bounded(0.01, 1000.0), Nuisance("noise_torque"),
           MEASUREMENT_NOISE]


def subject_stiffness(trace):  # passive elastic stiffness (N m/rad) at scale 1, the subject's body
    return float(passive_elastic_stiffness(subject_params(thesis_parameters(), body_of(trace))))"""),
    nbf.v4.new_markdown_cell("""## Motion capture: both scales free

The sagittal angle of the centre of mass about the mean ankle centre; its mean (4.2 deg
forward lean) is removed before fitting.  First without bounds: the fit is reported as not
converged when a group runs off to zero or infinity."""),
    nbf.v4.new_code_cell("""mocap = read_trace(DATA / "mocap" / "bmc_posture_quiet_standing.csv", sample_rate=RATE)
unbounded = fit_trace(mocap, FREE, objective="stochastic")
print(unbounded.summary())
assert unbounded.converged or "ran off" in unbounded.message
free_fit = fit_trace(mocap, BOUNDED, objective="stochastic")
print(free_fit.summary())
assert free_fit.converged, free_fit.message
g = free_fit.goodness
print("measured power median %.2f Hz; model spectrum peak %.2f Hz" % (g["measured_power_median_Hz"], g["model_peak_Hz"]))
# the real sway is slow, the thesis model's sway mode is ~1 Hz
assert g["measured_power_median_Hz"] < 0.3
# to put power below 0.2 Hz the stiffness has to fall close to the gravitational (critical) stiffness
assert free_fit.estimates["stiffness_scale"] < 0.4"""),
    nbf.v4.new_markdown_cell("""## Motion capture: damping fixed at the thesis value

With damping held at 100 % and the measurement noise bounded to (1e-6, 1e-3) rad, the fit of
stiffness and noise intensity converges; its spectrum shows what the passive model can and
cannot do."""),
    nbf.v4.new_code_cell("""fixed = fit_trace(mocap, [Scale("stiffness"), Nuisance("noise_torque"), MEASUREMENT_NOISE],
                  objective="stochastic")
print(fixed.summary())
assert fixed.converged, fixed.message
lo, hi = fixed.interval("stiffness_scale")
print(f"stiffness scale {fixed.estimates['stiffness_scale']:.4f}, 2-sigma {lo:.4f}..{hi:.4f}")
assert fixed.estimates["stiffness_scale"] < 0.4
c = fixed.curves
fig, ax = plt.subplots(figsize=(6, 4))
ax.loglog(c["frequency_Hz"], c["measured_psd"], label="measured (Welch)")
ax.loglog(c["frequency_Hz"], c["model_psd"], label="model, damping 100 %")
ax.loglog(free_fit.curves["frequency_Hz"], free_fit.curves["model_psd"], "--", label="model, both free")
ax.set_xlabel("frequency (Hz)"); ax.set_ylabel("PSD (rad$^2$/Hz)"); ax.legend()
ax.set_title("BMClab quiet standing (CC-BY 4.0)")
plt.show()"""),
    nbf.v4.new_markdown_cell("""## Force plates: one vmapped batch

The angle is estimated from the horizontal force by zero-point-to-zero-point double
integration (`stance_jax.io.read_forceplate`); all recordings are fitted in one vmapped
optimisation, each on its subject's own body (`docs/subjects.md`): the mass from the plates'
vertical force, the height from `heights_m.tsv`, the CoM (0.55 - 0.039) H above the ankles.  The
critical stiffness scale, m g h over the passive elastic stiffness at scale 1, is that body's."""),
    nbf.v4.new_code_cell("""files = sorted(glob.glob(str(DATA / "forceplate" / "control_*_trial_*.tsv")))
if QUICK:
    files = files[:3]
traces = [read_trace(f, sample_rate=RATE) for f in files]
batch = fit_batch(traces, BOUNDED, objective="stochastic")
rows = []
for f, r in zip(files, batch):
    rows.append((pathlib.Path(f).stem, r.converged, r.estimates["stiffness_scale"], r.std_errors["stiffness_scale"],
                 r.estimates["damping_scale"], r.estimates["noise_torque"], r.goodness["measured_power_median_Hz"],
                 r.goodness["model_peak_Hz"], r.goodness["spectrum_log10_rms_ratio_below_1Hz"]))
    print("%-22s converged=%-5s k=%.4f +/- %.4f  c=%.3g  noise=%.3g N m s^0.5  median %.2f Hz  "
          "model peak %.2f Hz  misfit %.2f" % rows[-1])
assert all(r.converged or "ran off" in r.message or "cap" in r.message for r in batch)
k = np.array([row[2] for row in rows if row[1]])
assert len(k) >= 1 and np.all(k < 0.5)
# each fit's body is its subject's: m g h by hand from the reader's mass and height
for x, r in zip(traces, batch):
    m, H, b = x.metadata["mass_kg"], x.metadata["height_m"], r.options["body"]
    assert abs(b["mgh_Nm_per_rad"] - m * 9.81 * (0.55 - 0.039) * H) < 1e-9 * b["mgh_Nm_per_rad"]
    critical = b["mgh_Nm_per_rad"] / subject_stiffness(x)
    print("%-22s %.1f kg, %.2f m: m g h %.0f N m/rad, critical stiffness scale %.4f"
          % (pathlib.Path(x.source).stem, m, H, b["mgh_Nm_per_rad"], critical))
    # stationary sway needs a stable upright: the fitted stiffness above the critical one
    assert not r.converged or r.estimates["stiffness_scale"] > critical"""),
    nbf.v4.new_markdown_cell("""## Reading the results

* The thesis stiffness puts the sway resonance near 1 Hz; recorded sway has most of its power
  below 0.2 Hz.  The only way the passive model reaches that band is a stiffness barely above
  the gravitational stiffness (about 21 % of the thesis value on the thesis body; 15-22 % on the
  force-plate subjects' own bodies, whose passive stiffness is 4.6-6.5 m g h), i.e. a body that hardly resists
  gravity, with almost no damping — and even then the spectrum is a single resonance, not the
  broad, roughly 1/f² decay the recordings show.
* The small standard errors are conditional on the model being right; the spectrum misfit says
  it is not.  Active control (a neural feedback torque) is what the passive model lacks."""),
]

nb = nbf.v4.new_notebook(
    cells=cells,
    metadata={"kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"}},
)
path = pathlib.Path(__file__).with_name("04_fit_recorded_sway.ipynb")
nbf.write(nb, path)
print(f"wrote {path}")
