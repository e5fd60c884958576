"""A rendered image corpus for pretraining the prior's vision backbone (issue 10).

Both cameras of the station (``camera_ext``, ``camera_wrist``: 128 x 128 RGB, the
intrinsics and extrinsics of ``SimStation``, RenderEngineVtk) over randomized scenes of the
three tasks, with geometric labels. No simulation is stepped: one render-only diagram per
shard holds the arm, the tool, the table and the task's objects, the fixture and the held
object as free bodies, and each sample sets the arm joints (by ``ArmModel.solve_ik``, seeded
at ``Q_HOME`` as ``SimStation.set_initial_state`` does) and the body poses, then renders.
The initial state of a task renders exactly as ``SimStation`` renders it (tests).

**Scenes.** Sample ``seed`` of a task starts from ``task.sample_initial_state(seed)``
(fixture pose, grasp, TCP pose, ink strokes); seeds run from ``CORPUS_SEED`` = 200,000, far
from the demonstrations' (0..~100) and the evaluations' (1000..1100). Corpus-only draws
come from their own stream, ``default_rng([CORPUS_SALT, task id, seed])``. Modes (``MODES``):
- ``initial`` (1/2): the task's initial state as drawn;
- ``approach`` (1/2 for wiping, 0.35 for the insertion tasks): the held object's reference
  point (plug / ring bottom centre, eraser felt face centre) within 5 mm (half of these) or
  30 mm laterally of the fixture's, 0-4 mm (30 %, near contact) or 4-60 mm above it; for
  wiping within 30 mm of an ink cell (60 %) or anywhere over the inkable area, the felt
  face -1.5 to +0.5 mm from the board (30 %, pressed into it) or 0-60 mm above it. The
  TCP is commanded through the *perceived* grasp as the scripted controllers do, so the
  object sits about as imperfectly as at run time. Plug yaw: aligned to the socket (modulo
  90 degrees, 1 degree of noise) in 60 %, otherwise between the initial and the aligned
  yaw; ring and eraser keep the initial yaw;
- ``inserted`` (0.075): held, within the clearance, partly or fully inserted;
- ``released`` (0.075): inserted to depth, the gripper opened part-way to fully, the TCP up
  to 60 mm above where it held the object (the object is not held: ``grasp`` is masked).
  The wiping eraser is never released.
Wiping ink: all strokes intact (35 %), a random part of the cells wiped off (45 %) or a
clean board (20 %); a cell is drawn or gone, as the station removes a cell's geometry only
when it is clean. External-camera extrinsics are perturbed in a third of the samples (3 mm,
0.3 degree per axis; ``ext_jitter``); the wrist camera's never (its mm-level labels would
carry that error). Lighting: each shard draws ``LIGHT_VARIANTS`` light sets (a tinted
headlight of 0.55-0.95 and a world-frame directional light from a random upper direction
of 0.1-0.45, and a jittered background colour); a sample uses the station's own lighting
(``light`` 0) half of the time, otherwise one of them. Colour jitter is left to training.

**Labels** (``targets`` float32, SI units, with ``mask`` saying which entries apply).
Frames: the base frame is the world (the arm's base sits at its origin); the TCP frame is
the tool's (z along the fingers, down). The fixture's reference point F: plug, the socket
entry centre (top of the hole); ring, the peg top centre; wiping, the board centre on its
writing surface. O: the held object's reference point (above).
- ``fixture_in_tcp`` (3): F - TCP in the TCP frame;
- ``fixture_in_base`` (3): F - TCP in base axes;
- ``fixture_in_object`` (3): F - O in base axes (what insertion is about);
- ``fixture_yaw`` (2): sin, cos of k (fixture yaw - TCP yaw), k the fixture's symmetry
  (socket 4, board 2; the round peg has none: masked for ring_on_peg). TCP yaw is the
  heading of the TCP's x axis in the base xy plane;
- ``tcp_in_base`` (5): TCP x, y, z, sin and cos of its yaw;
- ``grasp`` (3): the true in-hand offset as the task samples it (``grasp_transform``):
  dx along the pads (m), dz along the fingers (m), tilt about the closing axis (rad);
  masked when released;
- ``gripper`` (1): the finger opening (m);
- ``ink`` (16): a 4 x 4 grid over the board's inkable area (``INK_REGION`` around the
  board centre, rows along base x, columns along base y, row-major): the fraction of each
  grid cell's area covered by ink still drawn; wiping only.
Task ids (``task``, int8) index ``TASK_NAMES``.

**Files.** ``out_dir/<task>/shard_00000.npz`` ...: ``ext``, ``wrist`` uint8 (N,128,128,3),
``targets`` float32 (N,T), ``mask`` bool (N,T), ``task`` int8, ``seed`` int64, ``mode`` int8
(index into ``MODES``), ``light`` int8, ``ext_jitter`` float32 (N,6: translation m, then
rotation rad about the camera axes). Shard k of every task holds seeds
first_seed + k*shard_size ..., and renders the same for the same arguments (every draw
comes from the sample's or the shard's seed). ``out_dir/corpus.json``: layout, cameras,
seeds, counts, code version. **Split**: the last shard of each task is the validation set,
the others train; keep several shards per task (1000 samples with 500 a shard leave half
for validation).

**Pixels at the fixture** (``mm_per_pixel()``, from the intrinsics: focal = 64 / tan(fov/2)
px, i.e. 76.0 px wrist and 117.1 px external; the figures are the table-plane distance
per pixel step along image columns and rows, from the projection's Jacobian):
- wrist camera, TCP 50 mm above the fixture point, tool vertical: 1.59 mm/px along
  columns, 1.91 mm/px along rows (it looks obliquely at the point, 120 mm away);
- external camera over the fixtures' range (x 0.45-0.60 m, y +-0.12 m, table height):
  6.0-6.9 mm/px along columns and 7.8-10.3 mm/px along rows (rows are foreshortened: the
  camera looks down at 42-51 degrees there).
"""

