"""The rendered pretraining corpus (prior/corpus.py): files, labels against the geometry,
determinism, resume, and renders against SimStation's cameras."""

import json
import shutil

import numpy as np
import pytest
import torch
from pydrake.math import RigidTransform, RollPitchYaw

from forcerft_drake.errors import ForceRFTError
from forcerft_drake.prior.corpus import (
    CORPUS_SEED,
    IMAGE_SIZE,
    INK_GRID,
    INK_REGION,
    INK_SIDE,
    MODES,
    TARGET_SIZE,
    TARGETS,
    TASK_IDS,
    TASK_NAMES,
    ArmModel,
    CorpusRenderer,
    fixture_point,
    fixture_pose,
    ink_coverage,
    load_corpus,
    mm_per_pixel,
    render_corpus,
    render_shard,
    sample_scene,
    scene_from_initial_state,
)
from forcerft_drake.stations.cell import WRIST_CAMERA_FOV, WRIST_CAMERA_POSE
from forcerft_drake.stations.kinematics import X_GRIPPER_TCP
from forcerft_drake.stations.sim_station import SimStation
from forcerft_drake.tasks import make_task
from forcerft_drake.tasks.insertion import grasp_transform

torch.set_num_threads(1)
SAMPLES, SHARD = 6, 4  # two shards per task: 4 train samples, 2 validation samples


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    return render_corpus(tmp_path_factory.mktemp("corpus"), SAMPLES, shard_size=SHARD,
                         progress=False)


def _shard(corpus, task, k):
    with np.load(corpus / task / f"shard_{k:05d}.npz") as data:
        return {key: data[key] for key in data.files}


def test_files_shapes_and_manifest(corpus):
    manifest = json.loads((corpus / "corpus.json").read_text())
    assert manifest["targets"] == {k: [s.start, s.stop] for k, s in TARGETS.items()}
    assert manifest["cameras"]["width"] == manifest["cameras"]["height"] == IMAGE_SIZE
    assert manifest["complete"] and manifest["first_seed"] == CORPUS_SEED
    for task in TASK_NAMES:
        sizes = []
        for k in (0, 1):
            data = _shard(corpus, task, k)
            n = len(data["seed"])
            sizes.append(n)
            for key in ("ext", "wrist"):
                assert data[key].shape == (n, IMAGE_SIZE, IMAGE_SIZE, 3)
                assert data[key].dtype == np.uint8 and data[key].std() > 5
            assert data["targets"].shape == data["mask"].shape == (n, TARGET_SIZE)
            assert data["targets"].dtype == np.float32 and data["mask"].dtype == bool
            assert data["task"].dtype == np.int8 and np.all(data["task"] == TASK_IDS[task])
            assert data["seed"].dtype == np.int64
            np.testing.assert_array_equal(data["seed"], CORPUS_SEED + SHARD * k + np.arange(n))
            assert np.all(np.isfinite(data["targets"]))
        assert sizes == [SHARD, SAMPLES - SHARD]


def test_masks_per_task(corpus):
    for task in TASK_NAMES:
        data = _shard(corpus, task, 0)
        mask, targets = data["mask"], data["targets"]
        released = data["mode"] == MODES.index("released")
        for name in ("fixture_in_tcp", "fixture_in_base", "fixture_in_object", "tcp_in_base",
                     "gripper"):
            assert mask[:, TARGETS[name]].all()
        assert (mask[:, TARGETS["ink"]] == (task == "wiping")).all()
        assert (mask[:, TARGETS["fixture_yaw"]] == (task != "ring_on_peg")).all()
        np.testing.assert_array_equal(mask[:, TARGETS["grasp"]].all(1), ~released)
        assert not mask[:, TARGETS["grasp"]][released].any()
        if task != "wiping":
            assert np.all(targets[:, TARGETS["ink"]] == 0)


