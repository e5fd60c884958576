"""SimStation: the simulated FR3 world behind the port contract of DESIGN.md.

Inputs ``tcp_target`` (6: absolute TCP pose x y z roll pitch yaw, base frame) and
``gripper_target`` (1: opening in m). Outputs ``tcp_state`` (7), ``wrench`` (6: force N and
moment N m about the TCP, base frame, tool load compensated), ``camera_ext`` and
``camera_wrist`` (ImageRgb8U), ``command_status`` (see stations.impedance), plus any
privileged task outputs (simulation only; never given to a policy).
"""


from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
from pydrake.geometry import (
    MakeRenderEngineVtk,
    Meshcat,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    RenderEngineVtkParams,
    Role,
)
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.framework import Diagram, DiagramBuilder

from forcerft_drake.model_files import object_path
from forcerft_drake.stations.cameras import RgbaToRgb, make_rgbd_sensor
from forcerft_drake.stations.cell import (
    EXTERNAL_CAMERA_FOV,
    EXTERNAL_CAMERA_POSE,
    WRIST_CAMERA_FOV,
    WRIST_CAMERA_POSE,
)
from forcerft_drake.stations.ft_sensor import WristForceTorqueSensor
from forcerft_drake.stations.impedance import CartesianImpedanceController, ImpedanceParams
from forcerft_drake.stations.kinematics import (
    FINGER_JOINTS,
    X_GRIPPER_TCP,
    ArmModel,
    add_arm_and_tool,
    vector_to_pose,
)
from forcerft_drake.stations.task_protocol import StationInitialState, StationTask
from forcerft_drake.stations.tcp_sensor import TcpStateSensor

TOOL_BODIES = ["gripper_base", "left_finger", "right_finger"]


@dataclass
class StationConfig:
    time_step: float = 0.002  # s; <= 2 ms keeps stiff plug contact from tunnelling (DESIGN)
    contact_approximation: str | None = None  # None: the task's choice
    camera_width: int = 128
    camera_height: int = 128
    cameras: bool = True
    impedance: ImpedanceParams = field(default_factory=ImpedanceParams)

    @classmethod
    def from_dict(cls, data: dict) -> "StationConfig":
        data = dict(data)
        impedance = ImpedanceParams(**data.pop("impedance", {}))
        return cls(impedance=impedance, **data)


def add_station_plant(builder: DiagramBuilder, task: StationTask, init: StationInitialState,
                      config: StationConfig):
    """The station's MultibodyPlant and SceneGraph, finalized: the arm and tool, the table
    and the task's scene. Returns (plant, scene_graph, arm, tool, task_extras), the last
    the per-episode handles of the task's scene (e.g. geometry ids of whiteboard ink).
    Shared with the profiler's replay of the plant alone (scripts/profile_episode.py)."""
    plant_config = MultibodyPlantConfig(
        time_step=config.time_step,
        contact_model="hydroelastic_with_fallback",
        discrete_contact_approximation=(config.contact_approximation
                                        or task.contact_approximation),
    )
    plant, scene_graph = AddMultibodyPlant(plant_config, builder)
    arm, tool = add_arm_and_tool(plant)
    # The 2F-85's linkage moves both fingers together. Without the coupling, two
    # force-saturated fingers let a held object drift freely along the closing axis.
    plant.AddCouplerConstraint(plant.GetJointByName(FINGER_JOINTS[0]),
                               plant.GetJointByName(FINGER_JOINTS[1]), 1.0, 0.0)
    table = Parser(plant).AddModels(str(object_path("table")))[0]
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("table", table))
    # Plain attributes of the station, as they describe the built diagram, not its state
    # (with the bookkeeping of root-level scene changes).
    task_extras = task.add_scene(plant, init) or {}
    plant.Finalize()
    plant.set_name("plant")
    return plant, scene_graph, arm, tool, task_extras


