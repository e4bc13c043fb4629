"""The LAPACK deadlock of jaxlib 0.10 with and without ``PJRT_NPROC=1`` (docs/troubleshooting.md).

    python benchmarks/xla_hang.py [--runs 3] [--variant stance-vmap] [--out FILE]

Runs ``tests/xla_hang_reproducer.py`` (JAX's defaults otherwise) alternately with
``--pjrt-nproc 1`` and without it.  A run whose CPU time does not grow over ``--still-s`` seconds
is a deadlock (a computing process always gains CPU time) and is killed; one past ``--timeout-s``
that still computes is slow.  Then a lone batched LU, both ways: the CPU seconds of XLA's pool
threads (``tf_XLAEigen``), from the reproducer's last line.  Writes one JSON file.
"""

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

HERE = pathlib.Path(__file__).resolve().parent
REPRODUCER = HERE.parent / "tests" / "xla_hang_reproducer.py"


def cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as stat:
        fields = stat.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def one_run(args: list[str], timeout_s: float, still_s: float) -> dict:
    """Outcome (done / deadlock / slow / failed), wall and CPU seconds, last output line."""
    with tempfile.TemporaryFile("w+") as out:
        start = time.perf_counter()
        proc = subprocess.Popen(
            [sys.executable, str(REPRODUCER), *args],
            stdout=out,
            stderr=subprocess.STDOUT,
            text=True,
        )
        outcome, last_cpu, last_change = None, 0.0, time.perf_counter()
        while proc.poll() is None:
            time.sleep(1.0)
            try:
                now_cpu = cpu_s(proc.pid)
            except OSError:
                continue
            if now_cpu > last_cpu:
                last_cpu, last_change = now_cpu, time.perf_counter()
            if time.perf_counter() - last_change > still_s:
                outcome = "deadlock"
            elif time.perf_counter() - start > timeout_s:
                outcome = "slow"
            if outcome:
                proc.kill()
                proc.wait()
                break
        wall = time.perf_counter() - start
        out.seek(0)
        lines = out.read().splitlines()
    if outcome is None:
        outcome = "done" if proc.returncode == 0 else "failed"
    return dict(
        outcome=outcome,
        wall_s=round(wall, 1),
        cpu_s=round(last_cpu, 1),
        last_line=(lines or [""])[-1],
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3, help="runs each way")
    parser.add_argument("--variant", default="stance-vmap")
    parser.add_argument("--timeout-s", type=float, default=400.0)
    parser.add_argument("--still-s", type=float, default=20.0)
    parser.add_argument("--out", type=pathlib.Path, default=HERE / "xla_hang.json")
    args = parser.parse_args(argv)
    ways = {"PJRT_NPROC=1": ["--pjrt-nproc", "1"], "default": []}
    results = {
        "variant": args.variant,
        "started": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "load_average_start": os.getloadavg(),
        "cpus": os.cpu_count(),
        "runs": {w: [] for w in ways},
    }
    for i in range(args.runs):
        for way in ways if i % 2 == 0 else reversed(list(ways)):
            r = one_run(
                ["--variant", args.variant, "--config", "default", *ways[way]],
                args.timeout_s,
                args.still_s,
            )
            results["runs"][way].append(r)
            print(f"{way}: {r}", file=sys.stderr, flush=True)
    lu = [
        "--variant",
        "lu",
        "--config",
        "default",
        "--batch",
        "4096",
        "--size",
        "18",
        "--rounds",
        "50",
        "--repeats",
        "3",
    ]
    results["lu"] = {
        way: one_run(lu + flags, args.timeout_s, args.still_s) for way, flags in ways.items()
    }
    outcomes = ("done", "deadlock", "slow", "failed")
    results["counts"] = {
        w: {o: sum(r["outcome"] == o for r in rs) for o in outcomes}
        for w, rs in results["runs"].items()
    }
    results["load_average_end"] = os.getloadavg()
    results["finished"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    args.out.write_text(json.dumps(results, indent=1) + "\n")
    print(json.dumps(results["counts"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
