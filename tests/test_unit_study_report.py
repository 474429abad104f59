"""The study's table by hand: means and sample standard deviations over seeds, paired deltas to
the first variant, which delta lies beyond its spread, the per-class rows, and the markdown
exactly, for runs whose numbers are chosen so every figure can be checked in one's head."""

from __future__ import annotations

import pytest

from pyfu_registry.study.records import RunRecord
from pyfu_registry.study.report import Row, Spread, format_table, plot_study, summarize


def run(variant: str, seed: int, miou: float, **per_class: float) -> RunRecord:
    return RunRecord(variant, seed, [], miou, per_class, "fused", "sha")


RUNS = [run("lidar", 0, 0.50, car=0.8), run("lidar", 1, 0.54, car=0.6),
        run("PyFu", 0, 0.60, car=0.9, road=0.5), run("PyFu", 1, 0.58, car=0.7, road=0.7),
        run("LF", 0, 0.51), run("PyFu", 2, 0.99)]


def test_spread_is_the_mean_and_sample_standard_deviation() -> None:
    assert Spread.of([1.0, 3.0]) == Spread(2.0, 2 ** 0.5, 2)
    assert Spread.of([4.0]) == Spread(4.0, 0.0, 1)
    assert Spread(12.345, 0.05, 2).text() == "12.3 ± 0.1"


def test_rows_hold_percent_means_and_paired_deltas_over_the_chosen_seeds() -> None:
    lidar, pyfu, late = summarize(RUNS, ["lidar", "PyFu", "LF"], [0, 1], ["car", "road"])
    assert lidar.variant == "lidar" and lidar.delta is None
    assert lidar.miou.mean == pytest.approx(52.0) and lidar.miou.std == pytest.approx(2 * 2 ** 0.5)
    assert pyfu.miou.mean == pytest.approx(59.0) and pyfu.miou.n == 2  # seed 2 is not chosen
    assert pyfu.delta.mean == pytest.approx(7.0) and pyfu.delta.std == pytest.approx(3 * 2 ** 0.5)  # +10, +4
    assert late.miou.n == 1 and late.delta == Spread(pytest.approx(1.0), 0.0, 1)
    assert set(lidar.per_class) == {"car"} and lidar.per_class["car"].mean == pytest.approx(70.0)
    assert pyfu.per_class["road"].mean == pytest.approx(60.0) and late.per_class == {}


def test_a_variant_without_a_run_is_left_out_and_one_without_a_reference_pair_has_no_delta() -> None:
    rows = summarize([run("PyFu", 3, 0.5), run("lidar", 0, 0.4)], ["lidar", "PyFu", "absent"], [0, 3], [])
    assert [r.variant for r in rows] == ["lidar", "PyFu"] and rows[1].delta is None


def test_a_delta_beats_its_spread_only_with_two_pairs_and_a_mean_beyond_one_std() -> None:
    assert Row("v", Spread(1, 0, 2), Spread(3.0, 1.0, 2)).delta_beats_spread is True
    assert Row("v", Spread(1, 0, 2), Spread(-3.0, 1.0, 2)).delta_beats_spread is True
    assert Row("v", Spread(1, 0, 2), Spread(1.0, 1.0, 2)).delta_beats_spread is False  # equal: not beyond
    assert Row("v", Spread(1, 0, 1), Spread(3.0, 0.0, 1)).delta_beats_spread is None
    assert Row("v", Spread(1, 0, 1), None).delta_beats_spread is None


def test_the_markdown_table_exactly() -> None:
    rows = summarize(RUNS, ["lidar", "PyFu", "LF"], [0, 1], ["road", "car", "sky"])
    assert format_table("tiny", rows, ["road", "car", "sky"], [0, 1]) == "\n".join([
        "# tiny", "",
        "mIoU (%) per point after kNN, overlap field of view, validation split; mean ± std over seeds 0, 1. "
        "Δ: paired per-seed difference to **lidar** (mean ± std).", "",
        "| variant | seeds | mIoU | Δ vs first | Δ beyond its spread |", "|---|---:|---:|---:|:---:|",
        "| lidar | 2 | 52.0 ± 2.8 | – | – |",
        "| PyFu | 2 | 59.0 ± 1.4 | +7.0 ± 4.2 | yes |",
        "| LF | 1 | 51.0 ± 0.0 | +1.0 ± 0.0 | – |", "",
        "IoU (%) of the classes the camera separates (mean ± std over seeds):", "",
        "| variant | road | car |", "|---|---:|---:|",
        "| lidar | – | 70.0 ± 14.1 |",
        "| PyFu | 60.0 ± 14.1 | 80.0 ± 14.1 |",
        "| LF | – | – |", ""])


def test_a_table_without_per_class_values_ends_after_the_miou_rows() -> None:
    rows = summarize([run("a", 0, 0.5)], ["a"], [0], ["car"])
    table = format_table("t", rows, ["car"], [0])
    assert table.endswith("| a | 1 | 50.0 ± 0.0 | – | – |\n") and "IoU (%) of the classes" not in table


def test_the_picture_is_written_and_no_rows_write_none(tmp_path) -> None:
    rows = summarize(RUNS, ["lidar", "PyFu"], [0, 1], [])
    path = plot_study("tiny", rows, RUNS, [0, 1], tmp_path / "study.png")
    assert path == tmp_path / "study.png" and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert plot_study("tiny", [], RUNS, [0], tmp_path / "none.png") is None and not (tmp_path / "none.png").exists()


