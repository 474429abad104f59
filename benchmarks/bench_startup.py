"""Start-up benchmark: what a `pyfu` command costs before it does anything, next to torch's import.

    .venv/bin/python benchmarks/bench_startup.py [--repeats 5]

Runs ``python -c 'import torch'`` and the ``pyfu`` commands alternately (so drift in machine
load affects all alike) and prints the median wall times side by side, with each command's
excess over torch's import (goal for ``pyfu plugins list``: <= 0.3 s). Then the largest
imports of ``pyfu plugins list`` outside torch, from ``python -X importtime``.
"""

from __future__ import annotations

import argparse
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PYFU = [sys.executable, "-m", "pyfu_registry.cli"]
COMMANDS = {
    "python -c 'import torch'": [sys.executable, "-c", "import torch"],
    "pyfu plugins list": [*PYFU, "plugins", "list"],
    "pyfu plugins show irb": [*PYFU, "plugins", "show", "irb"],
    "pyfu recipe validate demo_cpu": [*PYFU, "recipe", "validate", str(REPO / "recipes" / "demo_cpu.yaml")],
    "pyfu graph demo_cpu": [*PYFU, "graph", str(REPO / "recipes" / "demo_cpu.yaml")],
}


def wall_time(command: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(command, check=True, capture_output=True, cwd=REPO)
    return time.perf_counter() - start


def largest_imports(command: list[str], count: int) -> list[tuple[float, str]]:
    """Cumulative import times (s) of top-level-ish modules outside torch, largest first."""
    done = subprocess.run([sys.executable, "-X", "importtime", *command[1:]], capture_output=True, text=True,
                          cwd=REPO, check=True)
    rows = []
    for line in done.stderr.splitlines():
        match = re.match(r"import time:\s+\d+ \|\s+(\d+) \|( *)(\S+)", line)
        if match and len(match.group(2)) <= 3 and not match.group(3).startswith(("torch", "numpy")):
            rows.append((int(match.group(1)) / 1e6, match.group(3)))
    return sorted(rows, reverse=True)[:count]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    times: dict[str, list[float]] = {name: [] for name in COMMANDS}
    for name, command in COMMANDS.items():
        wall_time(command)  # warm the file cache
    for _ in range(args.repeats):
        for name, command in COMMANDS.items():
            times[name].append(wall_time(command))
    torch_s = statistics.median(times["python -c 'import torch'"])
    print(f"{'command':<34}{'median':>10}{'minus torch':>14}")
    for name, values in times.items():
        median = statistics.median(values)
        print(f"{name:<34}{median:>9.2f}s{median - torch_s:>13.2f}s")
    print("\nlargest imports of `pyfu plugins list` outside torch (cumulative, s):")
    for seconds, module in largest_imports(COMMANDS["pyfu plugins list"], 10):
        print(f"  {seconds:7.3f}  {module}")


if __name__ == "__main__":
    main()