def test_labels_follow_the_geometry(corpus):
    """fixture_in_tcp rotated by the TCP's orientation is fixture_in_base; the TCP, the
    fixture and the grasp agree with the task's initial state; the held object's reference
    point sits where the grasp says."""
    arm = ArmModel()
    checked_initial = 0
    for task_name in TASK_NAMES:
        task = make_task(task_name)
        for k in (0, 1):
            data = _shard(corpus, task_name, k)
            for i, seed in enumerate(data["seed"]):
                t = data["targets"][i].astype(float)
                _, targets, _, mode = sample_scene(task, int(seed), arm)
                np.testing.assert_array_equal(targets, data["targets"][i])
                assert mode == data["mode"][i]
                X_tcp = arm.tcp_pose()
                R = X_tcp.rotation().matrix()
                in_tcp, in_base = t[TARGETS["fixture_in_tcp"]], t[TARGETS["fixture_in_base"]]
                np.testing.assert_allclose(R @ in_tcp, in_base, atol=1e-6)
                tcp = t[TARGETS["tcp_in_base"]]
                np.testing.assert_allclose(tcp[:3], X_tcp.translation(), atol=1e-6)
                assert np.hypot(tcp[3], tcp[4]) == pytest.approx(1.0, abs=1e-6)
                init = task.sample_initial_state(int(seed))
                F = fixture_point(task, fixture_pose(task, init))
                np.testing.assert_allclose(tcp[:3] + in_base, F, atol=1e-6)
                grasp = init.params["grasp"]
                if data["mask"][i, TARGETS["grasp"]].all():
                    np.testing.assert_allclose(t[TARGETS["grasp"]],
                                               [grasp["dx"], grasp["dz"], grasp["tilt"]],
                                               atol=1e-7)
                    # object reference point = TCP @ grasp origin
                    offset = R @ grasp_transform(grasp).translation()
                    np.testing.assert_allclose(in_base - t[TARGETS["fixture_in_object"]],
                                               offset, atol=1e-6)
                if MODES[mode] == "initial":
                    checked_initial += 1
                    np.testing.assert_allclose(tcp[:3], init.tcp_pose[:3], atol=1e-5)
                    yaw = init.tcp_pose[5]
                    np.testing.assert_allclose(tcp[3:], [np.sin(yaw), np.cos(yaw)], atol=1e-5)
                    R_init = RollPitchYaw(init.tcp_pose[3:]).ToRotationMatrix().matrix()
                    np.testing.assert_allclose(R_init @ in_tcp, in_base, atol=1e-5)
                    assert t[TARGETS["gripper"]][0] == pytest.approx(init.gripper_width)
                if task_name == "plug_insertion":
                    relative = 4 * (init.params["socket"][3] - np.arctan2(tcp[3], tcp[4]))
                    np.testing.assert_allclose(t[TARGETS["fixture_yaw"]],
                                               [np.sin(relative), np.cos(relative)], atol=1e-5)
    assert checked_initial > 0


def test_ink_coverage_is_the_area_fraction():
    board = [0.5, 0.0, 0.01]
    step = np.asarray(INK_REGION) / INK_GRID
    cells = np.array([[0.45, -0.1], [0.55, 0.12], [0.5, 0.0]])  # the last on four grid cells
    coverage = ink_coverage(cells, board)
    assert coverage.shape == (INK_GRID * INK_GRID,)
    assert coverage.sum() * step.prod() == pytest.approx(len(cells) * INK_SIDE ** 2)
    centre = coverage.reshape(INK_GRID, INK_GRID)[1:3, 1:3]
    np.testing.assert_allclose(centre, INK_SIDE ** 2 / 4 / step.prod(), rtol=1e-9)
    assert ink_coverage(np.zeros((0, 2)), board).sum() == 0


def test_rendering_twice_gives_the_same_shard(corpus):
    for task in TASK_NAMES:
        stored = _shard(corpus, task, 1)
        again = render_shard(make_task(task), stored["seed"])
        for key, value in stored.items():
            np.testing.assert_array_equal(again[key], value, err_msg=f"{task} {key}")


def test_resume_renders_only_the_missing_shard(corpus, tmp_path):
    copy = tmp_path / "corpus"
    shutil.copytree(corpus, copy)
    missing = copy / "ring_on_peg" / "shard_00000.npz"
    original = _shard(copy, "ring_on_peg", 0)
    missing.unlink()
    others = {p: p.stat().st_mtime_ns for p in copy.glob("*/*.npz")}
    render_corpus(copy, SAMPLES, shard_size=SHARD, progress=False)
    assert {p: p.stat().st_mtime_ns for p in others} == others
    redone = _shard(copy, "ring_on_peg", 0)
    for key, value in original.items():
        np.testing.assert_array_equal(redone[key], value, err_msg=key)
    timing = json.loads((copy / "corpus.json").read_text())["timing_this_call"]
    assert timing == {"ring_on_peg": pytest.approx(timing["ring_on_peg"])}
    assert timing["ring_on_peg"]["samples"] == SHARD
    with pytest.raises(ForceRFTError, match="shard_size"):
        render_corpus(copy, SAMPLES, shard_size=SHARD + 1, progress=False)


