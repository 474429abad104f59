"""Benchmark what a timm backbone adds to static validation: ``pyfu recipe validate`` of
demo_timm (timm_rv + timm_camera) vs demo_cpu (the small built-in backbones), each in a fresh
process (so timm's import is counted), and ``import timm`` alone; wall and CPU (user + sys) time,
medians of ``--runs``, side by side in one run.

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
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def run(code: str) -> tuple[float, float]:
    """Wall and CPU seconds of ``python -c code`` in a fresh process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, env=ENV, stdout=subprocess.DEVNULL)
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
    cases = {
        "import torch": "import torch",
        "import torch, timm": "import torch, timm",
        "validate demo_cpu": validate("demo_cpu.yaml"),
        "validate demo_timm": validate("demo_timm.yaml"),
    }
    print(f"load average at start: {os.getloadavg()[0]:.2f}")
    results = {name: [] for name in cases}
    for _ in range(args.runs):  # interleaved, so a change of load hits every case alike
        for name, code in cases.items():
            results[name].append(run(code))
    print(f"{'case':<22} {'wall s':>8} {'cpu s':>8}")
    for name, times in results.items():
        print(f"{name:<22} {statistics.median(w for w, _ in times):>8.2f} {statistics.median(c for _, c in times):>8.2f}")
    wall = {n: statistics.median(w for w, _ in t) for n, t in results.items()}
    cpu = {n: statistics.median(c for _, c in t) for n, t in results.items()}
    print(f"timm adds to validation: wall {wall['validate demo_timm'] - wall['validate demo_cpu']:.2f} s, "
          f"cpu {cpu['validate demo_timm'] - cpu['validate demo_cpu']:.2f} s "
          f"(of which importing timm: cpu {cpu['import torch, timm'] - cpu['import torch']:.2f} s)")
    print(f"load average at end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
