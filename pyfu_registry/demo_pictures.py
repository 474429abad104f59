"""The demo's pictures: per scan, the camera image and the overlap crop of the range view as
ground truth, lidar-only and fused prediction, each titled, with a legend of the class colours."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .inference import ScanPrediction
from .outputs import save_figure
from .specs import Crop

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


def camera_rgb(scan: ScanPrediction) -> np.ndarray | None:
    """The scan's camera image as RGB floats in [0, 1] (the loader normalises it ImageNet-style)."""
    if "camera_image" not in scan.batch:
        return None
    image = scan.batch["camera_image"][scan.batch_index].permute(1, 2, 0).numpy() * IMAGENET_STD + IMAGENET_MEAN
    return np.clip(image, 0.0, 1.0)


def comparison_figure(scan: ScanPrediction, labels: Any, crop: Crop, out_path: Path, *, title: str,
                      fused_label: str = "PyFu (fused)") -> Path:
    """Write one PNG: camera image, then ground truth / lidar only / fused on the overlap crop.

    ``labels`` is the data set's label configuration (class names and RGB colours); the legend lists
    the classes that appear in any of the three panels, ignore (unlabelled, black) included.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    window = (slice(crop.top, crop.top + crop.height), slice(crop.left, crop.left + crop.width))
    gt = scan.batch["range_labels"][scan.batch_index].numpy()[window]
    panels = [("ground truth (range view, overlap crop)", gt),
              ("lidar only: the lidar backbone's own prediction", scan.lidar_rv.numpy()[window])]
    if scan.fused_rv is not None:
        panels.append((f"{fused_label}: lidar + camera", scan.fused_rv.numpy()[window]))
    image = camera_rgb(scan)
    rows = len(panels) + (image is not None)
    fig, axes = plt.subplots(rows, 1, figsize=(10, 1.9 * rows + 0.6), squeeze=False)
    axes = [a[0] for a in axes]
    if image is not None:
        axes[0].imshow(image)
        axes[0].set_title("camera image")
        axes = axes[1:]
    for ax, (name, ids) in zip(axes, panels):
        ax.imshow(labels.colourise(ids), aspect="auto", interpolation="nearest")
        ax.set_title(name)
    for ax in fig.axes:
        ax.set_xticks([])
        ax.set_yticks([])
    present = sorted(set(np.unique(np.concatenate([ids.ravel() for _, ids in panels])).tolist()))
    handles = [Patch(facecolor=labels.colours_rgb[c] / 255.0, edgecolor="black", linewidth=0.3,
                     label="unlabelled" if c == 0 else labels.class_names[c]) for c in present]
    fig.legend(handles=handles, loc="center right", fontsize=8, title="classes", frameon=False)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0, 0.83, 0.97))
    return save_figure(fig, out_path, "picture", dpi=100)


def write_comparisons(recipe: Any, checkpoint: str, out_dir: Path, *, count: int, batch_size: int = 4) -> list[Path]:
    """Comparison pictures of the first ``count`` validation scans of a fused checkpoint."""
    from .data.label_config import DATASET_LABEL_CONFIG, load_label_config
    from .inference import evaluation_loader, load_trained_model, predict_scans
    from .train.data_feed import DataSource
    from .train.distributed import resolve_device

    device = resolve_device(recipe.train.device)
    loaded = load_trained_model(recipe, checkpoint, device)
    crop = recipe.data.overlap.crop()
    labels = load_label_config(recipe.data.label_config or DATASET_LABEL_CONFIG[recipe.data.dataset])
    loader = evaluation_loader(recipe, "valid", "fusion", DataSource.default(), batch_size)
    written = []
    batches = -(-count // batch_size)
    for scan in predict_scans(loaded, loader, crop, recipe.model.num_classes, device=device, max_batches=batches):
        if len(written) >= count:
            break
        sequence, frame = str(scan.meta.get("sequence", "")), scan.meta.get("frame", len(written))
        name = f"scan_{sequence}_{int(frame):06d}.png"
        written.append(comparison_figure(scan, labels, crop, out_dir / name,
                                         title=f"validation scan {sequence}/{int(frame):06d}"))
    return written
