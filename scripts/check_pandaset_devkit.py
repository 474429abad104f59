"""Open a PandaSet-layout root with the official PandaSet development kit and compare what it
reads with what PyFu's PandaSet reader returns (issue 22's "Done when" check).

The dev kit (github.com/scaleapi/pandaset-devkit, python/) is not a dependency of PyFu: install
it outside the project, e.g.::

    python3 -m venv /tmp/devkit && /tmp/devkit/bin/pip install pandas numpy Pillow transforms3d
    /tmp/devkit/bin/pip install --no-deps PANDASET_DEVKIT/python
    pyfu data synth --layout pandaset --out /tmp/ps --sequences 001,002 --scans 4
    .venv/bin/python scripts/check_pandaset_devkit.py --root /tmp/ps --devkit-python /tmp/devkit/bin/python \
        --calibration PANDASET_DEVKIT/docs/static_extrinsic_calibration.yaml

Run with the project's Python: it writes the reader's output for every frame to a temporary
``.npz``, then runs itself with ``--devkit-python`` (``--devkit-side``), where
``pandaset.DataSet(root)[seq].load()`` reads the same files and every quantity is compared.
Exit status 0 when all agree, 1 otherwise; one line per check.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

#: Largest allowed differences: metres for float64 positions, float32 rounding for the reader's
#: float32 points, the pixel positions and the transform entries.
TOLERANCE = {"xyz64": 1e-9, "xyz32": 1e-4, "uv": 1e-6, "transform": 1e-9}


def _project_side(root: Path, calibration: Path | None) -> dict[str, np.ndarray]:
    """PyFu's reader on every frame of every sequence: arrays keyed ``SEQ/FRAME/what``."""
    from pyfu_registry.data import pandaset
    from pyfu_registry.geometry.pandaset_geometry import FRONT_CAMERA_FROM_LIDAR, world_to_sensor

    out: dict[str, np.ndarray] = {}
    sequences = sorted(p.name for p in root.iterdir() if (p / "lidar").is_dir())
    out["sequences"] = np.array(sequences)
    for seq in sequences:
        for frame in pandaset.list_frames(root / seq):
            data = pandaset.load_frame(root / seq, frame)
            files = pandaset.frame_files(root / seq, frame)
            key = f"{seq}/{frame}"
            lidar = pandaset._read_pickle(files["lidar"])
            keep = lidar["d"].to_numpy() == pandaset.PANDAR64
            lidar_pose = pandaset.read_pose(files["lidar_poses"], frame)
            out[f"{key}/xyz32"] = data.points[:, :3]
            out[f"{key}/xyz64"] = world_to_sensor(lidar[["x", "y", "z"]].to_numpy(np.float64)[keep], lidar_pose)
            out[f"{key}/remission"] = data.points[:, 3]
            out[f"{key}/labels"] = data.raw_labels
            out[f"{key}/image"] = data.image
            out[f"{key}/uv"] = data.pixels_uv
            out[f"{key}/in_view"] = data.in_view
            camera_pose = pandaset.read_pose(files["camera_poses"], frame)
            out[f"{key}/lidar_pose"] = _pose_vector(lidar_pose)
            out[f"{key}/camera_pose"] = _pose_vector(camera_pose)
        intrinsics = pandaset.read_intrinsics(pandaset.frame_files(root / seq, 0)["intrinsics"])
        out[f"{seq}/intrinsics"] = np.array([intrinsics[k] for k in ("fx", "fy", "cx", "cy")])
    extrinsic = FRONT_CAMERA_FROM_LIDAR
    if calibration is not None:  # the dev kit's own file, when given: read it rather than our copy
        import yaml

        extrinsic = yaml.safe_load(calibration.read_text())["front_camera"]["extrinsic"]["transform"]
    out["calibration"] = np.array([extrinsic["rotation"][k] for k in "wxyz"]
                                  + [extrinsic["translation"][k] for k in "xyz"], dtype=np.float64)
    return out


