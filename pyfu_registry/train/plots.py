"""Training-curve pictures (matplotlib, Agg backend): loss and learning rate per iteration,
validation mIoU per evaluation."""

from __future__ import annotations

from pathlib import Path

from .metrics_log import read_metrics


def plot_training_curves(metrics_path: str | Path, out_path: str | Path, title: str = "") -> Path | None:
    """Write a PNG of the curves in ``metrics_path``; returns its path (None when nothing to plot)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    train = read_metrics(metrics_path, "train")
    valid = read_metrics(metrics_path, "valid")
    if not train and not valid:
        return None
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    if train:
        its = [r["iteration"] for r in train]
        axes[0].plot(its, [r["loss"] for r in train], color="tab:blue")
        axes[1].plot(its, [r["lr"] for r in train], color="tab:orange")
    axes[0].set(title="training loss", xlabel="iteration")
    axes[1].set(title="learning rate (poly)", xlabel="iteration")
    if valid:
        axes[2].plot([r["iteration"] for r in valid], [100 * r["miou"] for r in valid], "o-", color="tab:green")
    axes[2].set(title="validation mIoU (%)", xlabel="iteration")
    for ax in axes:
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    from ..outputs import save_figure

    out_path = save_figure(fig, out_path, "training curves", dpi=90)
    return out_path
