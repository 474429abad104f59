"""A study of 2 variants x 2 seeds (tiny recipes) on the local executor and on a Ray cluster, back to back.

Starts ``ray start --head --num-cpus 2`` on 127.0.0.1 (its own process group, stopped after),
runs the same study with ``--executor local`` and ``--executor ray --address ...`` (one thread
per run, ``--set train.threads=1``), and prints both wall times, their ratio, whether study.json's
metrics are identical run for run, and the machine's load (``uptime``) before and after.
The cluster's start is not in the Ray time (a team's cluster is already up).

Usage: ``.venv/bin/python benchmarks/bench_study_ray.py [--work DIR] [--fusion-iterations 400] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))

from ray_fixtures import local_ray_cluster  # noqa: E402
from study_fixtures import write_tiny_study  # noqa: E402
from train_fixtures import make_tiny_root  # noqa: E402


def uptime() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def run_study(study: Path, out: Path, *extra: str) -> float:
    env = dict(os.environ, OMP_NUM_THREADS="1", RAY_USAGE_STATS_ENABLED="0")
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "pyfu_registry.cli", "study", str(study), "--out", str(out),
                           "--set", "train.threads=1", *extra], env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"study {' '.join(extra) or 'local'} failed:\n{done.stderr[-4000:]}")
    return seconds


def metrics(out: Path) -> dict:
    record = json.loads((out / "study.json").read_text())
    return {(r["variant"], r["seed"]): (r["miou"], r["per_class"]) for r in record["runs"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, help="folder for data and outputs (default: a temporary one)")
    parser.add_argument("--fusion-iterations", type=int, default=400,
                        help="fusion iterations per run (default 400: enough work that Ray's fixed start-up is not all)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="bench-study-ray-"))
    root = work / "data" / "synthetic"
    if not root.is_dir():
        make_tiny_root(work / "data")
    study = write_tiny_study(work / "files", root, seeds=(0, 1), variants={"LF": {"recipe": "lf.yaml"}, "PyFu": {}})
    import yaml

    base = yaml.safe_load((work / "files" / "base.yaml").read_text())
    base["train"]["stages"][2]["iterations"] = args.fusion_iterations
    (work / "files" / "base.yaml").write_text(yaml.safe_dump(base, sort_keys=False))
    load_before = uptime()
    with local_ray_cluster(num_cpus=2) as address:
        tag = str(int(time.time()))
        local_s = run_study(study, work / f"local-{tag}")
        ray_s = run_study(study, work / f"ray-{tag}", "--executor", "ray", "--address", address)
    load_after = uptime()
    same = metrics(work / f"local-{tag}") == metrics(work / f"ray-{tag}")
    result = {"local_s": round(local_s, 1), "ray_s": round(ray_s, 1), "ratio": round(ray_s / local_s, 3),
              "identical_metrics": same, "load_before": load_before, "load_after": load_after}
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"study 2 variants x 2 seeds: local {local_s:.1f} s, ray (2-CPU cluster) {ray_s:.1f} s, "
              f"ray/local {ray_s / local_s:.2f}; study.json metrics identical run for run: {same}")
        print(f"load before: {load_before}\nload after:  {load_after}")


if __name__ == "__main__":
    main()