def _pose_vector(pose: dict) -> np.ndarray:
    return np.array([pose["position"][k] for k in "xyz"] + [pose["heading"][k] for k in "wxyz"], dtype=np.float64)


def _devkit_side(root: Path, arrays: Path) -> int:
    """Read ``root`` with the dev kit and compare with the project's arrays; print one line per check."""
    import pandaset  # the dev kit
    from pandaset import geometry

    ours = np.load(arrays, allow_pickle=False)
    failures = 0

    def check(name: str, ok: bool, detail: str) -> None:
        nonlocal failures
        failures += not ok
        print(f"{'ok  ' if ok else 'FAIL'} {name}: {detail}")

    dataset = pandaset.DataSet(str(root))
    sequences = [str(s) for s in ours["sequences"]]
    check("sequences", sorted(dataset.sequences()) == sequences, f"dev kit {sorted(dataset.sequences())}")
    worst = {"xyz64": 0.0, "xyz32": 0.0, "uv": 0.0, "image": 0, "pose": 0.0, "intrinsics": 0.0, "extrinsic": 0.0}
    same = {"labels": True, "in_view": True, "remission": True, "t_float64": True, "t_distinct": True,
            "cuboids": True, "lengths": True}
    frames = 0
    for seq_name in sequences:
        seq = dataset[seq_name].load()  # the "Done when": Sequence.load() reads every file
        seq.lidar.set_sensor(0)
        camera = seq.camera["front_camera"]
        n = len(seq.lidar.data)
        same["lengths"] &= (n == len(seq.lidar.poses) == len(seq.lidar.timestamps) == len(camera.data)
                            == len(camera.poses) == len(seq.semseg.data) == len(seq.cuboids.data)
                            == len(seq.gps.data) == len(seq.timestamps.data))
        k = camera.intrinsics
        worst["intrinsics"] = max(worst["intrinsics"], float(np.abs(
            np.array([k.fx, k.fy, k.cx, k.cy]) - ours[f"{seq_name}/intrinsics"]).max()))
        for frame in range(n):
            key = f"{seq_name}/{frame}"
            frames += 1
            points = seq.lidar[frame]                       # Pandar64 rows only (set_sensor(0))
            ego = geometry.lidar_points_to_ego(points[["x", "y", "z"]].to_numpy(), seq.lidar.poses[frame])
            worst["xyz64"] = max(worst["xyz64"], float(np.abs(ego - ours[f"{key}/xyz64"]).max()))
            worst["xyz32"] = max(worst["xyz32"], float(np.abs(ego - ours[f"{key}/xyz32"]).max()))
            same["remission"] &= bool(np.allclose(points["i"].to_numpy() / 255.0, ours[f"{key}/remission"], atol=1e-7))
            labels = seq.semseg[frame]["class"].to_numpy()[points.index.to_numpy()]
            same["labels"] &= bool(np.array_equal(labels.astype(np.int64), ours[f"{key}/labels"]))
            t = points["t"].to_numpy()
            same["t_float64"] &= t.dtype == np.float64
            same["t_distinct"] &= len(np.unique(t)) > 1
            cuboids = seq.cuboids[frame]
            same["cuboids"] &= {"uuid", "label", "yaw", "position.x", "dimensions.x"} <= set(cuboids.columns)
            image = np.asarray(camera[frame].convert("RGB"))
            worst["image"] = max(worst["image"], int(np.abs(image.astype(int) - ours[f"{key}/image"].astype(int)).max()))
            uv, _, index = geometry.projection(points[["x", "y", "z"]].to_numpy(), camera[frame], camera.poses[frame],
                                               camera.intrinsics)
            in_view = np.zeros(len(points), dtype=bool)
            in_view[index] = True
            # The dev kit keeps 0 < u < W; PyFu 0 <= u < W (pixel i covers [i, i + 1)): equal off the edge.
            same["in_view"] &= bool(np.array_equal(in_view, ours[f"{key}/in_view"]))
            if len(index):
                worst["uv"] = max(worst["uv"], float(np.abs(uv - ours[f"{key}/uv"][index]).max()))
            for what, pose in (("lidar_pose", seq.lidar.poses[frame]), ("camera_pose", camera.poses[frame])):
                vector = np.array([pose["position"][c] for c in "xyz"] + [pose["heading"][c] for c in "wxyz"])
                worst["pose"] = max(worst["pose"], float(np.abs(vector - ours[f"{key}/{what}"]).max()))
            # The front camera relative to the lidar, from the poses, against the static calibration.
            lidar_to_camera = (np.linalg.inv(geometry._heading_position_to_mat(camera.poses[frame]["heading"],
                                                                                camera.poses[frame]["position"]))
                               @ geometry._heading_position_to_mat(seq.lidar.poses[frame]["heading"],
                                                                   seq.lidar.poses[frame]["position"]))
            calib = ours["calibration"]
            static = geometry._heading_position_to_mat(dict(zip("wxyz", calib[:4])), dict(zip("xyz", calib[4:])))
            worst["extrinsic"] = max(worst["extrinsic"], float(np.abs(lidar_to_camera - static).max()))
        dataset.unload(seq_name)
    check("Sequence.load()", True, f"{len(sequences)} sequences, {frames} frames loaded by the dev kit")
    check("frame counts", same["lengths"], "lidar, poses, timestamps, images, semseg, cuboids, gps, meta agree")
    check("points (float64, PyFu's world_to_sensor)", worst["xyz64"] <= TOLERANCE["xyz64"], f"max |diff| {worst['xyz64']:.3g} m")
    check("points (the reader's float32)", worst["xyz32"] <= TOLERANCE["xyz32"], f"max |diff| {worst['xyz32']:.3g} m")
    check("remission = i / 255", same["remission"], "equal")
    check("labels", same["labels"], "identical" if same["labels"] else "differ")
    check("images", worst["image"] == 0, f"max |diff| {worst['image']} (PIL vs OpenCV JPEG decoding)")
    check("in view of the front camera", same["in_view"], "identical sets" if same["in_view"] else "differ")
    check("pixel positions", worst["uv"] <= TOLERANCE["uv"], f"max |diff| {worst['uv']:.3g} px")
    check("poses", worst["pose"] == 0.0, f"max |diff| {worst['pose']:.3g}")
    check("intrinsics", worst["intrinsics"] == 0.0, f"max |diff| {worst['intrinsics']:.3g}")
    check("front camera vs the static calibration", worst["extrinsic"] <= TOLERANCE["transform"],
          f"max |diff| of inv(camera pose) @ lidar pose {worst['extrinsic']:.3g}")
    check("point times", same["t_float64"] and same["t_distinct"], "float64, distinct within a sweep"
          if same["t_float64"] and same["t_distinct"] else f"float64 {same['t_float64']}, distinct {same['t_distinct']}")
    check("cuboids", same["cuboids"], "annotations/cuboids/ frames with the documented columns")
    return 1 if failures else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", required=True, type=Path, help="a PandaSet-layout root (ROOT/SEQ/...)")
    parser.add_argument("--devkit-python", help="Python interpreter with the dev kit installed")
    parser.add_argument("--calibration", type=Path, help="the dev kit's docs/static_extrinsic_calibration.yaml")
    parser.add_argument("--devkit-side", type=Path, metavar="NPZ", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.devkit_side is not None:
        return _devkit_side(args.root, args.devkit_side)
    if not args.devkit_python:
        parser.error("--devkit-python is required")
    with tempfile.TemporaryDirectory() as tmp:
        arrays = Path(tmp) / "pyfu_reader.npz"
        np.savez(arrays, **_project_side(args.root, args.calibration))
        print(f"# PyFu's reader: {json.dumps(str(args.root))}; dev kit: {args.devkit_python}")
        return subprocess.call([args.devkit_python, __file__, "--root", str(args.root), "--devkit-side", str(arrays)])


if __name__ == "__main__":
    sys.exit(main())
