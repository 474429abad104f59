"""Pictures of predicted scans (``pyfu predict --pictures`` and the demo): per scan, the camera
image with the overlap crop marked and the fused labels drawn where the crop's points project,
then ground truth, lidar-only and fused prediction on the range view, each row titled and
labelled, with a legend of the class colours (:mod:`.palette`: distinct colours)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .inference import ScanPrediction
from .palette import colourise, picture_colours
from .specs import Crop
from .outputs import save_figure

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)
#: The colour of the overlap crop's outline on the camera image and the range view.
CROP_COLOUR = "yellow"


def camera_rgb(scan: ScanPrediction) -> np.ndarray | None:
    """The scan's camera image as RGB floats in [0, 1] (the loader normalises it ImageNet-style)."""
    if "camera_image" not in scan.batch:
        return None
    image = scan.batch["camera_image"][scan.batch_index].permute(1, 2, 0).numpy() * IMAGENET_STD + IMAGENET_MEAN
    return np.clip(image, 0.0, 1.0)


def crop_in_camera(scan: ScanPrediction) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Camera pixel columns and rows of the overlap crop's range pixels that project into the
    image, and the mask of those pixels on the crop grid; None without a mapping."""
    if "mapping" not in scan.batch or "camera_image" not in scan.batch:
        return None
    mapping = scan.batch["mapping"][scan.batch_index].numpy()
    height, width = scan.batch["camera_image"].shape[-2:]
    valid = mapping[2] > 0.5
    cols = (mapping[0] + 1) * width / 2 - 0.5
    rows = (mapping[1] + 1) * height / 2 - 0.5
    return cols, rows, valid


def crop_outline(cols: np.ndarray, rows: np.ndarray, valid: np.ndarray) -> np.ndarray | None:
    """A closed polygon (``N x 2``: column, row) around the crop's projected pixels: per crop
    column its topmost and bottommost projected pixel, along the top, then back along the bottom."""
    top, bottom = [], []
    for j in range(valid.shape[1]):
        hit = np.flatnonzero(valid[:, j])
        if hit.size:
            top.append((cols[hit[0], j], rows[hit[0], j]))
            bottom.append((cols[hit[-1], j], rows[hit[-1], j]))
    if len(top) < 2:
        return None
    ring = top + bottom[::-1]
    return np.array([*ring, ring[0]])


def _overlay(image: np.ndarray, cols: np.ndarray, rows: np.ndarray, valid: np.ndarray, colours: np.ndarray) -> np.ndarray:
    """``image`` with 2 x 2-pixel dots of ``colours`` where the crop's pixels project."""
    out = image.copy()
    height, width = image.shape[:2]
    c = np.clip(np.round(cols[valid]).astype(int), 0, width - 1)
    r = np.clip(np.round(rows[valid]).astype(int), 0, height - 1)
    for dr in (0, 1):
        for dc in (0, 1):
            out[np.clip(r + dr, 0, height - 1), np.clip(c + dc, 0, width - 1)] = colours[valid] / 255.0
    return out