class SimStation(Diagram):
    """MultibodyPlant (hydroelastic contact) + Cartesian impedance control + sensors."""

    def __init__(self, task: StationTask, init: StationInitialState,
                 config: StationConfig | None = None,
                 meshcat: Meshcat | None = None):
        super().__init__()
        self.task, self.init = task, init
        self.config = config = config or StationConfig()
        builder = DiagramBuilder()
        plant, scene_graph, self.arm, self.tool, self.task_extras = add_station_plant(
            builder, task, init, config)
        self.plant, self.scene_graph = plant, scene_graph

        controller = builder.AddSystem(
            CartesianImpedanceController(config.time_step, config.impedance))
        controller.set_name("impedance_controller")
        ft = builder.AddSystem(WristForceTorqueSensor(
            plant, "hexe_measurement", "gripper_base", X_GRIPPER_TCP, TOOL_BODIES))
        ft.set_name("wrist_ft_sensor")
        tcp = builder.AddSystem(TcpStateSensor(plant, "gripper_base", X_GRIPPER_TCP))
        tcp.set_name("tcp_state_sensor")
        self.controller = controller

        builder.Connect(plant.get_state_output_port(self.arm),
                        controller.GetInputPort("arm_state"))
        builder.Connect(plant.get_state_output_port(self.tool),
                        controller.GetInputPort("finger_state"))
        builder.Connect(ft.get_output_port(), controller.GetInputPort("wrench"))
        builder.Connect(controller.GetOutputPort("arm_torque"),
                        plant.get_actuation_input_port(self.arm))
        builder.Connect(controller.GetOutputPort("finger_desired_state"),
                        plant.get_desired_state_input_port(self.tool))
        builder.Connect(plant.get_reaction_forces_output_port(),
                        ft.GetInputPort("reaction_forces"))
        builder.Connect(plant.get_body_poses_output_port(), ft.GetInputPort("body_poses"))
        builder.Connect(plant.get_body_poses_output_port(), tcp.GetInputPort("body_poses"))
        builder.Connect(plant.get_state_output_port(self.tool),
                        tcp.GetInputPort("finger_state"))

        builder.ExportInput(controller.GetInputPort("tcp_target"), "tcp_target")
        builder.ExportInput(controller.GetInputPort("gripper_target"), "gripper_target")
        builder.ExportOutput(tcp.get_output_port(), "tcp_state")
        builder.ExportOutput(ft.get_output_port(), "wrench")
        builder.ExportOutput(controller.GetOutputPort("command_status"), "command_status")

        if config.cameras:
            self._add_cameras(builder, plant, scene_graph, config)
        parts = SimpleNamespace(plant=plant, scene_graph=scene_graph, builder=builder,
                                init=init)
        for name, port in task.add_systems(builder, parts).items():
            builder.ExportOutput(port, name)

        self.visualizer = None
        if meshcat is not None:
            self.visualizer = MeshcatVisualizer.AddToBuilder(
                builder, scene_graph, meshcat,
                MeshcatVisualizerParams(role=Role.kIllustration, publish_period=1 / 30))
            # The replay opens on the work, the task's fixture seen from the table's far side
            # and above (Meshcat's default frames the whole floor); replay.html keeps the view.
            target = np.asarray(task.view_target(init), dtype=float)
            meshcat.SetCameraPose(target + np.array([0.45, 0.3, 0.3]), target)
        builder.BuildInto(self)
        self.set_name("sim_station")

    def _add_cameras(self, builder, plant, scene_graph, config):
        scene_graph.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
        world_id = plant.GetBodyFrameIdOrThrow(plant.world_body().index())
        gripper_id = plant.GetBodyFrameIdOrThrow(plant.GetBodyByName("gripper_base").index())
        w, h = config.camera_width, config.camera_height
        mounts = {
            "camera_ext": (world_id, EXTERNAL_CAMERA_POSE, EXTERNAL_CAMERA_FOV),
            "camera_wrist": (gripper_id, WRIST_CAMERA_POSE, WRIST_CAMERA_FOV),
        }
        for name, (parent, X, fov) in mounts.items():
            sensor = builder.AddSystem(make_rgbd_sensor(parent, X, w, h, fov))
            sensor.set_name(f"{name}_sensor")
            builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
            rgb = builder.AddSystem(RgbaToRgb(w, h))
            rgb.set_name(f"{name}_rgb")
            builder.Connect(sensor.color_image_output_port(), rgb.get_input_port())
            builder.ExportOutput(rgb.get_output_port(), name)

    # -- episode set-up -----------------------------------------------------------------------
    def set_initial_state(self, context) -> None:
        """Robot at the sampled TCP pose (by IK), fingers closed on the held object, objects
        at their sampled poses. Takes the root context; call before Simulator.Initialize()."""
        init = self.init
        model = ArmModel()
        q = model.solve_ik(vector_to_pose(init.tcp_pose))
        plant_context = self.plant.GetMyMutableContextFromRoot(context)
        self.plant.SetPositions(plant_context, self.arm, q)
        self.plant.SetVelocities(plant_context, self.arm, np.zeros(7))
        half = init.gripper_width / 2
        for joint in FINGER_JOINTS:
            self.plant.GetJointByName(joint).set_translation(plant_context, half)
        self.task.set_initial_state(self, context, init)
