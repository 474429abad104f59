"""Data timings (CPU): synthetic generation rate and data-loader throughput.

Run: ``.venv/bin/python benchmarks/bench_data.py [--demo-scans 40] [--full-scans 4] [--workers 2]
[--data ROOT]``.
Prints scans/s of ``pyfu data synth`` at the demo resolution (32 x 512, image 96 x 320) and at full
HDL-64E resolution (64 x 2048, image 376 x 1241), single process and with ``--workers``, then the
fusion data set's samples/s through a DataLoader with 0 and with 2 workers, and, at full size, the
time of each stage of one training sample (fusion + flip, batch 2) in the main process, with the
cost of handing a batch to the main process (pickled as a DataLoader worker does) both for
ordinary tensors and for the shared-memory tensors the workers' collate now allocates.
"""

from __future__ import annotations

import argparse
import io
import os
import statistics
import tempfile
import time
from multiprocessing.reduction import ForkingPickler
from pathlib import Path

import torch
from torch.utils.data import DataLoader

from pyfu_registry.data.config import DataConfig
from pyfu_registry.data.datasets import build_dataset, collate, record_stage_times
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


def _config(root: Path, res: dict) -> DataConfig:
    return DataConfig.model_validate({
        "dataset": "synthetic", "root": str(root), "train_sequences": ["00"],
        "range_image": {"height": res["beams"], "width": res["columns"], "fov_up_deg": 2.0, "fov_down_deg": -24.8},
        "camera_image": {"height": res["image_hw"][0], "width": res["image_hw"][1]},
        "overlap": res["overlap"],
    })


def loader_rate(root: Path, res: dict, workers: int, batch_size: int, epochs: int = 2) -> float:
    """Fusion samples/s (with flip augmentation) through a DataLoader with ``workers`` workers."""
    dataset = build_dataset(_config(root, res), "train", "fusion", {"flip": 0.5})
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=True, num_workers=workers, collate_fn=collate,
                        persistent_workers=workers > 0)
    next(iter(loader))  # start-up (worker processes) outside the timing
    count = 0
    start = time.perf_counter()
    for _ in range(epochs):
        for batch in loader:
            count += batch["range_image"].shape[0]
    return count / (time.perf_counter() - start)


def _handover_seconds(batch: dict, shared: bool) -> float:
    """Pickle a batch as a worker's result queue does and unpickle it (the inter-process transfer);
    ordinary tensors are first copied into shared memory by torch's reducer, shared ones are not."""
    if shared:
        batch = {k: v.share_memory_() if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
    start = time.perf_counter()
    buffer = io.BytesIO()
    ForkingPickler(buffer).dump(batch)
    ForkingPickler.loads(buffer.getvalue())
    return time.perf_counter() - start


def stage_profile(root: Path, res: dict, batches: int, batch_size: int = 2) -> list[tuple[str, float]]:
    """Median ms per sample of each stage of a training sample (fusion + flip), main process."""
    dataset = build_dataset(_config(root, res), "train", "fusion", {"flip": 0.5})
    collate([dataset[0]])  # warm-up
    per_batch: dict[str, list[float]] = {}
    for b in range(batches):
        indices = [(b * batch_size + i) % len(dataset) for i in range(batch_size)]
        start = time.perf_counter()
        with record_stage_times() as times:
            batch = collate([dataset[i] for i in indices])
        times["total (sample + collate)"] = time.perf_counter() - start
        times["hand-over to main process, ordinary tensors"] = _handover_seconds(collate([dataset[indices[0]]]), False)
        times["hand-over to main process, shared-memory tensors"] = _handover_seconds(batch, True)
        for name, seconds in times.items():
            per_batch.setdefault(name, []).append(seconds)
    sample_batch = {"hand-over to main process, ordinary tensors": 1}
    return [(name, 1000 * statistics.median(v) / (sample_batch.get(name, batch_size)))
            for name, v in per_batch.items()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demo-scans", type=int, default=40)
    parser.add_argument("--full-scans", type=int, default=4)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--profile-batches", type=int, default=5, help="batches timed for the stage profile")
    parser.add_argument("--data", type=Path, metavar="ROOT",
                        help="skip generation: loader rates and profile on this full-size synthetic set (sequence 00)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"CPU cores: {os.cpu_count()}, torch threads: {torch.get_num_threads()}")
    if args.data is not None:  # loader only, on an existing full-size synthetic set
        for workers in (0, 2):
            rate = loader_rate(args.data, FULL, workers, batch_size=2)
            print(f"loader full ({args.data}): {rate:6.1f} samples/s  [fusion + flip, {workers} workers]")
        print_profile(stage_profile(args.data, FULL, args.profile_batches), args.profile_batches)
        return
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
        print_profile(stage_profile(Path(tmp) / "full_1", FULL, args.profile_batches), args.profile_batches)


def print_profile(rows: list[tuple[str, float]], batches: int) -> None:
    width = max(len(n) for n, _ in rows)
    print(f"one full-size training sample (fusion + flip), main process, median of {batches} batches of 2:")
    for stage, ms in rows:
        print(f"  {stage:<{width}}  {ms:8.2f} ms/sample")


if __name__ == "__main__":
    main()