def scan_figure(scan: ScanPrediction, labels: Any, crop: Crop, out_path: Path, *, title: str,
                fused_label: str = "PyFu (fused)", full_range_view: bool = False) -> Path:
    """Write one PNG of ``scan`` (see the module docstring). ``full_range_view`` shows the whole
    range view with the crop outlined (``pyfu predict``: the lidar fallback outside it); otherwise
    the overlap crop only (the demo: where fused and lidar-only are compared)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch, Rectangle

    window = (slice(None), slice(None)) if full_range_view else \
        (slice(crop.top, crop.top + crop.height), slice(crop.left, crop.left + crop.width))
    where = "full range view" if full_range_view else "range view, overlap crop"
    gt = scan.batch["range_labels"][scan.batch_index].numpy()
    panels = [("ground truth", f"ground truth ({where})", gt[window]),
              ("lidar only", f"lidar only: the lidar backbone's own prediction ({where})", scan.lidar_rv.numpy()[window])]
    if scan.fused_rv is not None:
        inside = "lidar fallback outside the crop" if full_range_view else "lidar + camera"
        panels.append(("fused", f"{fused_label}: {inside} ({where})", scan.fused_rv.numpy()[window]))
    image = camera_rgb(scan)
    projected = crop_in_camera(scan)
    has_camera = image is not None and projected is not None
    rows = len(panels) + has_camera
    heights = ([2.2] if has_camera else []) + [1.5] * len(panels)
    fig = plt.figure(figsize=(11, sum(heights) + 1.0))
    grid = fig.add_gridspec(rows, 2, height_ratios=heights, left=0.08, right=0.80, top=0.90, bottom=0.03,
                            hspace=0.55, wspace=0.05)
    shown = [ids for _, _, ids in panels]
    if has_camera:
        cols, rws, valid = projected
        outline = crop_outline(cols, rws, valid)
        crop_pred = (scan.fused_rv if scan.fused_rv is not None else scan.lidar_rv).numpy()[
            crop.top:crop.top + crop.height, crop.left:crop.left + crop.width]
        shown.append(crop_pred[valid])
        left, right = fig.add_subplot(grid[0, 0]), fig.add_subplot(grid[0, 1])
        left.imshow(image)
        left.set_title("camera image; dashed: the overlap crop", fontsize=9)
        right.imshow(_overlay(image, cols, rws, valid, colourise(labels, crop_pred)))
        right.set_title(f"{'fused' if scan.fused_rv is not None else 'lidar-only'} labels of the crop's points",
                        fontsize=9)
        left.set_ylabel("camera", fontsize=9)
        for ax in (left, right):
            if outline is not None:
                ax.plot(outline[:, 0], outline[:, 1], "--", color=CROP_COLOUR, linewidth=1.2)
            ax.set_xlim(-0.5, image.shape[1] - 0.5)
            ax.set_ylim(image.shape[0] - 0.5, -0.5)
    for row, (short, long, ids) in enumerate(panels, start=int(has_camera)):
        ax = fig.add_subplot(grid[row, :])
        ax.imshow(colourise(labels, ids), aspect="auto", interpolation="nearest")
        ax.set_title(long, fontsize=9)
        ax.set_ylabel(short, fontsize=9)
        if full_range_view:
            ax.add_patch(Rectangle((crop.left - 0.5, crop.top - 0.5), crop.width, crop.height, fill=False,
                                   edgecolor=CROP_COLOUR, linestyle="--", linewidth=1.2))
    for ax in fig.axes:
        ax.set_xticks([])
        ax.set_yticks([])
    present = sorted(set(np.unique(np.concatenate([ids.ravel() for ids in shown])).tolist()))
    colours = picture_colours(labels)
    handles = [Patch(facecolor=colours[c] / 255.0, edgecolor="black", linewidth=0.3,
                     label="unlabelled" if c == 0 else labels.class_names[c]) for c in present]
    handles.append(Patch(facecolor="none", edgecolor=CROP_COLOUR, linestyle="--", label="overlap crop"))
    fig.legend(handles=handles, loc="center left", bbox_to_anchor=(0.81, 0.5), fontsize=8, title="classes",
               frameon=False)
    fig.suptitle(title, fontsize=11)
    return save_figure(fig, out_path, "picture", dpi=100)


def spread_indices(total: int, count: int) -> list[int]:
    """``count`` scan indices spread evenly over ``0 .. total - 1`` (first and last included)."""
    if total <= 0 or count <= 0:
        return []
    if count >= total:
        return list(range(total))
    return sorted({int(round(i * (total - 1) / (count - 1))) for i in range(count)} if count > 1 else {0})


def scan_name(scan: ScanPrediction, fallback: int) -> tuple[str, int]:
    """The scan's sequence and frame number (its position when the loader gives none)."""
    return str(scan.meta.get("sequence", "")), int(scan.meta.get("frame", fallback))


def write_comparisons(recipe: Any, checkpoint: str, out_dir: Path, *, count: int, batch_size: int = 4,
                      progress: bool = False) -> list[Path]:
    """Pictures of ``count`` validation scans spread over the split, of a fused checkpoint."""
    from torch.utils.data import DataLoader, Subset

    from .data.label_config import DATASET_LABEL_CONFIG, load_label_config
    from .inference import evaluation_loader, load_trained_model, predict_scans
    from .status_lines import scan_progress
    from .train.data_feed import DataSource
    from .train.distributed import resolve_device

    device = resolve_device(recipe.train.device)
    loaded = load_trained_model(recipe, checkpoint, device)
    crop = recipe.data.overlap.crop()
    labels = load_label_config(recipe.data.label_config or DATASET_LABEL_CONFIG[recipe.data.dataset])
    full = evaluation_loader(recipe, "valid", "fusion", DataSource.default(), batch_size)
    chosen = spread_indices(len(full.dataset), count)
    loader = DataLoader(Subset(full.dataset, chosen), batch_size=batch_size, shuffle=False, collate_fn=full.collate_fn,
                        num_workers=full.num_workers)
    written = []
    scans = predict_scans(loaded, loader, crop, recipe.model.num_classes, device=device)
    for position, scan in zip(chosen, scan_progress(scans, total=len(chosen), desc="pictures", enabled=progress)):
        sequence, frame = scan_name(scan, position)
        written.append(scan_figure(scan, labels, crop, out_dir / f"scan_{sequence}_{frame:06d}.png",
                                   title=f"validation scan {sequence}/{frame:06d} ({position + 1} of "
                                         f"{len(full.dataset)}), recipe {recipe.name}"))
    return written
