"""``pyfu data``: generate the synthetic data set, derive the overlap crop, render a sample.

* ``pyfu data synth --out DIR [--layout pandaset]`` — synthetic street scenes in the SemanticKITTI
  layout, or in the PandaSet development kit's layout.
* ``pyfu data overlap --dataset ROOT --sequences 08`` — the range-view window the camera sees,
  from the calibration and the scans (SemanticKITTI layout, or PandaSet's front camera when ROOT
  holds PandaSet sequences), printed as a recipe ``data.overlap`` entry.
* ``pyfu data render --dataset ROOT --sequence 00 --frame 0 --out picture.png`` — camera image
  with the projected points, camera labels, and the range image by label and by range, stacked.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from ..data.beam_tables import BEAM_TABLES
from ..errors import DataError, PyfuError

#: Sensor axes that can be yaw 0 (geometry.spherical.FORWARD_AXES; not imported: it pulls in torch).
FORWARD_AXES = ("+x", "-x", "+y", "-y")


def _image_size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HEIGHTxWIDTH, e.g. 376x1241, got {text!r}") from None
    if h < 1 or w < 1:
        raise argparse.ArgumentTypeError("image size must be positive")
    return h, w


def _range_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--height", type=int, help="range-image rows (default: the synthetic set's beams, else 64)")
    parser.add_argument("--width", type=int, help="range-image columns (default: the synthetic set's, else 2048)")
    parser.add_argument("--fov-up", type=float, help="degrees (default: the synthetic set's top beam, else 3)")
    parser.add_argument("--fov-down", type=float, help="degrees (default: the synthetic set's bottom beam, else -25)")
    parser.add_argument("--rows", choices=("uniform", "beams"),
                        help="row mapping: the uniform RangeNet++ pitch, or each point to its nearest laser of "
                        "the beam table (default: beams for PandaSet, uniform otherwise)")
    parser.add_argument("--beam-table", choices=BEAM_TABLES,
                        help="beam table for --rows beams (default: the synthetic set's, else pandar64)")
    parser.add_argument("--forward-axis", choices=FORWARD_AXES,
                        help="sensor axis at yaw 0 (default: the data set's: -y for PandaSet, +x otherwise)")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``data`` command group."""
    parser = subparsers.add_parser("data", help="synthetic data set, overlap crop, sample pictures",
                                   description="Data set tools: generate, inspect, derive the overlap crop.")
    sub = parser.add_subparsers(dest="data_command", metavar="SUBCOMMAND")
    parser.set_defaults(func=lambda args: (parser.print_help(), 2)[1])

    synth = sub.add_parser("synth", help="generate synthetic street scenes (SemanticKITTI or PandaSet layout)",
                           description="Procedural street scenes scanned by a multi-beam lidar and rendered by a "
                           "camera. --layout semantic_kitti (KITTI-like camera): ROOT/sequences/XX/{velodyne,labels,"
                           "image_2,image_2_labels,calib.txt,poses.txt}. --layout pandaset (Pandar64 + PandarGT, "
                           "front camera): ROOT/SEQ/{lidar,annotations/semseg,camera/front_camera,meta} as the "
                           "PandaSet development kit lays them out. Both add ROOT/stats.json (range-image "
                           "normalisation).")
    synth.add_argument("--out", required=True, type=Path, metavar="DIR", help="output root")
    synth.add_argument("--layout", choices=("semantic_kitti", "pandaset"), default="semantic_kitti",
                       help="on-disk layout (default: semantic_kitti)")
    synth.add_argument("--sequences", help="comma-separated sequence names (default: 00,08; pandaset 001,002)")
    synth.add_argument("--scans", type=int, default=None, help="scans per sequence (default: 100; pandaset 80)")
    synth.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    synth.add_argument("--beams", type=int, default=64,
                       help="lidar beams, +2° ... -24.8° (pandaset: the Pandar64 table's 64 lasers, or every 2nd, 4th ... for 32, 16 ...) (default: 64)")
    synth.add_argument("--columns", type=int, default=None,
                       help="firings per revolution (default: 2048; pandaset 1800)")
    synth.add_argument("--image-size", type=_image_size, default=None, metavar="HxW",
                       help="camera image size (default: 376x1241; pandaset 1080x1920)")
    synth.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                       help="worker processes (default: up to 2)")
    synth.add_argument("--overwrite", action="store_true",
                       help="delete frames of an earlier, longer run in the same sequences")
    synth.set_defaults(func=run_synth)

    overlap = sub.add_parser("overlap", help="overlap crop of the range view from calibration and scans",
                             description="Project the scans of the given sequences into the camera and print the "
                             "range-view window that holds every point the camera sees (a recipe data.overlap).")
    overlap.add_argument("--dataset", required=True, type=Path, metavar="ROOT")
    overlap.add_argument("--sequences", nargs="+", default=["08"], metavar="XX", help="sequences (default: 08)")
    _range_arguments(overlap)
    overlap.add_argument("--max-scans", type=int, default=50, help="scans used per sequence, spread evenly (default: 50)")
    overlap.add_argument("--margin", type=int, default=0, help="extra pixels on every side (default: 0)")
    overlap.add_argument("--centred", action="store_true",
                         help="widen the crop to be symmetric about the range image's centre column")
    overlap.add_argument("--json", action="store_true", help="print JSON")
    overlap.set_defaults(func=run_overlap)

    render = sub.add_parser("render", help="picture of one sample: camera, camera labels, range view",
                            description="Stack the camera image (with the projected points coloured by label), the "
                            "camera labels when present, and the range image coloured by label and by range.")
    render.add_argument("--dataset", required=True, type=Path, metavar="ROOT")
    render.add_argument("--sequence", default="00")
    render.add_argument("--frame", type=int, default=0)
    render.add_argument("--out", required=True, type=Path, metavar="PNG")
    _range_arguments(render)
    render.add_argument("--overlap", metavar="TOP,LEFT,H,W", help="draw this crop on the range panels")
    render.add_argument("--config", default="semantic-kitti", help="label configuration (default: semantic-kitti)")
    render.set_defaults(func=run_render)