def test_load_corpus_splits(corpus):
    train, val = load_corpus(corpus, split="train"), load_corpus(corpus, split="val")
    assert len(train["seed"]) == 3 * SHARD and len(val["seed"]) == 3 * (SAMPLES - SHARD)
    for split, first in ((train, CORPUS_SEED), (val, CORPUS_SEED + SHARD)):
        assert split["seed"].min() == first
        assert split["ext"].shape[1:] == (IMAGE_SIZE, IMAGE_SIZE, 3)
        assert split["layout"] == {k: (s.start, s.stop) for k, s in TARGETS.items()}
        assert split["task_names"] == TASK_NAMES
    assert set(np.unique(val["task"])) == set(TASK_IDS.values())
    only = load_corpus(corpus, tasks=["wiping"], split="val")
    assert np.all(only["task"] == TASK_IDS["wiping"])


@pytest.mark.parametrize("task_name", TASK_NAMES)
def test_render_matches_the_sim_station(task_name):
    """The corpus renders a task's initial state as SimStation's cameras see it, and a 2 mm
    shift of the fixture is visible (the comparison can fail)."""
    task = make_task(task_name)
    init = task.sample_initial_state(CORPUS_SEED + 17)
    station = SimStation(task, init)
    context = station.CreateDefaultContext()
    station.set_initial_state(context)
    renderer = CorpusRenderer(task)
    scene = scene_from_initial_state(task, init, ArmModel())
    rendered = renderer.render(scene)

    def close(a, b) -> bool:  # at most 4 pixels visibly off
        diff = np.abs(a.astype(int) - b).max(axis=-1)
        return diff.mean() < 0.01 and np.count_nonzero(diff > 10) <= 4

    for port, image in zip(("camera_ext", "camera_wrist"), rendered, strict=True):
        assert close(np.asarray(station.GetOutputPort(port).Eval(context).data), image), port
    fixture = next(name for name in scene.poses if name != task.held_object)
    scene.poses[fixture] = RigidTransform([0.002, 0.002, 0]) @ scene.poses[fixture]
    shifted = renderer.render(scene)
    assert not all(close(a, b) for a, b in zip(shifted, rendered, strict=True))


def test_mm_per_pixel():
    figures = mm_per_pixel()
    wrist = figures["wrist_tcp_50mm_above"]
    # Along image columns the camera's x axis is level, so one pixel is depth / focal there.
    X_tcp = RigidTransform(RollPitchYaw(np.pi, 0, 0), [0.5, 0.0, 0.05])
    X_cam = X_tcp @ X_GRIPPER_TCP.inverse() @ WRIST_CAMERA_POSE
    depth = (X_cam.inverse() @ np.array([0.5, 0.0, 0.0]))[2]
    focal = IMAGE_SIZE / 2 / np.tan(WRIST_CAMERA_FOV / 2)
    assert wrist["columns"] == pytest.approx(1e3 * depth / focal, rel=1e-3)
    assert 1.4 < wrist["columns"] < wrist["rows"] < 2.2
    lo, hi = figures["ext_workspace"]["rows"]
    assert 5 < lo < hi < 12


@pytest.mark.parametrize("task_name", TASK_NAMES)
def test_keypoints_are_where_the_cameras_see_the_points(task_name):
    """The keypoint pixels computed from a sample's labels equal the projection of the
    fixture and the held object through the rendered scene's own camera poses."""
    from forcerft_drake.prior.corpus import (
        KEYPOINTS,
        _ext_camera,
        fixture_point,
        keypoints,
        sample_scene,
    )
    from forcerft_drake.stations.cameras import project
    from forcerft_drake.stations.cell import (
        EXTERNAL_CAMERA_FOV,
        WRIST_CAMERA_FOV,
        WRIST_CAMERA_POSE,
    )

    task = make_task(task_name)
    renderer = CorpusRenderer(task)
    arm = ArmModel()
    checked = 0
    for seed in range(CORPUS_SEED, CORPUS_SEED + 6):
        scene, targets, mask, _ = sample_scene(task, seed, arm, lights=0)
        uv, valid = keypoints(targets[None], mask[None], scene.ext_jitter[None])
        renderer.render(scene)
        plant, pc = renderer.plant, renderer.plant_context
        X_WC = plant.EvalBodyPoseInWorld(pc, plant.GetBodyByName("gripper_base")) \
            @ WRIST_CAMERA_POSE
        fixture = next(name for name in scene.poses if name != task.held_object)
        F = fixture_point(task, scene.poses[fixture])
        truth = {("fixture", "wrist"): project(X_WC, WRIST_CAMERA_FOV, 128, 128, F[None])[0]}
        truth[("fixture", "ext")] = project(_ext_camera(scene.ext_jitter), EXTERNAL_CAMERA_FOV,
                                            128, 128, F[None])[0]
        for k, name in enumerate(KEYPOINTS):
            if name in truth and valid[0, k]:
                np.testing.assert_allclose(uv[0, k], truth[name], atol=0.05)
                checked += 1
    assert checked >= 6
