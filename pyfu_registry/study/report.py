"""The study's table (``table.md``) and bar chart (``study.png``) from its finished runs.

Means and standard deviations are over seeds (sample standard deviation, ``ddof=1``; 0 for one
seed). Deltas are paired: per seed, the variant's mIoU minus the first variant's, so the seed's
shared backbones cancel out; their spread is the standard deviation of those per-seed deltas.
"""

from __future__ import annotations

import statistics
from dataclasses import dataclass, field
from pathlib import Path

from .records import RunRecord


@dataclass(frozen=True)
class Spread:
    """Mean and sample standard deviation of a few values (percent)."""

    mean: float
    std: float
    n: int

    @classmethod
    def of(cls, values: list[float]) -> Spread:
        return cls(statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else 0.0, len(values))

    def text(self) -> str:
        return f"{self.mean:.1f} ± {self.std:.1f}"


@dataclass(frozen=True)
class Row:
    """One variant's line of the table; ``delta`` is None for the first variant (the reference)."""

    variant: str
    miou: Spread
    delta: Spread | None
    per_class: dict[str, Spread] = field(default_factory=dict)

    @property
    def delta_beats_spread(self) -> bool | None:
        """Whether the paired delta's mean lies outside one standard deviation of it (None: too few pairs)."""
        if self.delta is None or self.delta.n < 2:
            return None
        return abs(self.delta.mean) > self.delta.std


def summarize(runs: list[RunRecord], variants: list[str], seeds: list[int], classes: list[str]) -> list[Row]:
    """One row per variant with at least one finished run among ``seeds`` (values in percent)."""
    by_key = {(r.variant, r.seed): r for r in runs if r.seed in seeds}
    reference = variants[0]
    rows = []
    for variant in variants:
        mine = [by_key[(variant, s)] for s in seeds if (variant, s) in by_key]
        if not mine:
            continue
        delta = None
        if variant != reference:
            pairs = [100 * (by_key[(variant, s)].miou - by_key[(reference, s)].miou)
                     for s in seeds if (variant, s) in by_key and (reference, s) in by_key]
            delta = Spread.of(pairs) if pairs else None
        per_class = {c: Spread.of([100 * r.per_class[c] for r in mine]) for c in classes
                     if all(c in r.per_class for r in mine)}
        rows.append(Row(variant, Spread.of([100 * r.miou for r in mine]), delta, per_class))
    return rows


def format_table(name: str, rows: list[Row], classes: list[str], seeds: list[int]) -> str:
    """Markdown: the mIoU table with paired deltas, then the per-class IoU of the camera's classes."""
    reference = rows[0].variant if rows else ""
    lines = [f"# {name}", "",
             f"mIoU (%) per point after kNN, overlap field of view, validation split; mean ± std over seeds "
             f"{', '.join(map(str, seeds))}. Δ: paired per-seed difference to **{reference}** (mean ± std).", "",
             "| variant | seeds | mIoU | Δ vs first | Δ beyond its spread |", "|---|---:|---:|---:|:---:|"]
    for row in rows:
        beats = {True: "yes", False: "no", None: "–"}[row.delta_beats_spread]
        delta = "–" if row.delta is None else f"{row.delta.mean:+.1f} ± {row.delta.std:.1f}"
        lines.append(f"| {row.variant} | {row.miou.n} | {row.miou.text()} | {delta} | {beats} |")
    shown = [c for c in classes if any(c in r.per_class for r in rows)]
    if shown:
        lines += ["", "IoU (%) of the classes the camera separates (mean ± std over seeds):", "",
                  "| variant | " + " | ".join(shown) + " |", "|---|" + "---:|" * len(shown)]
        for row in rows:
            cells = [row.per_class[c].text() if c in row.per_class else "–" for c in shown]
            lines.append(f"| {row.variant} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_study(name: str, rows: list[Row], runs: list[RunRecord], seeds: list[int], out_path: Path) -> Path | None:
    """Bar chart: mean mIoU per variant with ±1 std error bars and the single seeds as dots."""
    if not rows:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..outputs import save_figure

    fig, ax = plt.subplots(figsize=(1.6 * len(rows) + 2.5, 4.2))
    xs = list(range(len(rows)))
    ax.bar(xs, [r.miou.mean for r in rows], yerr=[r.miou.std for r in rows], capsize=6, color="tab:blue",
           alpha=0.75, label="mean ± std over seeds")
    for x, row in zip(xs, rows):
        values = [100 * r.miou for r in runs if r.variant == row.variant and r.seed in seeds]
        ax.plot([x] * len(values), values, "o", color="black", markersize=4,
                label="single seeds" if x == 0 else None)
    ax.set_xticks(xs, [r.variant for r in rows], rotation=15, ha="right")
    ax.set_ylabel("mIoU (%), points, overlap FoV")
    ax.set_title(f"{name}: {len(seeds)} seed(s)")
    ax.legend(loc="lower right")
    low = min(min(100 * r.miou for r in runs if r.seed in seeds), min(r.miou.mean - r.miou.std for r in rows))
    ax.set_ylim(max(0.0, low - 5), None)
    fig.tight_layout()
    return save_figure(fig, out_path, "study picture", dpi=110)