def _range_view(args: argparse.Namespace, root: Path, pandaset: bool = False) -> dict:
    """Range-view geometry: the arguments, else the synthetic set's scanner, else HDL-64E's (Pandar64's
    for a PandaSet root, rows per laser, forward -y)."""
    from ..data.beam_tables import load_beam_table
    from ..data.config import DATASET_FORWARD_AXIS
    from ..data.synthetic.writer import read_stats

    stats = read_stats(root)
    scanner = (stats or {}).get("generator", {}).get("scanner", {})
    default = (64, 1800, 15.0, -25.0) if pandaset else (64, 2048, 3.0, -25.0)
    view = {
        "height": args.height or scanner.get("beams", default[0]),
        "width": args.width or scanner.get("columns", default[1]),
        "fov_up": args.fov_up if args.fov_up is not None else scanner.get("elevation_up_deg", default[2]),
        "fov_down": args.fov_down if args.fov_down is not None else scanner.get("elevation_down_deg", default[3]),
        "forward": args.forward_axis or DATASET_FORWARD_AXIS["pandaset" if pandaset else "semantic_kitti"],
        "beam_table": None,
    }
    rows = args.rows or ("beams" if pandaset else "uniform")
    if rows == "beams":
        view["beam_table"] = args.beam_table or scanner.get("beam_table") or "pandar64"
        try:
            load_beam_table(view["beam_table"]).thinned(view["height"])
        except ValueError as error:
            raise DataError(f"--rows beams: {error}") from None
    return view


def _project(points: np.ndarray, view: dict):
    """Spherical projection of ``points`` (N x 4) in the range view ``view`` (:func:`_range_view`)."""
    from ..data.beam_tables import load_beam_table
    from ..geometry.spherical import spherical_projection

    elevations = (None if view.get("beam_table") is None
                  else load_beam_table(view["beam_table"]).row_elevations_deg(view["height"]))
    return spherical_projection(points[:, :3], points[:, 3], height=view["height"], width=view["width"],
                                fov_up=view["fov_up"], fov_down=view["fov_down"],
                                forward=view.get("forward", "+x"), row_elevations_deg=elevations)


def _pandaset_synth_config(args: argparse.Namespace):
    from dataclasses import replace

    from ..data.synthetic.pandaset_layout import PandaSetSynthConfig, pandar64, parse_pandaset_sequences

    if 64 % args.beams:
        raise DataError(f"--beams {args.beams}: the Pandar64 fires 64 lasers; give 64 or a whole fraction "
                        "(32, 16, 8, 4, 2: every 2nd, 4th ... laser)")
    scanner = replace(pandar64(), beams=args.beams, columns=args.columns or 1800)
    return PandaSetSynthConfig(sequences=parse_pandaset_sequences(args.sequences or "001,002"),
                               scans=args.scans or 80, seed=args.seed, scanner=scanner,
                               image_hw=args.image_size or (1080, 1920))


