"""Benchmark what a timm backbone adds to static validation: ``pyfu recipe validate`` of
demo_timm (timm_rv + timm_camera) vs demo_cpu (the small built-in backbones), each in a fresh
process (so timm's import is counted) with an empty spec cache (cold: the first validation on a
machine) and a filled one (warm: every later one), and ``import timm`` alone; wall and CPU
(user + sys) time, medians of ``--runs``, side by side in one run.

    .venv/bin/python benchmarks/bench_timm.py [--runs 3]

CPU time is the steadier figure on a shared machine; the load average is printed at start and end.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def run(code: str, cache: str) -> tuple[float, float]:
    """Wall and CPU seconds of ``python -c code`` in a fresh process with the spec cache at ``cache``."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, env={**ENV, "PYFU_CACHE_DIR": cache},
                   stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def validate(recipe: str) -> str:
    return (f"from pyfu_registry.cli.main import main; import sys; "
            f"sys.exit(main(['recipe', 'validate', {str(ROOT / 'recipes' / recipe)!r}]))")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    args = parser.parse_args()
    # "cold": an empty spec cache (the first validation on a machine: timm imported, taps derived);
    # "warm": the cache the cold run wrote (every later validation: timm not imported).
    cases = {
        "import torch": ("import torch", ""),
        "import torch, timm": ("import torch, timm", ""),
        "validate demo_cpu": (validate("demo_cpu.yaml"), ""),
        "validate demo_timm cold": (validate("demo_timm.yaml"), "cold"),
        "validate demo_timm warm": (validate("demo_timm.yaml"), "warm"),
    }
    print(f"load average at start: {os.getloadavg()[0]:.2f}")
    results = {name: [] for name in cases}
    with tempfile.TemporaryDirectory() as tmp:
        run(cases["validate demo_timm warm"][0], str(Path(tmp) / "warm"))  # fills the warm cache, untimed
        for run_index in range(args.runs):  # interleaved, so a change of load hits every case alike
            for name, (code, cache) in cases.items():
                folder = "" if not cache else str(Path(tmp) / (f"cold{run_index}" if cache == "cold" else "warm"))
                results[name].append(run(code, folder))
    print(f"{'case':<22} {'wall s':>8} {'cpu s':>8}")
    for name, times in results.items():
        print(f"{name:<22} {statistics.median(w for w, _ in times):>8.2f} {statistics.median(c for _, c in times):>8.2f}")
    wall = {n: statistics.median(w for w, _ in t) for n, t in results.items()}
    cpu = {n: statistics.median(c for _, c in t) for n, t in results.items()}
    for state in ("cold", "warm"):
        name = f"validate demo_timm {state}"
        print(f"timm adds to validation, {state} spec cache: wall {wall[name] - wall['validate demo_cpu']:.2f} s, "
              f"cpu {cpu[name] - cpu['validate demo_cpu']:.2f} s")
    print(f"(importing timm alone: cpu {cpu['import torch, timm'] - cpu['import torch']:.2f} s)")
    print(f"load average at end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