from __future__ import annotations

import hashlib
import io
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.geometry import (
    Box,
    ColorRenderCamera,
    LightParameter,
    MakeRenderEngineVtk,
    RenderCameraCore,
    RenderEngineVtkParams,
    Rgba,
)
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.framework import DiagramBuilder

from forcerft_drake.errors import ForceRFTError
from forcerft_drake.model_files import (
    ERASER,
    PEG_HEIGHT,
    PEG_RADIUS,
    PLUG,
    RING_HEIGHT,
    RING_INNER,
    SOCKET_DEPTH,
    SOCKET_HOLE,
    object_path,
)
from forcerft_drake.outputs import write_atomic
from forcerft_drake.stations.cameras import make_rgbd_sensor, project
from forcerft_drake.stations.cell import (
    EXTERNAL_CAMERA_FOV,
    EXTERNAL_CAMERA_POSE,
    WRIST_CAMERA_FOV,
    WRIST_CAMERA_POSE,
)
from forcerft_drake.stations.kinematics import (
    FINGER_JOINTS,
    X_GRIPPER_TCP,
    ArmModel,
    add_arm_and_tool,
    vector_to_pose,
)
from forcerft_drake.tasks import TASKS, make_task
from forcerft_drake.tasks.base import InitialState, Task
from forcerft_drake.tasks.insertion import InsertionController, grasp_transform
from forcerft_drake.tasks.whiteboard import CELL
from forcerft_drake.tasks.wiping import INK_COLOR

CORPUS_SEED = 200_000
CORPUS_SALT = 0xC0A9
CORPUS_FORMAT = 1
MANIFEST = "corpus.json"
IMAGE_SIZE = 128
TASK_NAMES = list(TASKS)
TASK_IDS = {name: k for k, name in enumerate(TASK_NAMES)}
MODES = ("initial", "approach", "inserted", "released")

TARGETS: dict[str, slice] = {}
for _name, _size in (("fixture_in_tcp", 3), ("fixture_in_base", 3), ("fixture_in_object", 3),
                     ("fixture_yaw", 2), ("tcp_in_base", 5), ("grasp", 3), ("gripper", 1),
                     ("ink", 16)):
    _start = max((s.stop for s in TARGETS.values()), default=0)
    TARGETS[_name] = slice(_start, _start + _size)
TARGET_SIZE = max(s.stop for s in TARGETS.values())

INK_GRID = 4
# Stroke cells are drawn within +-0.10 m (x) and +-0.15 m (y) of the board centre
# (Wiping.sample_initial_state); the region adds half a cell on each side.
INK_REGION = (0.21, 0.31)
INK_SIDE = CELL * 0.95  # as the wiping scene draws a cell
INK_POOL = 18  # at most 3 strokes of 6 cells
HIDDEN = RigidTransform([0.0, 0.0, -1.0])  # under the table: out of both cameras' view
LIGHT_VARIANTS = 3
EXT_JITTER = (0.003, np.deg2rad(0.3))  # m, rad per axis (1 sigma)


@dataclass(frozen=True)
class _Geometry:
    """What the corpus needs to know of a task's objects."""

    fixture: str  # body name
    held_half_length: float  # body origin above the object's reference point
    symmetry: int  # of the fixture about the vertical; 0: yaw undefined
    clearance: float  # lateral play of the inserted object (m)
    release_width: float | None  # the scripted release opening; None: never released


GEOMETRY = {
    "plug_insertion": _Geometry("socket", PLUG[2] / 2, 4, (SOCKET_HOLE - PLUG[0]) / 2, 0.075),
    "ring_on_peg": _Geometry("peg", RING_HEIGHT / 2, 0, RING_INNER - PEG_RADIUS, 0.085),
    "wiping": _Geometry("whiteboard", ERASER[2] / 2, 2, 0.0, None),
}