def run_synth(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from ..data.synthetic import ScannerConfig, SynthConfig, write_dataset
    from ..data.synthetic.pandaset_layout import write_pandaset
    from ..data.synthetic.writer import parse_sequences

    from ..outputs import prepare_output_dir

    if (args.scans is not None and args.scans < 1) or args.beams < 2 or (args.columns or 8) < 8:
        raise DataError("need --scans >= 1, --beams >= 2 and --columns >= 8")
    prepare_output_dir(args.out)
    if args.layout == "pandaset":
        config = _pandaset_synth_config(args)
    else:
        config = SynthConfig(sequences=parse_sequences(args.sequences or "00,08"), scans=args.scans or 100,
                             seed=args.seed, scanner=ScannerConfig(beams=args.beams, columns=args.columns or 2048),
                             image_hw=args.image_size or (376, 1241))
    total = len(config.sequences) * config.scans
    from ..locks import folder_lock

    with folder_lock(args.out, "data synth --out"), tqdm(total=total, unit="scan", desc="pyfu data synth") as bar:
        if args.layout == "pandaset":
            stats = write_pandaset(args.out, config, overwrite=args.overwrite, progress=bar.update)
        else:
            stats = write_dataset(args.out, config, workers=max(1, args.workers), overwrite=args.overwrite,
                                  progress=bar.update)
    rate = total / max(bar.format_dict["elapsed"], 1e-9)
    print(f"wrote {total} scans ({', '.join(config.sequences)}, {args.layout} layout) to {args.out} "
          f"at {rate:.1f} scans/s")
    print(f"range-image normalisation (stats.json): means {stats['means']} stds {stats['stds']}")
    return 0


def _is_pandaset(root: Path, sequences: list[str]) -> bool:
    """PandaSet layout: ROOT/SEQ/lidar/ rather than ROOT/sequences/SEQ/velodyne/."""
    return bool(sequences) and all((root / seq / "lidar").is_dir() for seq in sequences)


def _pandaset_projections(root: Path, sequences: list[str], view: dict, max_scans: int, axes: list | None = None):
    """PandaSet: Pandar64 points in the sensor frame and whether the front camera sees them; the
    camera's optical axis in the lidar frame of each frame used is appended to ``axes``."""
    from ..data import pandaset

    for seq in sequences:
        frames = pandaset.list_frames(root / seq)
        if not frames:
            raise DataError(f"{root / seq / 'lidar'}: no scans")
        picks = np.unique(np.linspace(0, len(frames) - 1, min(max_scans, len(frames))).round().astype(int))
        for i in picks:
            frame = pandaset.load_frame(root / seq, frames[i], labels=False)
            if axes is not None:
                axes.append(frame.camera_axis)
            yield _project(frame.points, view), frame.in_view


def _scan_projections(root: Path, sequences: list[str], view: dict, max_scans: int, axes: list | None = None):
    from ..geometry.calibration import load_kitti_calib
    from ..geometry.camera import project_to_image
    from ..data.semantic_kitti import list_frames, read_scan
    from .eval_labels_cmd import image_size

    if _is_pandaset(root, sequences):
        yield from _pandaset_projections(root, sequences, view, max_scans, axes)
        return
    for seq in sequences:
        frames = list_frames(root, seq)
        if not frames:
            raise DataError(f"{root / 'sequences' / seq / 'velodyne'}: no scans")
        calib = load_kitti_calib(frames[0].calib)
        picks = np.unique(np.linspace(0, len(frames) - 1, min(max_scans, len(frames))).round().astype(int))
        for i in picks:
            frame = frames[i]
            points = read_scan(frame.scan)
            _, in_view = project_to_image(points[:, :3], calib.P2, calib.Tr, image_size(frame.image))
            yield _project(points, view), in_view


def _camera_yaw(axes: list, forward: str) -> dict | None:
    """The camera's mean optical axis in the lidar frame (from the data's poses), its yaw in the
    range view of ``forward`` and the sensor axis nearest to it; None without PandaSet poses."""
    from ..geometry.spherical import forward_left

    if not axes:
        return None
    axis = np.mean(np.asarray(axes, dtype=np.float64), axis=0)
    axis /= np.linalg.norm(axis)
    ahead, left = forward_left(axis[None, :], forward)
    nearest = {"+x": axis[0], "-x": -axis[0], "+y": axis[1], "-y": -axis[1]}
    return {"axis": [round(float(v), 4) for v in axis], "yaw_deg": round(float(np.degrees(-np.arctan2(left[0], ahead[0]))), 2),
            "nearest_axis": max(nearest, key=nearest.get)}


def _overlap_scan_count(root: Path, sequences: list[str], max_scans: int) -> int:
    """How many scans :func:`_scan_projections` will read (for the progress bar's total)."""
    if _is_pandaset(root, sequences):
        from ..data import pandaset

        counts = [len(pandaset.list_frames(root / seq)) for seq in sequences]
    else:
        from ..data.semantic_kitti import list_frames

        counts = [len(list_frames(root, seq)) for seq in sequences]
    return sum(min(max_scans, n) for n in counts)


def run_overlap(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from ..geometry.camera import overlap_crop_from_scans
    from ..specs import Crop
    from .phases import interactive

    if args.max_scans < 1:
        raise PyfuError(f"--max-scans must be at least 1, got {args.max_scans}")
    if args.margin < 0:
        raise PyfuError(f"--margin must be 0 or more pixels, got {args.margin}")
    sequences = [s for item in args.sequences for s in item.split(",") if s]
    view = _range_view(args, args.dataset, pandaset=_is_pandaset(args.dataset, sequences))
    axes: list = []
    scans = _scan_projections(args.dataset, sequences, view, args.max_scans, axes)
    show = interactive()  # a bar on a terminal only: logs and the error message's first line stay clean
    total = _overlap_scan_count(args.dataset, sequences, args.max_scans) if show else None
    with tqdm(scans, total=total, unit="scan", desc="pyfu data overlap", disable=not show, leave=False,
              file=sys.stderr) as bar:
        crop = overlap_crop_from_scans(bar, args.margin)
    camera = _camera_yaw(axes, view["forward"])
    if camera is not None and abs(camera["yaw_deg"]) > 45.0:
        raise DataError(f"{args.dataset}: the camera's optical axis in the lidar frame (from the poses) is "
                        f"{camera['axis']}, {camera['yaw_deg']:+g}° from yaw 0 of the range view (forward axis "
                        f"{view['forward']}): the data's lidar frame is not the one assumed; rerun with "
                        f"--forward-axis {camera['nearest_axis']} and set data.range_image.forward_axis to it")
    if args.centred:
        half = max(view["width"] / 2 - crop.left, crop.left + crop.width - view["width"] / 2)
        left = max(int(np.floor(view["width"] / 2 - half)), 0)
        crop = Crop(crop.top, left, crop.height, min(view["width"] - 2 * left, view["width"]))
    centred = 2 * crop.left + crop.width == view["width"]
    range_image = {"height": view["height"], "width": view["width"],
                   "fov_up_deg": view["fov_up"], "fov_down_deg": view["fov_down"]}
    if view["beam_table"] is not None:
        range_image["beam_table"] = view["beam_table"]
    if args.forward_axis is not None:
        range_image["forward_axis"] = args.forward_axis
    result = {"overlap": {"top": crop.top, "left": crop.left, "height": crop.height, "width": crop.width},
              "range_image": range_image, "centred": centred, "forward_axis": view["forward"]}
    if camera is not None:
        result["camera"] = camera
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    o, r = result["overlap"], result["range_image"]
    rows = f"rows per laser of {r['beam_table']}" if "beam_table" in r else "uniform rows"
    print(f"# overlap of {', '.join(sequences)} in a {r['height']}x{r['width']} range view "
          f"(fov {r['fov_up_deg']:+g}° ... {r['fov_down_deg']:+g}°, {rows}, yaw 0 on {view['forward']}); "
          f"horizontally centred: {'yes' if centred else 'no'}")
    if camera is not None:
        print(f"# camera optical axis in the lidar frame (from the poses): {camera['axis']}, "
              f"yaw {camera['yaw_deg']:+g}° in the range view")
    extra = "".join(f", {k}: {r[k]}" for k in ("beam_table", "forward_axis") if k in r)
    print("data:")
    print(f"  range_image: {{height: {r['height']}, width: {r['width']}, fov_up_deg: {r['fov_up_deg']}, "
          f"fov_down_deg: {r['fov_down_deg']}{extra}}}")
    print(f"  overlap: {{top: {o['top']}, left: {o['left']}, height: {o['height']}, width: {o['width']}}}")
    return 0


def _panel(image: np.ndarray, width: int, title: str, min_row_px: int = 1) -> np.ndarray:
    """Resize an RGB panel to ``width`` (nearest, rows at least ``min_row_px`` tall) and title it."""
    import cv2  # here, not at start-up of every command

    h, w = image.shape[:2]
    height = max(int(round(h * width / w)), h * min_row_px)
    panel = cv2.resize(image, (width, height), interpolation=cv2.INTER_NEAREST)
    bar = np.full((18, width, 3), 255, dtype=np.uint8)
    cv2.putText(bar, title, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([bar, panel], axis=0)


def check_render_arguments(args: argparse.Namespace) -> None:
    """Refuse a ``--out`` that is a folder or names no picture format, a bad ``--overlap`` or ``--frame``."""
    out = Path(args.out)
    if out.is_dir():
        raise PyfuError(f"--out {out} is a folder; name the picture file, e.g. {out / 'frame.png'}")
    if out.suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise PyfuError(f"--out {out}: name a .png or .jpg file (the extension picks the format)")
    if args.frame < 0:
        raise PyfuError(f"--frame must be 0 or more, got {args.frame}")
    if args.overlap:
        parts = args.overlap.split(",")
        if len(parts) != 4 or not all(p.strip().isdigit() for p in parts) or int(parts[2]) < 1 or int(parts[3]) < 1:
            raise PyfuError(f"--overlap {args.overlap!r}: give TOP,LEFT,HEIGHT,WIDTH as whole pixels, "
                            "HEIGHT and WIDTH at least 1")


def run_render(args: argparse.Namespace) -> int:
    import cv2  # here, not at start-up of every command

    from ..data._io import read_image, read_rgb, write_image_atomic
    from ..data.label_config import load_label_config
    from ..data.semantic_kitti import frame_paths, read_label, read_scan
    from ..geometry.calibration import load_kitti_calib
    from ..geometry.camera import project_to_image
    from ..palette import colourise  # distinct class colours, as in every picture

    check_render_arguments(args)
    labels_cfg = load_label_config(args.config)
    paths = frame_paths(args.dataset, args.sequence, args.frame)
    points = read_scan(paths.scan)
    train = (labels_cfg.map_labels(read_label(paths.label, len(points))[0]) if paths.label.exists()
             else np.zeros(len(points), dtype=np.int64))
    view = _range_view(args, args.dataset)
    proj = _project(points, view)
    width = max(view["width"], 640)
    panels = []
    if paths.image.is_file():
        image = read_rgb(paths.image)
        calib = load_kitti_calib(paths.calib)
        uv, in_view = project_to_image(points[:, :3], calib.P2, calib.Tr, image.shape[:2])
        overlay = image.copy()
        pix = np.floor(uv[in_view]).astype(int)
        overlay[pix[:, 1], pix[:, 0]] = colourise(labels_cfg, train[in_view])
        width = max(width, image.shape[1])
        panels.append(_panel(overlay, width, f"camera {paths.image.name} + projected points (by label)"))
        if paths.camera_label.is_file():
            cam = labels_cfg.map_labels(read_image(paths.camera_label, cv2.IMREAD_UNCHANGED))
            panels.append(_panel(colourise(labels_cfg, cam), width, "camera labels"))
    range_labels = np.where(proj.mask, train[np.maximum(proj.index_image, 0)], 0)
    by_label = colourise(labels_cfg, range_labels)
    depth = np.clip(proj.range_image / 60.0, 0, 1)
    by_range = cv2.applyColorMap((255 * (1 - depth)).astype(np.uint8), cv2.COLORMAP_TURBO)[:, :, ::-1].copy()
    by_range[~proj.mask] = 0
    if args.overlap:
        top, left, h, w = (int(v) for v in args.overlap.split(","))
        for img in (by_label, by_range):
            cv2.rectangle(img, (left, top), (left + w - 1, top + h - 1), (255, 255, 255), 1)
    rows = 4  # range rows at least 4 px tall: the range view is very wide
    panels.append(_panel(by_label, width, f"range image {view['height']}x{view['width']} by label", rows))
    panels.append(_panel(by_range, width, "range image by range (near red, far blue, empty black)", rows))
    picture = np.concatenate(panels, axis=0)
    write_image_atomic(args.out, cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
    print(f"wrote {args.out} ({picture.shape[1]}x{picture.shape[0]})")
    return 0
