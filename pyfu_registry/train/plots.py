"""Training-curve pictures (matplotlib, Agg backend): loss and learning rate per iteration,
validation mIoU per evaluation, one line per area it was measured on."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .metrics_log import read_metrics
from .validation import area_label

#: Line style per area, so that the same area looks the same in every stage's picture.
AREA_STYLES = {"full range view": ("tab:green", "o-"), "overlap crop": ("tab:purple", "s-"),
               "camera image": ("tab:red", "^-")}


def valid_series(valid: list[dict[str, Any]]) -> dict[str, tuple[list[int], list[float]]]:
    """Per area, the iterations and mIoU (%) of the validation records (older logs: one unnamed area)."""
    series: dict[str, tuple[list[int], list[float]]] = {}
    for record in valid:
        areas = record.get("areas") or {record.get("area", "area not recorded"): {"miou": record["miou"]}}
        for area, part in areas.items():
            its, values = series.setdefault(area, ([], []))
            its.append(record["iteration"])
            values.append(100 * part["miou"])
    return series


def plot_training_curves(metrics_path: str | Path, out_path: str | Path, title: str = "") -> Path | None:
    """Write a PNG of the curves in ``metrics_path``; returns its path (None when nothing to plot)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    train = read_metrics(metrics_path, "train")
    valid = read_metrics(metrics_path, "valid")
    if not train and not valid:
        return None
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.0))
    if train:
        its = [r["iteration"] for r in train]
        axes[0].plot(its, [r["loss"] for r in train], color="tab:blue")
        axes[1].plot(its, [r["lr"] for r in train], color="tab:orange")
    axes[0].set(title="training loss (weighted cross-entropy)", xlabel="iteration", ylabel="loss")
    axes[1].set(title="learning rate (poly schedule)", xlabel="iteration", ylabel="learning rate")
    for area, (its, values) in valid_series(valid).items():
        colour, style = AREA_STYLES.get(area, ("tab:gray", "o-"))
        axes[2].plot(its, values, style, color=colour, label=area_label(area))
    axes[2].set(title=f"validation mIoU ({len(valid)} point{'s' * (len(valid) != 1)})", xlabel="iteration",
                ylabel="mIoU (%), stage's own prediction")
    if valid:
        axes[2].legend(fontsize=8, title="measured on", title_fontsize=8)
    for ax in axes:
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    from ..outputs import save_figure

    return save_figure(fig, out_path, "training curves", dpi=90)
