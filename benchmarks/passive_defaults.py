"""The default passive stochastic fit of every shared recording (``stance fit TRIAL --objective
stochastic``: free stiffness_scale and damping_scale on the subject's body, the reader's
measurement model): converged, or the wrong model by :func:`fit.model_check.verdict` (the active
check on the same samples).  The force-plate trials run as one vmapped batch, the motion-capture
trial alone (its likelihood rate differs); then the trials that did not converge get the active
check as one batch.  Writes ``benchmarks/passive_defaults.json``; the table of docs/fitting.md.

    python benchmarks/passive_defaults.py            # fits (minutes)
    python benchmarks/passive_defaults.py --report   # the table again

Data: CC-BY 4.0 -- BMClab "BMC" teaching repository (M. Duarte, UFABC), and dos Santos, Fukuchi,
Fukuchi & Duarte (2017), PeerJ 5:e3626, as re-exported by rikasd/zIP_poststroke.
"""

from __future__ import annotations

import os

os.environ.setdefault("PJRT_NPROC", "1")  # no LAPACK deadlock: docs/troubleshooting.md

import argparse
import collections
import json
import pathlib
import platform
import sys
import time

import jax

from real_recordings import recordings

HERE = pathlib.Path(__file__).resolve().parent
OUT = HERE / "passive_defaults.json"


def passive_fits(traces) -> list:
    """The command line's default passive fit of each trace, a batch per reader format."""
    import fit

    free = [fit.Scale("stiffness"), fit.Scale("damping")]
    by_format = collections.defaultdict(list)
    for i, trace in enumerate(traces):
        by_format[trace.metadata.get("format")].append(i)
    results = [None] * len(traces)
    for indices in by_format.values():
        batch = fit.fit_batch([traces[i] for i in indices], free, "stochastic")
        for i, result in zip(indices, batch):
            results[i] = result
    return results


def active_checks(traces, passive) -> dict:
    """:func:`fit.model_check.verdict` of each trace whose passive fit did not converge."""
    import fit
    from fit.model_check import ACTIVE_CHECK_FREE, verdict

    failed = [i for i, r in enumerate(passive) if not r.converged]
    if not failed:
        return {}
    active = fit.fit_batch(
        [traces[i] for i in failed], list(ACTIVE_CHECK_FREE), "stochastic", compare=True
    )
    return {i: verdict(passive[i], a) for i, a in zip(failed, active)}


def row(trace, result, check) -> dict:
    out = {
        "trial": pathlib.Path(trace.source).stem,
        "passive_converged": result.converged,
        "passive_message": result.message,
        "stiffness_scale": result.estimates["stiffness_scale"],
        "measurement_noise": result.estimates["measurement_noise"],
        "noise_torque": result.estimates["noise_torque"],
    }
    if check is not None:
        out |= {k: check[k] for k in ("verdict", "active_converged", "delta_aic", "delta_bic")}
    return out


def markdown(rows: list[dict]) -> str:
    lines = [
        "| trial | passive fit | stiffness_scale | verdict | active check converged | dAIC |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        passive = "converged" if r["passive_converged"] else r["passive_message"].split(" (")[0]
        check = (
            [r["verdict"], "yes" if r["active_converged"] else "**no**", f"{r['delta_aic']:.1f}"]
            if "verdict" in r
            else ["converged", "", ""]
        )
        lines.append(
            "| " + " | ".join([r["trial"], passive, f"{r['stiffness_scale']:.3g}", *check]) + " |"
        )
    return "\n".join(lines)


def summary(rows: list[dict]) -> dict:
    return {
        "recordings": len(rows),
        "passive_converged": sum(r["passive_converged"] for r in rows),
        "wrong_model": sum(r.get("verdict") == "wrong model" for r in rows),
        "undecided": sum(r.get("verdict") == "undecided" for r in rows),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--report", action="store_true", help="print the stored table")
    args = parser.parse_args()
    if args.report:
        rows = json.loads(OUT.read_text())["trials"]
    else:
        jax.config.update("jax_enable_x64", True)
        traces = recordings()
        start = time.perf_counter()
        passive = passive_fits(traces)
        checks = active_checks(traces, passive)
        wall = time.perf_counter() - start
        rows = [row(t, r, checks.get(i)) for i, (t, r) in enumerate(zip(traces, passive))]
        out = {
            "machine": f"{platform.machine()}, {os.cpu_count()} cores",
            "wall_s": wall,
            "summary": summary(rows),
            "trials": rows,
        }
        OUT.write_text(json.dumps(out, indent=1, default=lambda x: x.tolist()) + "\n")
    print(markdown(rows))
    print(json.dumps(summary(rows)))
    if summary(rows)["undecided"]:
        sys.exit(1)


if __name__ == "__main__":
    main()
