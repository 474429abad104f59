"""The CPU demo: synthetic data → lidar → camera → fusion → evaluation, in a few minutes.

1. generate the synthetic street data set at reduced resolution (skipped when present);
2. train the PyFu recipe (``recipes/demo_cpu.yaml``: PFB + PFH) stage by stage;
3. train the late-fusion-only variant's fusion stage (``recipes/demo_late_fusion.yaml``) from the
   *same* pretrained backbones (the PyFu run's camera-stage checkpoint);
4. evaluate both on the validation sequence and compare with the lidar backbone alone (the
   fallback logits of the same model): mIoU, the fused - lidar-only gap, per-class IoU of the
   classes only the camera separates, and training vs validation mIoU (is it overfitting?);
5. write prediction label files, titled comparison pictures with a class legend, curves and a
   results table.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import PyfuError
from .study.schema import CAMERA_CLASSES

#: Variants the demo compares: key -> (label, recipe file). ``pyfu`` trains all three stages; the
#: others train their fusion stage only, from the PyFu run's camera-stage checkpoint.
VARIANTS = {
    "pyfu": ("PyFu (PFB + PFH)", "demo_cpu.yaml"),
    "late_fusion": ("late fusion only (LF)", "demo_late_fusion.yaml"),
    "pfb": ("PFB + lidar head", "demo_pfb.yaml"),
}


@dataclass
class DemoConfig:
    """What the demo does; the defaults take a few minutes on two CPU cores."""

    out: Path = Path("outputs/demo")
    # Three training streets instead of one, frames 2 m apart instead of 1 m: 60 scans of one street
    # overfitted (training loss 0.18, validation mIoU flat); more varied scans generalise better.
    scans: int = 45  # per sequence
    train_sequences: tuple[str, ...] = ("00", "01", "02")
    valid_sequences: tuple[str, ...] = ("08",)
    step_m: float = 2.0
    beams: int = 32
    columns: int = 512
    image_hw: tuple[int, int] = (96, 320)
    seed: int = 0
    iterations: dict[str, int] = field(default_factory=lambda: {"lidar": 100, "camera": 50, "fusion": 70})
    batch_size: int = 8
    variants: tuple[str, ...] = ("late_fusion", "pyfu")
    precision: str = "fp32"  # bf16 autocast trains ~20% faster on CPU but ended ~2 mIoU points lower here
    progress: bool = True
    recipes_dir: Path | None = None
    pictures: int = 4
    resume: bool = False


def find_recipes(explicit: Path | None = None) -> Path:
    """The repository's ``recipes`` folder (next to the package, or in the working directory)."""
    candidates = [explicit] if explicit else [Path(__file__).resolve().parent.parent / "recipes", Path.cwd() / "recipes"]
    for candidate in candidates:
        if candidate and (candidate / "demo_cpu.yaml").is_file():
            return candidate
    raise PyfuError("recipes/demo_cpu.yaml not found: run the demo from a clone of the repository "
                    "(or pass --recipes DIR)")


def _say(message: str) -> None:
    print(f"[demo] {message}", file=sys.stderr, flush=True)


def make_data(config: DemoConfig) -> Path:
    """Generate the synthetic data set under ``OUT/data`` unless an identical one is there."""
    from tqdm import tqdm

    from .data.synthetic import ScannerConfig, SynthConfig, read_stats, write_dataset

    root = config.out / "data"
    sequences = (*config.train_sequences, *config.valid_sequences)
    synth = SynthConfig(sequences=sequences, scans=config.scans, seed=config.seed, step_m=config.step_m,
                        scanner=ScannerConfig(beams=config.beams, columns=config.columns), image_hw=config.image_hw)
    stats = read_stats(root) if root.is_dir() else None
    wanted = {"sequences": list(sequences), "scans": config.scans, "seed": config.seed, "step_m": config.step_m,
              "image_hw": list(config.image_hw)}
    if stats and all(stats.get("generator", {}).get(k) == v for k, v in wanted.items()) and \
            stats["generator"]["scanner"]["beams"] == config.beams and \
            stats["generator"]["scanner"]["columns"] == config.columns:
        _say(f"data set present in {root}")
        return root
    if root.exists():
        shutil.rmtree(root)
    t0 = time.perf_counter()
    _say(f"generating the synthetic data set in {root}")
    with tqdm(total=len(sequences) * config.scans, unit="scan", desc="data", file=sys.stderr, dynamic_ncols=True,
              disable=not config.progress, leave=False) as bar:
        write_dataset(root, synth, workers=2, progress=bar.update)
    _say(f"generated {len(sequences) * config.scans} scans ({config.beams}x{config.columns}, image "
         f"{config.image_hw[0]}x{config.image_hw[1]}, sequences {', '.join(sequences)}) in "
         f"{time.perf_counter() - t0:.0f} s -> {root}")
    return root