def fixture_pose(task: Task, init: InitialState) -> RigidTransform:
    """The fixture's world pose as the task welds it in ``add_scene``."""
    if task.name == "plug_insertion":
        x, y, z, yaw = init.params["socket"]
        return RigidTransform(RollPitchYaw(0, 0, yaw), [x, y, z])
    key = {"ring_on_peg": "peg", "wiping": "board"}[task.name]
    return RigidTransform(init.params[key])


def fixture_point(task: Task, X_fixture: RigidTransform) -> np.ndarray:
    """F: socket entry centre, peg top centre, board centre on its surface (world)."""
    local = {"plug_insertion": [0, 0, SOCKET_DEPTH], "ring_on_peg": [0, 0, PEG_HEIGHT],
             "wiping": [0, 0, 0]}[task.name]
    return X_fixture @ np.asarray(local, float)


def heading(R: RotationMatrix) -> float:
    """Yaw of a frame's x axis in the world xy plane."""
    m = R.matrix()
    return float(np.arctan2(m[1, 0], m[0, 0]))


# -- scenes ----------------------------------------------------------------------------------
@dataclass
class Scene:
    """Everything a render depends on."""

    q: np.ndarray  # arm joints
    gripper_width: float
    poses: dict[str, RigidTransform]  # free bodies (fixture, held object), world
    ink: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # drawn cells (x, y)
    ink_z: float = 0.0  # board surface height
    light: int = 0  # renderer index; 0 is the station's lighting
    ext_jitter: np.ndarray = field(default_factory=lambda: np.zeros(6))


def scene_from_initial_state(task: Task, init: InitialState, arm: ArmModel) -> Scene:
    """The scene ``SimStation.set_initial_state`` makes of ``init`` (all ink drawn)."""
    q = arm.solve_ik(vector_to_pose(init.tcp_pose))
    poses = {GEOMETRY[task.name].fixture: fixture_pose(task, init),
             task.held_object: vector_to_pose(init.objects[task.held_object])}
    scene = Scene(q, init.gripper_width, poses)
    if task.name == "wiping":
        scene.ink = np.array([c for s in init.params["strokes"] for c in s], float)
        scene.ink_z = init.params["board"][2]
    return scene


def ink_coverage(cells: np.ndarray, board_xy) -> np.ndarray:
    """Fraction of each ``INK_REGION`` grid cell's area covered by the drawn ``cells``."""
    cells = np.asarray(cells, float).reshape(-1, 2)
    step = np.asarray(INK_REGION) / INK_GRID
    lo = np.asarray(board_xy[:2], float) - np.asarray(INK_REGION) / 2
    edges = [lo[a] + step[a] * np.arange(INK_GRID + 1) for a in (0, 1)]
    # Overlap of each ink square with each grid interval, per axis; area is their product.
    overlap = []
    for a in (0, 1):
        c0, c1 = cells[:, a, None] - INK_SIDE / 2, cells[:, a, None] + INK_SIDE / 2
        overlap.append(np.clip(np.minimum(c1, edges[a][1:]) - np.maximum(c0, edges[a][:-1]),
                               0.0, None))
    area = np.einsum("ni,nj->ij", overlap[0], overlap[1])
    return (area / (step[0] * step[1])).reshape(-1)