def test_the_picture_shows_each_variants_mean_spread_and_seeds(monkeypatch, tmp_path) -> None:
    import pyfu_registry.outputs as outputs

    kept = {}

    def keep(fig, path, what, **options):
        kept.update(fig=fig, path=path, what=what, options=options)
        return path

    monkeypatch.setattr(outputs, "save_figure", keep)
    rows = summarize(RUNS, ["lidar", "PyFu"], [0, 1], [])
    assert plot_study("tiny", rows, RUNS, [0, 1], tmp_path / "s.png") == tmp_path / "s.png"
    fig, ax = kept["fig"], kept["fig"].axes[0]
    assert kept["what"] == "study picture" and kept["options"] == {"dpi": 110}
    assert list(fig.get_size_inches()) == pytest.approx([1.6 * 2 + 2.5, 4.2])
    bars = ax.patches
    assert [b.get_height() for b in bars] == pytest.approx([52.0, 59.0]) and [b.get_x() + b.get_width() / 2
                                                                             for b in bars] == pytest.approx([0, 1])
    assert all(b.get_facecolor()[3] == pytest.approx(0.75) for b in bars)
    errors = [c for c in ax.containers if hasattr(c, "errorbar") and c.errorbar is not None][0].errorbar
    (caps, lines) = errors.lines[1], errors.lines[2]
    segments = lines[0].get_segments()
    assert [tuple(s[:, 1]) for s in segments] == [pytest.approx((52 - 2 * 2 ** 0.5, 52 + 2 * 2 ** 0.5)),
                                                 pytest.approx((59 - 2 ** 0.5, 59 + 2 ** 0.5))]
    assert caps and caps[0].get_markersize() == 12  # capsize 6: caps are drawn twice as wide
    dots = [line for line in ax.lines if line.get_marker() == "o"]
    assert [list(d.get_ydata()) for d in dots] == [pytest.approx([50.0, 54.0]), pytest.approx([60.0, 58.0])]
    assert [list(d.get_xdata()) for d in dots] == [[0, 0], [1, 1]] and dots[0].get_markersize() == 4
    assert [t.get_text() for t in ax.get_xticklabels()] == ["lidar", "PyFu"]
    assert ax.get_xticklabels()[0].get_rotation() == 15 and ax.get_xticklabels()[0].get_ha() == "right"
    assert ax.get_ylabel() == "mIoU (%), points, overlap FoV" and ax.get_title() == "tiny: 2 seed(s)"
    assert sorted(t.get_text() for t in ax.get_legend().get_texts()) == ["mean ± std over seeds", "single seeds"]
    assert ax.get_ylim()[0] == pytest.approx(52 - 2 * 2 ** 0.5 - 5)  # 5 below the lowest mean - std
    low = summarize([run("a", 0, 0.02), run("a", 1, 0.03)], ["a"], [0, 1], [])
    plot_study("low", low, [run("a", 0, 0.02), run("a", 1, 0.03)], [0, 1], tmp_path / "l.png")
    assert kept["fig"].axes[0].get_ylim()[0] == 0.0  # never below 0
    import matplotlib.pyplot as plt

    plt.close("all")


def test_a_missing_variant_in_the_middle_skips_only_itself_and_a_small_delta_says_no() -> None:
    runs = [run("a", 0, 0.50), run("a", 1, 0.60), run("c", 0, 0.51), run("c", 1, 0.59)]
    rows = summarize(runs, ["a", "b", "c"], [0, 1], [])
    assert [r.variant for r in rows] == ["a", "c"] and rows[1].delta_beats_spread is False  # +1 and -1
    assert "| c | 2 | 55.0 ± 5.7 | +0.0 ± 1.4 | no |" in format_table("t", rows, [], [0, 1])
    assert format_table("empty", [], [], [0]).splitlines()[2].endswith("difference to **** (mean ± std).")


def test_the_pictures_colours_labels_legend_place_and_lower_limit(monkeypatch, tmp_path) -> None:
    import matplotlib.colors
    import matplotlib.pyplot as plt

    import pyfu_registry.outputs as outputs

    kept = {}
    monkeypatch.setattr(outputs, "save_figure", lambda fig, path, what, **options: kept.update(fig=fig) or path)
    runs = [run("a", 0, 0.40), run("a", 1, 0.60), run("a", 2, 0.60), run("b", 0, 0.5), run("b", 1, 0.5),
            run("b", 2, 0.5)]
    rows = summarize(runs, ["a", "b"], [0, 1, 2], [])
    plot_study("t", rows, runs, [0, 1, 2], tmp_path / "p.png")
    ax = kept["fig"].axes[0]
    blue = matplotlib.colors.to_rgba("tab:blue", 0.75)
    assert all(tuple(b.get_facecolor()) == pytest.approx(blue) for b in ax.patches)
    dots = [line for line in ax.lines if line.get_marker() == "o"]
    assert [d.get_color() for d in dots] == ["black", "black"]
    assert dots[0].get_label() == "single seeds" and dots[1].get_label().startswith("_")  # one legend entry
    assert ax.get_legend()._loc == 4  # lower right
    assert ax.get_ylim()[0] == pytest.approx(35.0)  # the lowest single seed (40) lies below mean - std (41.8)
    plt.close("all")
