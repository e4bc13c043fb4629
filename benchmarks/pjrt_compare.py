"""Every case of benchmarks/run.py with one thread in XLA's CPU pool and with JAX's default.

    python benchmarks/pjrt_compare.py [--full] [--threads 2]

``PJRT_NPROC=1`` (what the benchmarks, the ``stance`` command and the tests now set) against
``PJRT_NPROC=<threads>`` (default: the cores this process may use, which is JAX's own choice).
The cases run in separate processes, paired: each case (sim and sweep together) once each way, the
order alternating from case to case, so both sides of a ratio see about the same machine load.
Writes ``benchmarks/pjrt_nproc[_quick].json`` (both sides' results and headlines, and the ratio
1-thread / default of every headline number) and, once every case ran, merges the 1-thread side
into ``benchmarks/results[_quick].json``, as one run of run.py would write it.  ``--folder`` keeps
each case's results (a run resumed there skips what it finds); ``--merge-only`` compares the cases
found there.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

HERE = pathlib.Path(__file__).resolve().parent
UNITS = (
    ("sim", "sweep"),
    ("grad",),
    ("startup",),
    ("bigsweep",),
    ("fit",),
    ("multiprocess",),
    ("memory",),
    ("batchfit",),
)


def run_unit(cases, nproc: str, quick: bool, folder: pathlib.Path) -> dict:
    out = folder / f"{'_'.join(cases)}_{nproc}.json"
    if out.exists():  # a run resumed with --folder
        return json.loads(out.read_text())
    env = dict(os.environ, PJRT_NPROC=nproc)
    cmd = [
        sys.executable,
        str(HERE / "run.py"),
        "--cases",
        ",".join(cases),
        "--out",
        str(out),
        "--json",
    ]
    start = time.perf_counter()
    proc = subprocess.run(
        cmd + (["--quick"] if quick else []), env=env, capture_output=True, text=True
    )
    wall = time.perf_counter() - start
    print(
        f"{','.join(cases)} PJRT_NPROC={nproc}: exit {proc.returncode}, {wall:.0f} s, load "
        f"{os.getloadavg()[0]:.1f}: {proc.stdout.strip().splitlines()[-1:]}",
        file=sys.stderr,
        flush=True,
    )
    if not out.exists():
        failure = f"run.py exit {proc.returncode}: {proc.stderr[-500:]}"
        return {"errors": {c: failure for c in cases}}
    return json.loads(out.read_text()) | {"wall_s": wall}


def merge(parts: list[dict]) -> dict:
    """One results dict from the cases' runs, as run.py writes it."""
    import run

    first = parts[0]
    results = {"machine": first["machine"], "quick": first["quick"], "cases": [], "errors": {}}
    for part in parts:
        results["cases"] += part.get("cases", [])
        results["errors"].update(part.get("errors", {}))
        results.update({c: part[c] for c in part.get("cases", []) if c in part})
    results["total_s"] = sum(p.get("total_s", 0.0) for p in parts)
    results["load_average_end"] = parts[-1].get("load_average_end", os.getloadavg())
    results["finished"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    results["load_average_starts"] = [
        p["machine"]["load_average_start"][0] for p in parts if "machine" in p
    ]
    results["headline"] = run.headline(results)
    return results


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--full", action="store_true", help="run.py's full lists (default: --quick)"
    )
    parser.add_argument(
        "--threads", default=str(len(os.sched_getaffinity(0))), help="the other side's PJRT_NPROC"
    )
    parser.add_argument(
        "--folder",
        type=pathlib.Path,
        default=None,
        help="where each case's results go (default: a new temporary folder); "
        "cases found there are not run again",
    )
    parser.add_argument(
        "--merge-only",
        action="store_true",
        help="run nothing: merge the cases in --folder that ran both ways",
    )
    args = parser.parse_args(argv)
    quick = not args.full
    sides = ("1", args.threads)
    runs = {n: [] for n in sides}
    folder = args.folder or pathlib.Path(tempfile.mkdtemp(prefix="pjrt_compare_"))
    folder.mkdir(parents=True, exist_ok=True)
    print(f"pjrt_compare: cases' results in {folder}", file=sys.stderr, flush=True)
    for i, cases in enumerate(UNITS):
        files = [folder / f"{'_'.join(cases)}_{n}.json" for n in sides]
        if args.merge_only and not all(f.exists() for f in files):
            continue
        for nproc in sides if i % 2 == 0 else sides[::-1]:
            runs[nproc].append(run_unit(cases, nproc, quick, folder))
    sys.path.insert(0, str(HERE))
    import run

    merged = {n: merge(rs) for n, rs in runs.items()}
    one, other = (merged[n]["headline"] for n in sides)
    number = (int, float)
    ratios = {
        k: round(one[k] / other[k], 3)
        for k in one
        if isinstance(one[k], number) and isinstance(other.get(k), number) and other[k]
    }
    suffix = "_quick" if quick else ""
    report = {
        "quick": quick,
        "sides": [f"PJRT_NPROC={n}" for n in sides],
        "finished": merged["1"]["finished"],
        "headline": {f"PJRT_NPROC={n}": merged[n]["headline"] for n in sides},
        "ratio_one_thread_over_default": ratios,
        "load_average_starts": {f"PJRT_NPROC={n}": merged[n]["load_average_starts"] for n in sides},
        "results": {f"PJRT_NPROC={n}": merged[n] for n in sides},
    }
    text = json.dumps(report, indent=1, default=run._jsonable)
    (HERE / f"pjrt_nproc{suffix}.json").write_text(text + "\n")
    if len(runs["1"]) == len(UNITS):  # every case: a whole run of run.py
        out = HERE / f"results{suffix}.json"
        out.write_text(json.dumps(merged["1"], indent=1, default=run._jsonable) + "\n")
        if quick:
            out.with_suffix(".md").write_text(run.markdown(merged["1"]) + "\n")
    print(json.dumps(ratios))
    return 1 if any(merged[n]["errors"] for n in sides) else 0


if __name__ == "__main__":
    sys.exit(main())