def _labels(task: Task, init: InitialState, X_tcp: RigidTransform, X_object: RigidTransform,
            held: bool, width: float, ink: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Targets and mask of one sample (the module docstring defines them)."""
    geometry = GEOMETRY[task.name]
    X_fixture = fixture_pose(task, init)
    p_fixture = fixture_point(task, X_fixture)
    p_object = X_object @ np.array([0.0, 0.0, geometry.held_half_length])
    d = p_fixture - X_tcp.translation()
    yaw = heading(X_tcp.rotation())
    targets = np.zeros(TARGET_SIZE, np.float32)
    mask = np.ones(TARGET_SIZE, bool)

    def put(name, values):
        targets[TARGETS[name]] = values

    put("fixture_in_tcp", X_tcp.rotation().inverse() @ d)
    put("fixture_in_base", d)
    put("fixture_in_object", p_fixture - p_object)
    k = geometry.symmetry
    relative = k * (heading(X_fixture.rotation()) - yaw)
    put("fixture_yaw", [np.sin(relative), np.cos(relative)])
    mask[TARGETS["fixture_yaw"]] = k > 0
    put("tcp_in_base", [*X_tcp.translation(), np.sin(yaw), np.cos(yaw)])
    grasp = init.params["grasp"]
    put("grasp", [grasp["dx"], grasp["dz"], grasp["tilt"]])
    mask[TARGETS["grasp"]] = held
    put("gripper", [width])
    if task.name == "wiping":
        put("ink", ink_coverage(ink, init.params["board"]))
    else:
        mask[TARGETS["ink"]] = False
    return targets, mask


def _upright(xyz, yaw: float) -> RigidTransform:
    """An object reference frame z-down (like the TCP's), rotated by yaw."""
    return RigidTransform(RollPitchYaw(np.pi, 0.0, yaw), xyz)


def _perceived_grasp(task: Task, init: InitialState) -> dict:
    # The insertion controllers command the TCP through their perception of the grasp; the
    # wiping controller uses the true one.
    return init.params.get("perceived", {}).get("grasp", init.params["grasp"])


def _near_pose(task, init, rng, mode) -> tuple[RigidTransform, RigidTransform | None, float]:
    """(TCP target, object pose if not held, opening) of an ``approach``, ``inserted`` or
    ``released`` scene."""
    geometry = GEOMETRY[task.name]
    half = RigidTransform([0, 0, -geometry.held_half_length])
    F = fixture_point(task, fixture_pose(task, init))
    yaw = yaw0 = init.tcp_pose[5]
    if task.name == "plug_insertion":
        aligned = InsertionController._closest_yaw(init.params["socket"][3], yaw0, 4)
        if mode != "approach" or rng.random() < 0.6:
            yaw = aligned + float(rng.normal(0, np.deg2rad(0.3 if mode != "approach" else 1)))
        else:
            yaw = aligned + float(rng.uniform()) * (yaw0 - aligned)
    if mode == "approach":
        if task.name == "wiping":
            if rng.random() < 0.6:  # over a stroke, where the eraser works
                cells = [c for s in init.params["strokes"] for c in s]
                xy = np.asarray(cells[rng.integers(len(cells))]) + rng.uniform(-0.03, 0.03, 2)
            else:
                xy = F[:2] + rng.uniform(-1, 1, 2) * (np.asarray(INK_REGION) / 2 + 0.01)
            h = rng.uniform(-0.0015, 0.0005) if rng.random() < 0.3 else rng.uniform(0.0, 0.06)
        else:
            reach = 0.005 if rng.random() < 0.5 else 0.03
            xy = F[:2] + rng.uniform(-reach, reach, 2)
            h = rng.uniform(0.0, 0.004) if rng.random() < 0.3 else rng.uniform(0.004, 0.06)
        X_ref = _upright([*xy, F[2] + h], yaw)
        G = grasp_transform(_perceived_grasp(task, init))
        return X_ref @ G.inverse(), None, init.gripper_width
    bottom = init.params["goal_depth_z"]
    xy = F[:2] + rng.uniform(-1, 1, 2) * 0.8 * geometry.clearance
    G = grasp_transform(init.params["grasp"])
    if mode == "inserted":
        X_ref = _upright([*xy, rng.uniform(bottom, F[2])], yaw)
        return X_ref @ G.inverse(), None, init.gripper_width
    # released: the fingers opened where they held the object at depth, then rose
    X_ref = _upright([*xy, bottom + rng.uniform(0.0, 0.002)], yaw)
    X_tcp = RigidTransform([0, 0, rng.uniform(0.0, 0.06)]) @ X_ref @ G.inverse()
    width = rng.uniform(init.gripper_width + 0.002, geometry.release_width)
    return X_tcp, X_ref @ half, float(width)


def _pick_mode(task: Task, rng) -> str:
    if rng.random() < 0.5:
        return "initial"
    if GEOMETRY[task.name].release_width is None:
        return "approach"
    return str(rng.choice(MODES[1:], p=[0.7, 0.15, 0.15]))


def _ink_state(init: InitialState, rng) -> np.ndarray:
    strokes = [np.asarray(s, float) for s in init.params["strokes"]]
    u = rng.random()
    if u < 0.35:
        kept = strokes
    elif u < 0.8:
        kept = []
        for s in strokes:
            p_keep = rng.choice([1.0, rng.uniform(0.2, 0.8), 0.0])
            kept.append(s[rng.random(len(s)) < p_keep])
    else:
        kept = []
    return np.concatenate(kept) if kept else np.zeros((0, 2))


def sample_scene(task: Task, seed: int, arm: ArmModel, lights: int = LIGHT_VARIANTS
                 ) -> tuple[Scene, np.ndarray, np.ndarray, int]:
    """Sample ``seed`` of ``task``: (scene, targets, mask, mode index). Deterministic."""
    init = task.sample_initial_state(seed)
    rng = np.random.default_rng([CORPUS_SALT, TASK_IDS[task.name], seed])
    mode = _pick_mode(task, rng)
    geometry = GEOMETRY[task.name]
    if mode == "initial":
        scene = scene_from_initial_state(task, init, arm)
        held = True
    else:
        for _ in range(20):
            X_target, X_object, width = _near_pose(task, init, rng, mode)
            try:
                q = arm.solve_ik(X_target)
                break
            except ValueError:  # unreachable draw: draw again (deterministically)
                continue
        else:
            raise ForceRFTError(f"{task.name} seed {seed}: no reachable {mode} pose")
        held = X_object is None
        if held:
            X_object = arm.tcp_pose() @ grasp_transform(init.params["grasp"]) @ RigidTransform(
                [0, 0, -geometry.held_half_length])
        poses = {geometry.fixture: fixture_pose(task, init), task.held_object: X_object}
        scene = Scene(q, width, poses)
        if task.name == "wiping":
            scene.ink_z = init.params["board"][2]
    if task.name == "wiping":
        scene.ink = _ink_state(init, rng)
    scene.light = int(rng.integers(1, lights + 1)) if lights and rng.random() < 0.5 else 0
    if rng.random() < 1 / 3:
        scene.ext_jitter = np.concatenate([rng.normal(0, EXT_JITTER[0], 3),
                                           rng.normal(0, EXT_JITTER[1], 3)])
    arm.set(scene.q)
    targets, mask = _labels(task, init, arm.tcp_pose(), scene.poses[task.held_object], held,
                            scene.gripper_width, scene.ink)
    return scene, targets, mask, MODES.index(mode)


# -- rendering -------------------------------------------------------------------------------
def shard_lights(task_name: str, first_seed: int, count: int = LIGHT_VARIANTS
                 ) -> list[RenderEngineVtkParams]:
    """The shard's light sets; entry 0 is the station's own (``RenderEngineVtkParams()``)."""
    rng = np.random.default_rng([CORPUS_SALT, TASK_IDS[task_name], first_seed, 1])
    variants = [RenderEngineVtkParams()]
    for _ in range(count):
        tint = rng.uniform(0.85, 1.0, 3)
        tint /= tint.max()
        tilt, azimuth = rng.uniform(0, np.deg2rad(60)), rng.uniform(0, 2 * np.pi)
        direction = -np.array([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth),
                               np.cos(tilt)])
        clear = np.clip(RenderEngineVtkParams().default_clear_color
                        + rng.uniform(-0.1, 0.1, 3), 0, 1)
        variants.append(RenderEngineVtkParams(default_clear_color=clear, lights=[
            LightParameter(type="directional", frame="camera", intensity=rng.uniform(0.55, 0.95),
                           color=Rgba(*tint, 1.0)),
            LightParameter(type="directional", frame="world", direction=direction,
                           intensity=rng.uniform(0.1, 0.45)),
        ]))
    return variants


class CorpusRenderer:
    """A render-only scene of ``task``: the station's bodies with the fixture and the held
    object free, a pool of ink cells (wiping), and one renderer per light set."""

    def __init__(self, task: Task, lights: list[RenderEngineVtkParams] | None = None,
                 size: int = IMAGE_SIZE):
        self.task = task
        lights = lights or [RenderEngineVtkParams()]
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
        self.arm, _ = add_arm_and_tool(plant)
        parser = Parser(plant)
        table = parser.AddModels(str(object_path("table")))[0]
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("table", table))
        geometry = GEOMETRY[task.name]
        parser.AddModels(str(object_path(geometry.fixture)))  # model file named as its body
        parser.AddModels(str(object_path(task.held_object)))
        self.ink = []
        if task.name == "wiping":
            inertia = SpatialInertia.SolidBoxWithMass(1e-3, INK_SIDE, INK_SIDE, 6e-4)
            instance = plant.AddModelInstance("corpus_ink")
            for k in range(INK_POOL):
                body = plant.AddRigidBody(f"corpus_ink{k}", instance, inertia)
                plant.RegisterVisualGeometry(body, RigidTransform(),
                                             Box(INK_SIDE, INK_SIDE, 0.0006), f"ink{k}",
                                             INK_COLOR)
                self.ink.append(body)
        plant.Finalize()
        names = [f"corpus_vtk{k}" for k in range(len(lights))]
        for name, params in zip(names, lights, strict=True):
            scene_graph.AddRenderer(name, MakeRenderEngineVtk(params))
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        self.plant, self.scene_graph = plant, scene_graph
        self.plant_context = plant.GetMyMutableContextFromRoot(self.context)
        self.sg_context = scene_graph.GetMyContextFromRoot(self.context)
        self.fingers = [plant.GetJointByName(j) for j in FINGER_JOINTS]
        world = plant.GetBodyFrameIdOrThrow(plant.world_body().index())
        gripper = plant.GetBodyFrameIdOrThrow(plant.GetBodyByName("gripper_base").index())
        # The station's sensors define the cameras; only the renderer differs per light set.
        self.cameras = {}
        for key, parent, X, fov in (("ext", world, EXTERNAL_CAMERA_POSE, EXTERNAL_CAMERA_FOV),
                                    ("wrist", gripper, WRIST_CAMERA_POSE, WRIST_CAMERA_FOV)):
            core = make_rgbd_sensor(parent, X, size, size, fov).default_color_render_camera(
            ).core()
            self.cameras[key] = (parent, X, [ColorRenderCamera(RenderCameraCore(
                name, core.intrinsics(), core.clipping(), core.sensor_pose_in_camera_body()),
                False) for name in names])

    def render(self, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
        """(ext, wrist) RGB uint8 images of ``scene``."""
        plant, pc = self.plant, self.plant_context
        plant.SetPositions(pc, self.arm, scene.q)
        for joint in self.fingers:
            joint.set_translation(pc, scene.gripper_width / 2)
        for name, X in scene.poses.items():
            plant.SetFreeBodyPose(pc, plant.GetBodyByName(name), X)
        if len(scene.ink) > len(self.ink):
            raise ValueError(f"{len(scene.ink)} ink cells; the pool holds {len(self.ink)}")
        for k, body in enumerate(self.ink):
            X = (RigidTransform([*scene.ink[k], scene.ink_z + 0.0003]) if k < len(scene.ink)
                 else HIDDEN)
            plant.SetFreeBodyPose(pc, body, X)
        query = self.scene_graph.get_query_output_port().Eval(self.sg_context)
        images = []
        for key in ("ext", "wrist"):
            parent, X, cameras = self.cameras[key]
            if key == "ext":
                X = _ext_camera(scene.ext_jitter)
            image = query.RenderColorImage(cameras[scene.light], parent, X)
            images.append(np.array(image.data[:, :, :3]))
        return images[0], images[1]


# -- the corpus on disk ------------------------------------------------------------------------
def _write_npz_atomic(path: Path, **arrays) -> None:
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    write_atomic(path, buffer.getvalue())


def _shard_seeds(samples_per_task: int, shard_size: int, first_seed: int) -> list[np.ndarray]:
    starts = range(0, samples_per_task, shard_size)
    return [first_seed + np.arange(s, min(s + shard_size, samples_per_task), dtype=np.int64)
            for s in starts]


def _shard_done(path: Path, seeds: np.ndarray) -> bool:
    if not path.is_file():
        return False
    try:
        with np.load(path) as data:
            return np.array_equal(data["seed"], seeds)
    except (OSError, ValueError, KeyError):  # a foreign or damaged file: render it again
        return False


def code_version() -> dict:
    from importlib.metadata import version

    source = Path(__file__).read_bytes()
    return {"corpus_format": CORPUS_FORMAT,
            "corpus_py_sha256": hashlib.sha256(source).hexdigest()[:16],
            "forcerft_drake": version("forcerft_drake"), "drake": version("drake")}


def render_shard(task: Task, seeds: np.ndarray, arm: ArmModel | None = None,
                 on_sample=None) -> dict[str, np.ndarray]:
    """The arrays of one shard (seeds in order)."""
    arm = arm or ArmModel()
    renderer = CorpusRenderer(task, shard_lights(task.name, int(seeds[0])))
    n = len(seeds)
    out = {"ext": np.zeros((n, IMAGE_SIZE, IMAGE_SIZE, 3), np.uint8),
           "wrist": np.zeros((n, IMAGE_SIZE, IMAGE_SIZE, 3), np.uint8),
           "targets": np.zeros((n, TARGET_SIZE), np.float32),
           "mask": np.zeros((n, TARGET_SIZE), bool),
           "task": np.full(n, TASK_IDS[task.name], np.int8),
           "seed": np.asarray(seeds, np.int64),
           "mode": np.zeros(n, np.int8), "light": np.zeros(n, np.int8),
           "ext_jitter": np.zeros((n, 6), np.float32)}
    for i, seed in enumerate(seeds):
        scene, targets, mask, mode = sample_scene(task, int(seed), arm)
        out["ext"][i], out["wrist"][i] = renderer.render(scene)
        out["targets"][i], out["mask"][i], out["mode"][i] = targets, mask, mode
        out["light"][i], out["ext_jitter"][i] = scene.light, scene.ext_jitter
        if on_sample is not None:
            on_sample()
    return out


def render_corpus(out_dir, samples_per_task: int, shard_size: int = 500,
                  first_seed: int = CORPUS_SEED, progress: bool = True,
                  tasks: list[str] | None = None) -> Path:
    """Render (or finish rendering) the corpus into ``out_dir``; returns ``out_dir``.

    Finished shards are kept, so a killed run continues where it stopped. A directory holds
    one corpus: ``first_seed`` and ``shard_size`` must match what it was started with."""
    from tqdm import tqdm

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = list(tasks or TASK_NAMES)
    for name in names:
        make_task(name)  # unknown names fail before anything is written
    if samples_per_task < 1 or shard_size < 1:
        raise ForceRFTError("samples_per_task and shard_size must be positive")
    manifest_path = out / MANIFEST
    old = {}
    if manifest_path.is_file():
        old = json.loads(manifest_path.read_text())
        for key, value in (("first_seed", first_seed), ("shard_size", shard_size),
                           ("format", CORPUS_FORMAT)):
            if old.get(key) != value:
                raise ForceRFTError(f"{out} holds a corpus with {key} {old.get(key)}, "
                                    f"not {value}; render into a new directory")
    seeds = _shard_seeds(samples_per_task, shard_size, first_seed)
    manifest = {
        "format": CORPUS_FORMAT, "code_version": code_version(),
        "first_seed": first_seed, "shard_size": shard_size,
        "targets": {k: [s.start, s.stop] for k, s in TARGETS.items()},
        "target_size": TARGET_SIZE, "task_names": TASK_NAMES, "modes": list(MODES),
        "cameras": {"width": IMAGE_SIZE, "height": IMAGE_SIZE,
                    "ext": {"fov_y": EXTERNAL_CAMERA_FOV, "parent": "world"},
                    "wrist": {"fov_y": WRIST_CAMERA_FOV, "parent": "gripper_base"}},
        "split": "val: the last shard of each task; train: the others",
        # Tasks rendered by earlier calls into this directory stay listed.
        "shards": {**old.get("shards", {}), **{
            name: [{"file": f"{name}/shard_{k:05d}.npz", "seeds": [int(s[0]), int(s[-1]) + 1],
                    "split": "val" if k == len(seeds) - 1 else "train"}
                   for k, s in enumerate(seeds)] for name in names}},
        "counts": {**old.get("counts", {}), **{
            name: {"samples": samples_per_task,
                   "seeds": [first_seed, first_seed + samples_per_task]} for name in names}},
        "mm_per_pixel": mm_per_pixel(),
        "complete": False,
    }
    write_atomic(manifest_path, json.dumps(manifest, indent=1))
    todo = [(name, k, s) for name in names for k, s in enumerate(seeds)
            if not _shard_done(out / name / f"shard_{k:05d}.npz", s)]
    timing = {}
    arm = ArmModel()
    with tqdm(total=sum(len(s) for _, _, s in todo), disable=not progress, unit="sample",
              desc="corpus") as bar:
        for name, k, s in todo:
            task = make_task(name)
            started = time.perf_counter()
            arrays = render_shard(task, s, arm, on_sample=bar.update)
            elapsed = time.perf_counter() - started
            (out / name).mkdir(exist_ok=True)
            _write_npz_atomic(out / name / f"shard_{k:05d}.npz", **arrays)
            total = timing.setdefault(name, {"samples": 0, "render_s": 0.0, "written_s": 0.0})
            total["samples"] += len(s)
            total["render_s"] += elapsed
            total["written_s"] += time.perf_counter() - started
    manifest["timing_this_call"] = {
        name: {**t, "ms_per_sample": 1e3 * t["written_s"] / t["samples"]}
        for name, t in timing.items()}
    manifest["complete"] = True
    write_atomic(manifest_path, json.dumps(manifest, indent=1))
    return out


def shard_paths(corpus_dir, tasks: list[str] | None = None, split: str = "train") -> list[Path]:
    """The shard files of ``split`` ("train", "val" or "all") in ``corpus.json``."""
    corpus_dir = Path(corpus_dir)
    manifest = json.loads((corpus_dir / MANIFEST).read_text())
    if split not in ("train", "val", "all"):
        raise ValueError(f"split {split!r}: choose train, val or all")
    return [corpus_dir / entry["file"]
            for name, entries in manifest["shards"].items() if tasks is None or name in tasks
            for entry in entries if split in ("all", entry["split"])]


def load_corpus(corpus_dir, tasks: list[str] | None = None, split: str = "train") -> dict:
    """One split in memory: the shards' arrays concatenated, plus ``layout`` (name ->
    (start, stop) columns of ``targets``) and ``task_names`` (indexed by ``task``)."""
    keys = ("ext", "wrist", "targets", "mask", "task", "seed", "mode", "light", "ext_jitter")
    parts: dict[str, list] = {k: [] for k in keys}
    for path in shard_paths(corpus_dir, tasks, split):
        with np.load(path) as data:
            for k in keys:
                parts[k].append(data[k])
    empty = {"ext": (0, IMAGE_SIZE, IMAGE_SIZE, 3), "wrist": (0, IMAGE_SIZE, IMAGE_SIZE, 3),
             "targets": (0, TARGET_SIZE), "mask": (0, TARGET_SIZE), "ext_jitter": (0, 6)}
    dtypes = {"ext": np.uint8, "wrist": np.uint8, "targets": np.float32, "mask": bool,
              "task": np.int8, "seed": np.int64, "mode": np.int8, "light": np.int8,
              "ext_jitter": np.float32}
    out = {k: (np.concatenate(v) if v else np.zeros(empty.get(k, (0,)), dtypes[k]))
           for k, v in parts.items()}
    out["layout"] = {k: (s.start, s.stop) for k, s in TARGETS.items()}
    out["task_names"] = list(TASK_NAMES)
    return out


# -- keypoints --------------------------------------------------------------------------------
# Points whose pixel the labels determine exactly: (name, camera). The wrist camera is rigid
# on the tool, so the fixture's TCP-frame offset fixes its pixel; the external camera is fixed
# (up to the sample's recorded jitter), so base-frame positions fix theirs.
KEYPOINTS = (("fixture", "ext"), ("tcp", "ext"), ("fixture", "wrist"), ("object", "wrist"))


def _ext_camera(jitter) -> RigidTransform:
    X = EXTERNAL_CAMERA_POSE
    if np.any(jitter):
        X = RigidTransform(jitter[:3]) @ X @ RigidTransform(RollPitchYaw(jitter[3:]), [0, 0, 0])
    return X


def keypoints(targets: np.ndarray, mask: np.ndarray, ext_jitter: np.ndarray,
              size: int = IMAGE_SIZE) -> tuple[np.ndarray, np.ndarray]:
    """Pixel (column, row) of each of ``KEYPOINTS`` per sample, (N, 4, 2), and whether it
    is known and inside the image, (N, 4). The held object's wrist pixel assumes the tool
    points down (roll pi, pitch 0, yaw from ``tcp_in_base``), as every scene holds it."""
    n = len(targets)
    uv = np.full((n, len(KEYPOINTS), 2), np.nan)
    tcp = targets[:, TARGETS["tcp_in_base"]]
    in_base = targets[:, TARGETS["fixture_in_base"]]
    fixture = tcp[:, :3] + in_base
    obj = fixture - targets[:, TARGETS["fixture_in_object"]]
    X_TC = X_GRIPPER_TCP.inverse() @ WRIST_CAMERA_POSE
    for i in range(n):
        X_ext = _ext_camera(ext_jitter[i])
        uv[i, 0:2] = project(X_ext, EXTERNAL_CAMERA_FOV, size, size,
                             np.stack([fixture[i], tcp[i, :3]]))
        X_WT = RigidTransform(RollPitchYaw(np.pi, 0.0, np.arctan2(tcp[i, 3], tcp[i, 4])),
                              tcp[i, :3])
        X_WC = X_WT @ X_TC
        uv[i, 2] = project(X_TC, WRIST_CAMERA_FOV, size, size,
                           targets[i, TARGETS["fixture_in_tcp"]][None])[0]
        uv[i, 3] = project(X_WC, WRIST_CAMERA_FOV, size, size, obj[i][None])[0]
    known = np.stack([mask[:, TARGETS["fixture_in_base"]].all(1),
                      mask[:, TARGETS["tcp_in_base"]].all(1),
                      mask[:, TARGETS["fixture_in_tcp"]].all(1),
                      mask[:, TARGETS["fixture_in_object"]].all(1)], axis=1)
    inside = np.all(np.isfinite(uv) & (uv >= -0.5) & (uv < size - 0.5), axis=2)
    return uv, known & inside


# -- resolution --------------------------------------------------------------------------------
def _plane_mm_per_pixel(X_WC: RigidTransform, fov: float, point) -> tuple[float, float]:
    """Table-plane distance (mm) per pixel step along image columns and rows at ``point``."""
    eps = 1e-4
    p = np.asarray(point, float)
    pts = np.array([p, p + [eps, 0, 0], p + [0, eps, 0]])
    uv = project(X_WC, fov, IMAGE_SIZE, IMAGE_SIZE, pts)
    J = np.column_stack([uv[1] - uv[0], uv[2] - uv[0]]) / eps  # d(u, v) / d(x, y), px/m
    per_pixel = np.linalg.inv(J)  # columns: plane motion of one pixel along u and along v
    return tuple(float(1e3 * np.linalg.norm(per_pixel[:, a])) for a in (0, 1))


def mm_per_pixel() -> dict:
    """mm per pixel (along image columns, rows) of both cameras where the fixtures are."""
    X_tcp = RigidTransform(RollPitchYaw(np.pi, 0, 0), [0.5, 0.0, 0.05])
    X_wrist = X_tcp @ X_GRIPPER_TCP.inverse() @ WRIST_CAMERA_POSE
    wrist = _plane_mm_per_pixel(X_wrist, WRIST_CAMERA_FOV, [0.5, 0.0, 0.0])
    ext = np.array([_plane_mm_per_pixel(EXTERNAL_CAMERA_POSE, EXTERNAL_CAMERA_FOV, [x, y, 0])
                    for x in (0.45, 0.525, 0.6) for y in (-0.12, 0.0, 0.12)])
    return {"wrist_tcp_50mm_above": {"columns": wrist[0], "rows": wrist[1]},
            "ext_workspace": {"columns": [float(ext[:, 0].min()), float(ext[:, 0].max())],
                              "rows": [float(ext[:, 1].min()), float(ext[:, 1].max())]},
            "focal_px": {"wrist": IMAGE_SIZE / 2 / np.tan(WRIST_CAMERA_FOV / 2),
                         "ext": IMAGE_SIZE / 2 / np.tan(EXTERNAL_CAMERA_FOV / 2)}}
