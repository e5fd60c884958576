"""What a LeRobotDataset must hold for the force prior (R1, R3, R5), checked feature by feature
(``forcerft check-dataset``, issue 15 item 3).

The features, their units and frames (docs/prior.md, "Datasets for the prior"):

- ``observation.images.ext``, ``observation.images.wrist``: RGB frames (H, W, 3), video or
  image, of the external and the wrist camera;
- ``observation.state`` (7): TCP position x y z in the robot base frame (m), its orientation as
  roll pitch yaw (rad, Drake's extrinsic X-Y-Z), the gripper opening between the fingertips (m);
- ``observation.wrench`` (6): force fx fy fz (N) and moment tx ty tz (N m) that the environment
  exerts on the tool, moments about the TCP, both in the base frame, tool load compensated and
  low-pass filtered at 8 Hz (R1);
- ``action`` (7): the absolute TCP target and gripper command, in the state's coordinates; the
  prior learns it relative to the state (R3);
- 30 frames a second (f_m, R5) and an instruction (the dataset's task).

Each problem is one line naming the feature; the data checks (finite values, plausible ranges
that catch millimetres or degrees) run on the numeric columns only, so a check takes seconds
even for a large dataset (no video is decoded).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from forcerft_drake.prior.demo_data import (
    ACTION_KEY,
    IMAGE_KEYS,
    REQUIRED_SHAPES,
    STATE_KEY,
    WRENCH_KEY,
)
from forcerft_drake.systems.chunk_schedule import F_MODEL

# = demos.STATE_NAMES / WRENCH_NAMES, the names collect-demos writes (a test keeps them equal)
STATE_NAMES = ("x", "y", "z", "roll", "pitch", "yaw", "gripper")
WRENCH_NAMES = ("fx", "fy", "fz", "tx", "ty", "tz")
NAMES = {STATE_KEY: STATE_NAMES, WRENCH_KEY: WRENCH_NAMES, ACTION_KEY: STATE_NAMES}
MEANING = {
    STATE_KEY: "TCP x y z (m, base frame), roll pitch yaw (rad), gripper opening (m)",
    WRENCH_KEY: "force (N) and moment about the TCP (N m), base frame, tool load compensated",
    ACTION_KEY: "absolute TCP target x y z (m), roll pitch yaw (rad), gripper command (m)",
}
NUMERIC_DTYPES = ("float32", "float64")
IMAGE_DTYPES = ("video", "image")
# Ranges of physically plausible values; beyond them the unit is most likely wrong.
LIMITS = {"position": (2.0, "m", "mm"), "angle": (np.pi + 1e-3, "rad", "degrees"),
          "gripper": (0.2, "m", "mm"), "force": (1000.0, "N", None),
          "torque": (100.0, "N m", None)}
AXES = {STATE_KEY: ["position"] * 3 + ["angle"] * 3 + ["gripper"],
        ACTION_KEY: ["position"] * 3 + ["angle"] * 3 + ["gripper"],
        WRENCH_KEY: ["force"] * 3 + ["torque"] * 3}


def _feature_problems(features: dict) -> list[str]:
    problems = []
    for key in IMAGE_KEYS:
        feature = features.get(key)
        if feature is None:
            camera = key.rsplit(".", 1)[-1]
            problems.append(f"{key}: missing (the {camera} camera's RGB frames)")
            continue
        shape = tuple(feature.get("shape", ()))
        if feature.get("dtype") not in IMAGE_DTYPES:
            problems.append(f"{key}: dtype {feature.get('dtype')!r}, expected video or image")
        elif len(shape) != 3 or shape[2] != 3:
            problems.append(f"{key}: shape {shape}, expected (height, width, 3) RGB")
    for key, shape in REQUIRED_SHAPES.items():
        feature = features.get(key)
        if feature is None:
            problems.append(f"{key}: missing ({shape[0]}: {MEANING[key]})")
            continue
        if feature.get("dtype") not in NUMERIC_DTYPES:
            problems.append(f"{key}: dtype {feature.get('dtype')!r}, expected float32 or float64")
        if tuple(feature.get("shape", ())) != shape:
            problems.append(f"{key}: shape {tuple(feature.get('shape', ()))}, expected {shape} "
                            f"({MEANING[key]})")
        elif feature.get("names") is not None and tuple(feature["names"]) != NAMES[key]:
            problems.append(f"{key}: names {list(feature['names'])}, expected "
                            f"{list(NAMES[key])} ({MEANING[key]})")
    return problems


def _data_problems(path: Path) -> list[str]:
    """Finite values and plausible ranges of the numeric columns, one line per feature axis."""
    import pyarrow.parquet as pq

    files = sorted((path / "data").glob("*/*.parquet"))
    if not files:
        return ["data: no parquet files under data/"]
    columns = list(REQUIRED_SHAPES)
    try:
        tables = [pq.read_table(f, columns=columns) for f in files]
    except Exception as error:  # pyarrow raises its own kinds for a damaged file
        return [f"data: unreadable ({type(error).__name__}: {str(error).splitlines()[0]})"]
    problems = []
    for key in columns:
        values = np.concatenate([np.asarray(t.column(key).to_pylist(), dtype=float)
                                 for t in tables])
        if values.ndim != 2 or values.shape[1] != REQUIRED_SHAPES[key][0]:
            problems.append(f"{key}: data of shape {values.shape[1:]}, expected "
                            f"{REQUIRED_SHAPES[key]}")
            continue
        for axis, (name, kind) in enumerate(zip(NAMES[key], AXES[key], strict=True)):
            column = values[:, axis]
            bad = int(np.count_nonzero(~np.isfinite(column)))
            if bad:
                problems.append(f"{key}[{name}]: {bad} value(s) not finite")
                continue
            limit, unit, wrong_unit = LIMITS[kind]
            peak = float(np.abs(column).max()) if len(column) else 0.0
            if peak > limit:
                hint = f": is it in {wrong_unit}?" if wrong_unit else ""
                problems.append(f"{key}[{name}]: up to {peak:.4g}, beyond {limit:.4g} {unit}"
                                f"{hint}")
        if key in (STATE_KEY, ACTION_KEY) and (values[:, 6] < -0.005).any():
            problems.append(f"{key}[gripper]: negative openings down to "
                            f"{values[:, 6].min():.4g} m")
    return problems


def check_dataset(path: str | Path) -> tuple[list[str], dict]:
    """The problems of the dataset at ``path`` for the prior, one line each (empty: usable),
    and a summary of what it holds."""
    path = Path(path)
    info_file = path / "meta" / "info.json"
    if not info_file.is_file():
        return ["meta/info.json: missing (not a LeRobotDataset v3 directory)"], {}
    try:
        info = json.loads(info_file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        return [f"meta/info.json: unreadable ({type(error).__name__})"], {}
    if not isinstance(info, dict) or not isinstance(info.get("features"), dict):
        return ["meta/info.json: no features mapping"], {}
    problems = []
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3"):
        problems.append(f"codebase_version: {version or 'missing'}, expected v3.x "
                        "(lerobot's v3 layout; lerobot converts older datasets)")
    fps = info.get("fps")
    if not isinstance(fps, int | float) or round(fps) != round(F_MODEL):
        problems.append(f"fps: {fps!r}, expected {round(F_MODEL)} (the prior's model rate f_m, "
                        "R5: its 50-step chunks span 1.67 s)")
    features = info["features"]
    problems += _feature_problems(features)
    tasks = _tasks(path)
    if not tasks:
        problems.append("task: no instruction (meta/tasks.parquet is missing or empty)")
    for key in IMAGE_KEYS:
        if features.get(key, {}).get("dtype") == "video" and not any(
                (path / "videos" / key).glob("*/*.mp4")):
            problems.append(f"{key}: no video files under videos/{key}/")
    if not any(p.split(":")[0] in REQUIRED_SHAPES for p in problems):
        problems += _data_problems(path)
    if not problems:
        # lerobot's own reader: episode metadata, file layout, the action chunks' timestamps.
        from forcerft_drake.errors import ForceRFTError
        from forcerft_drake.prior.demo_data import open_demos

        try:
            open_demos(path)
        except ForceRFTError as error:
            problems.append(str(error).removeprefix(f"{path}: "))
    summary = {"episodes": info.get("total_episodes"), "frames": info.get("total_frames"),
               "fps": fps, "tasks": tasks,
               "cameras": {key.rsplit(".", 1)[-1]: tuple(features[key]["shape"][:2])
                           for key in IMAGE_KEYS if key in features
                           and len(features[key].get("shape", ())) == 3}}
    return problems, summary


def _tasks(path: Path) -> list[str]:
    file = path / "meta" / "tasks.parquet"
    if not file.is_file():
        return []
    try:
        import pyarrow.parquet as pq

        table = pq.read_table(file)
    except Exception:  # a damaged file counts as no task
        return []
    names = table.column("task").to_pylist() if "task" in table.column_names else []
    return [str(n) for n in names if str(n).strip()]