def _overrides(config: DemoConfig, root: Path, run_dir: Path, recipe_stages: list[str]) -> list[str]:
    """``--set`` values that point a demo recipe at the demo's data, folder and iteration counts."""
    # Absolute paths: the recipe written next to the outputs (``OUT/recipes/``) works from any folder.
    values = [f"data.root={root.resolve()}", f"data.train_sequences={list(config.train_sequences)}",
              f"data.valid_sequences={list(config.valid_sequences)}", f"train.out_dir={run_dir.resolve()}", f"train.precision={config.precision}",
              f"train.progress={'true' if config.progress else 'false'}", "train.log_every=10"]
    for index, name in enumerate(recipe_stages):
        if name in config.iterations:
            values.append(f"train.stages[{index}].iterations={config.iterations[name]}")
        values.append(f"train.stages[{index}].batch_size={config.batch_size}")
    return values


def run_demo(config: DemoConfig) -> dict[str, Any]:
    """Run the whole demo; returns (and writes to ``OUT/results.json``) the comparison."""
    from .pictures import write_comparisons
    from .evaluate import evaluate
    from .predict import predict
    from .recipe import load_recipe
    from .train.engine import train

    unknown = [v for v in config.variants if v not in VARIANTS]
    if unknown:
        raise PyfuError(f"unknown demo variant(s) {unknown}; known: {sorted(VARIANTS)}")
    recipes = find_recipes(config.recipes_dir)
    config.out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    t_start = time.perf_counter()
    root = make_data(config)
    timings["data"] = time.perf_counter() - t_start

    base_dir = config.out / "runs" / "pyfu"
    variants = ["pyfu"] + [v for v in config.variants if v != "pyfu"]
    reports: dict[str, dict] = {}
    written_recipes: dict[str, Path] = {}
    samples_per_s: dict[str, float] = {}
    for variant in variants:
        label, recipe_file = VARIANTS[variant]
        probe = load_recipe(recipes / recipe_file)
        recipe_stages = [s.name for s in probe.train.stages]
        run_dir = config.out / "runs" / variant
        overrides = _overrides(config, root, run_dir, recipe_stages)
        if variant == "pyfu":
            stages = recipe_stages
        else:
            stages = ["fusion"]
            overrides.append(f"train.stages[{recipe_stages.index('fusion')}].init_from={(base_dir / 'camera').resolve()}")
        recipe = load_recipe(recipes / recipe_file, overrides)
        written_recipes[variant] = write_recipe(recipe, config.out / "recipes" / f"{variant}.yaml")
        _say(f"training {label}: stages {', '.join(stages)}")
        t0 = time.perf_counter()
        results = train(recipe, stages=stages, resume=config.resume, overwrite=not config.resume)
        timings[f"train {variant}"] = time.perf_counter() - t0
        for result in results:
            samples_per_s[f"{variant}/{result.name}"] = round(result.samples_per_s, 2)
        t0 = time.perf_counter()
        _say(f"evaluating {label} on the validation street(s) {', '.join(config.valid_sequences)}")
        reports[variant] = evaluate(recipe, str(run_dir / "fusion"), progress=config.progress)
        timings[f"eval {variant}"] = time.perf_counter() - t0
        if variant == "pyfu":
            t0 = time.perf_counter()
            # As many training scans as the validation split has (exactly: a batch size that divides
            # the count): enough to see over- or underfitting.
            count = reports["pyfu"]["scans"]
            batch = max(d for d in range(1, 9) if count % d == 0)
            _say(f"evaluating {label} on {count} training scans (over- or underfitting?)")
            train_report = evaluate(recipe, str(run_dir / "fusion"), split="train", batch_size=batch,
                                    max_batches=count // batch, progress=config.progress)
            timings["eval pyfu (training scans)"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            _say(f"writing predictions to {config.out / 'predictions'}")
            predict(recipe, str(run_dir / "fusion"), config.out / "predictions", progress=config.progress)
            if config.pictures:
                _say(f"drawing {config.pictures} pictures of validation scans to {config.out / 'pictures'}")
                write_comparisons(recipe, str(run_dir / "fusion"), config.out / "pictures", count=config.pictures,
                                  progress=config.progress)
            timings["predict pyfu"] = time.perf_counter() - t0

    rows = [("lidar only (lidar backbone)", reports["pyfu"]["lidar"])]
    rows += [(VARIANTS[v][0], reports[v]["fused"]) for v in variants if v != "pyfu"]
    rows.append((VARIANTS["pyfu"][0], reports["pyfu"]["fused"]))
    table = []
    for label, part in rows:
        table.append({"variant": label,
                      "miou_points": part["points"]["miou"], "miou_points_present": part["points"]["miou_present"],
                      "miou_range_view": part["range_view"]["miou"],
                      "miou_range_view_present": part["range_view"]["miou_present"],
                      "per_class_points": {c: part["points"]["per_class"][c] for c in CAMERA_CLASSES}})
    fitting = {"lidar only (lidar backbone)": _fit(train_report["lidar"], reports["pyfu"]["lidar"]),
               VARIANTS["pyfu"][0]: _fit(train_report["fused"], reports["pyfu"]["fused"])}
    timings["total"] = time.perf_counter() - t_start
    pictures = config.out / "pictures"
    pictures.mkdir(exist_ok=True)
    for variant in variants:
        for stage_dir in sorted((config.out / "runs" / variant).glob("*/curves.png")):
            shutil.copyfile(stage_dir, pictures / f"curves_{variant}_{stage_dir.parent.name}.png")
    summary = {"table": table, "fit": fitting, "train_scans_evaluated": train_report["scans"],
               "gap_points": table[-1]["miou_points"] - table[0]["miou_points"], "present_classes": reports["pyfu"]["lidar"]["points"]["present_classes"],
               "timings_s": {k: round(v, 1) for k, v in timings.items()}, "samples_per_s": samples_per_s,
               "iterations": config.iterations, "batch_size": config.batch_size, "precision": config.precision,
               "scans_per_sequence": config.scans, "train_sequences": list(config.train_sequences),
               "valid_sequences": list(config.valid_sequences),
               "stage_validation": stage_validation(config.out / "runs" / "pyfu"),
               "next_commands": next_commands(config, written_recipes), "reports": reports}
    (config.out / "results.json").write_text(json.dumps(summary, indent=2) + "\n")
    (config.out / "results.md").write_text(format_table(summary) + "\n")
    return summary


def write_recipe(recipe: Any, path: Path) -> Path:
    """The resolved recipe a demo run trained (its data, folders and iterations): what ``pyfu eval``,
    ``predict`` and ``export`` need to work on the demo's outputs."""
    from .data._io import write_text_atomic
    from .recipe import dump_recipe

    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, "# Written by `pyfu demo`: the recipe its run trained, with the demo's data, folders and "
                            "iterations.\n" + dump_recipe(recipe))
    return path


def next_commands(config: DemoConfig, recipes: dict[str, Path]) -> list[str]:
    """Commands that work on the demo's outputs (printed after the table; a test runs them)."""
    out, recipe = config.out, recipes["pyfu"]
    checkpoint = out / "runs" / "pyfu" / "fusion"
    commands = [f"pyfu eval {_q(recipe)} --checkpoint {_q(checkpoint)}",
                f"pyfu predict {_q(recipe)} --checkpoint {_q(checkpoint)} --out {_q(out / 'predict')} --pictures",
                f"pyfu eval-labels --dataset {_q(out / 'data')} --predictions {_q(out / 'predictions')} "
                f"--sequences {','.join(config.valid_sequences)} --fov",
                f"pyfu export {_q(recipe)} --checkpoint {_q(checkpoint)} --out {_q(out / 'pyfu.onnx')}"]
    for variant, path in recipes.items():
        if variant != "pyfu":
            commands.append(f"pyfu eval {_q(path)} --checkpoint {_q(out / 'runs' / variant / 'fusion')}")
    return commands


def _q(path: Path) -> str:
    import shlex

    return shlex.quote(str(path))


def stage_validation(run_dir: Path) -> dict[str, dict[str, float]]:
    """Each PyFu stage's last validation mIoU per area (its own prediction; see ``pyfu train``)."""
    from .train.metrics_log import read_metrics

    found = {}
    for stage in ("lidar", "camera", "fusion"):
        records = read_metrics(run_dir / stage / "metrics.jsonl", "valid")
        if records:
            last = records[-1]
            found[stage] = {area: part["miou"] for area, part in
                            (last.get("areas") or {last.get("area", "area not recorded"): last}).items()}
    return found


def _fit(train_part: dict[str, Any], valid_part: dict[str, Any]) -> dict[str, float]:
    """Point mIoU (overlap FoV) on training vs validation scans: a large gap means overfitting."""
    return {"train": train_part["points"]["miou"], "valid": valid_part["points"]["miou"]}


def format_table(summary: dict[str, Any]) -> str:
    """The mIoU table (validation sequence 08, overlap field of view)."""
    lines = [
        "mIoU (%) on the validation sequence, overlap field of view",
        f"{'variant':30} {'points (kNN, FoV)':>18} {'present cls':>12} {'range view crop':>16} {'present cls':>12}",
    ]
    for row in summary["table"]:
        lines.append(f"{row['variant']:30} {100 * row['miou_points']:18.1f} {100 * row['miou_points_present']:12.1f} "
                     f"{100 * row['miou_range_view']:16.1f} {100 * row['miou_range_view_present']:12.1f}")
    lines.append("")
    lines.append("mIoU: dev-kit definition over all 19 classes (absent classes count 0); 'present cls': mean over the "
                 f"{len(summary['present_classes'])} classes present in the ground truth "
                 f"({', '.join(summary['present_classes'])}).")
    lines.append(f"fused - lidar only: {100 * summary['gap_points']:+.1f} mIoU points (points, overlap FoV)")
    lines.append("")
    lines.append("IoU (%) of the classes only the camera separates (points, overlap FoV):")
    lines.append(f"{'variant':30}" + "".join(f"{c:>14}" for c in CAMERA_CLASSES))
    for row in summary["table"]:
        lines.append(f"{row['variant']:30}" + "".join(f"{100 * row['per_class_points'][c]:14.1f}" for c in CAMERA_CLASSES))
    lines.append("")
    lines.append(f"training vs validation mIoU (%) (points, overlap FoV; {summary['train_scans_evaluated']} training "
                 "scans):")
    for name, fit in summary["fit"].items():
        lines.append(f"{name:30} train {100 * fit['train']:5.1f}   valid {100 * fit['valid']:5.1f}")
    if summary.get("stage_validation"):
        lines.append("")
        lines.append("validation mIoU (%) of each PyFu stage's own prediction at its end (range-view or camera pixels;"
                     " the table above counts points):")
        for stage, areas in summary["stage_validation"].items():
            lines.append(f"{stage:30} " + ", ".join(f"{100 * v:.1f} on the {area}" for area, v in areas.items()))
    lines.append("")
    lines.append("time (s): " + ", ".join(f"{k} {v}" for k, v in summary["timings_s"].items()))
    return "\n".join(lines)
