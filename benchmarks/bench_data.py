"""Data timings (CPU): synthetic generation rate and data-loader throughput.

Run: ``.venv/bin/python benchmarks/bench_data.py [--demo-scans 40] [--full-scans 4] [--workers 2]``.
Prints scans/s of ``pyfu data synth`` at the demo resolution (32 x 512, image 96 x 320) and at full
HDL-64E resolution (64 x 2048, image 376 x 1241), single process and with ``--workers``, then the
fusion data set's samples/s through a DataLoader with 0 and with 2 workers.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader

from pyfu_registry.data.config import DataConfig
from pyfu_registry.data.datasets import build_dataset, collate
from pyfu_registry.data.synthetic import ScannerConfig, SynthConfig, write_dataset

DEMO = {"beams": 32, "columns": 512, "image_hw": (96, 320),
        "overlap": {"top": 0, "left": 197, "height": 20, "width": 118}}
FULL = {"beams": 64, "columns": 2048, "image_hw": (376, 1241),
        "overlap": {"top": 0, "left": 793, "height": 40, "width": 462}}


def generate(root: Path, res: dict, scans: int, workers: int) -> float:
    """Write ``scans`` scans of one sequence; returns scans/s."""
    config = SynthConfig(sequences=("00",), scans=scans, seed=0, image_hw=res["image_hw"],
                         scanner=ScannerConfig(beams=res["beams"], columns=res["columns"]))
    start = time.perf_counter()
    write_dataset(root, config, workers=workers)
    return scans / (time.perf_counter() - start)


def loader_rate(root: Path, res: dict, workers: int, batch_size: int, epochs: int = 2) -> float:
    """Fusion samples/s (with flip augmentation) through a DataLoader with ``workers`` workers."""
    config = DataConfig.model_validate({
        "dataset": "synthetic", "root": str(root), "train_sequences": ["00"],
        "range_image": {"height": res["beams"], "width": res["columns"], "fov_up_deg": 2.0, "fov_down_deg": -24.8},
        "camera_image": {"height": res["image_hw"][0], "width": res["image_hw"][1]},
        "overlap": res["overlap"],
    })
    dataset = build_dataset(config, "train", "fusion", {"flip": 0.5})
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=True, num_workers=workers, collate_fn=collate,
                        persistent_workers=workers > 0)
    next(iter(loader))  # start-up (worker processes) outside the timing
    count = 0
    start = time.perf_counter()
    for _ in range(epochs):
        for batch in loader:
            count += batch["range_image"].shape[0]
    return count / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demo-scans", type=int, default=40)
    parser.add_argument("--full-scans", type=int, default=4)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"CPU cores: {os.cpu_count()}, torch threads: {torch.get_num_threads()}")
    with tempfile.TemporaryDirectory() as tmp:
        for name, res, scans in (("demo", DEMO, args.demo_scans), ("full", FULL, args.full_scans)):
            label = f"{res['beams']}x{res['columns']}, image {res['image_hw'][0]}x{res['image_hw'][1]}"
            for workers in (1, args.workers):
                root = Path(tmp) / f"{name}_{workers}"
                rate = generate(root, res, scans, workers)
                print(f"synth {name:4s} ({label}): {rate:6.2f} scans/s  [{scans} scans, {workers} process(es)]")
            for workers in (0, 2):
                rate = loader_rate(Path(tmp) / f"{name}_1", res, workers, batch_size=4 if name == "demo" else 2)
                print(f"loader {name:4s} ({label}): {rate:6.1f} samples/s  [fusion + flip, {workers} workers]")


if __name__ == "__main__":
    main()
