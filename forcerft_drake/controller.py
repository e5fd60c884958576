"""The ForceRFT controller: WrenchFilter -> MotionPrior -> ChunkScheduler -> ResidualActor
-> (HumanArbiter) -> SafetyFilter, one subdiagram with the station's port contract on both
sides (DESIGN.md).

Inputs ``tcp_state``, ``wrench`` (raw), ``camera_ext``, ``camera_wrist``; outputs the
accepted ``tcp_target`` and ``gripper_target`` and, for records and tests, ``selection``
(valid, chunk id, slot), ``residual``, ``filter_status`` and ``filtered_wrench``. Without a
residual network this runs the bare prior: SmolVLA-SFT or the force prior (R8), through the
same controller processing (R4) as every other variant.

``TeleopController`` (scenario ``controller: teleop``) is the human demonstrator's: the
TeleopOperator's target is the command itself, through the same WrenchFilter and
SafetyFilter, with the station's port contract on both sides.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, Demultiplexer

from forcerft_drake.errors import ForceRFTError
from forcerft_drake.systems.chunk_scheduler import ChunkScheduler
from forcerft_drake.systems.human_arbiter import HumanArbiter
from forcerft_drake.systems.motion_prior import MotionPrior
from forcerft_drake.systems.operator_base import OPERATOR_DECISION_SIZE
from forcerft_drake.systems.residual_actor import ResidualActor
from forcerft_drake.systems.safety_filter import SafetyFilter, SafetyLimits
from forcerft_drake.systems.wrench_filter import WrenchFilter

PRIOR_CONTROLLERS = ("force_prior", "smolvla_sft")
TELEOP_CONTROLLER = "teleop"
PRIORS_DIR = Path(__file__).resolve().parents[1] / "models" / "priors"
DEFAULT_LATENCY = 0.05  # s of simulated inference time (goal: chunk latency <= 50 ms)


def default_prior(task: str, kind: str) -> Path:
    """The shipped checkpoint of ``kind`` (force_prior | smolvla_sft) for ``task``."""
    return PRIORS_DIR / task / kind


def resolve_prior(task: str, kind: str, path: str | Path | None) -> Path:
    checkpoint = Path(path) if path else default_prior(task, kind)
    if not (checkpoint / "config.json").is_file():
        raise ForceRFTError(f"prior checkpoint not found: {checkpoint}")
    return checkpoint


class ForceRFTController(Diagram):
    """With an ``operator`` (an operator_base.Operator: scripted, SpaceMouse, keyboard) a
    HumanArbiter sits between the actor and the filter (R11, R24); the operator's inputs
    other than ``tcp_state`` and ``wrench`` (privileged simulation signals) are exported
    under their own names. Without one nobody takes over and the arbiter outputs are
    constant (autonomous, segment 0)."""

    def __init__(self, prior, init, time_step: float, latency: float = DEFAULT_LATENCY,
                 network=None, input_mask: str = "full", image_size=(128, 128),
                 limits: SafetyLimits | None = None, operator=None):
        super().__init__()
        builder = DiagramBuilder()
        stats = prior.stats
        wrench = builder.AddNamedSystem("wrench_filter", WrenchFilter(time_step))
        motion = builder.AddNamedSystem("motion_prior", MotionPrior(
            prior, latency, cameras=("camera_ext", "camera_wrist"), image_size=image_size,
            instruction=stats.instruction))
        scheduler = builder.AddNamedSystem("chunk_scheduler", ChunkScheduler(stats.action))
        actor = builder.AddNamedSystem("residual_actor", ResidualActor(
            stats, np.r_[init.tcp_pose, init.gripper_command], network, input_mask))
        safety = builder.AddNamedSystem("safety_filter", SafetyFilter(
            np.r_[init.tcp_pose, init.gripper_command], limits or SafetyLimits()))

        builder.ExportInput(wrench.get_input_port(), "wrench")
        for name in ("camera_ext", "camera_wrist"):
            builder.ExportInput(motion.GetInputPort(name), name)
        state_inputs = [motion.GetInputPort("tcp_state"), scheduler.GetInputPort("tcp_state"),
                        actor.GetInputPort("tcp_state")]
        builder.ExportInput(state_inputs[0], "tcp_state")
        for port in state_inputs[1:]:
            builder.ConnectInput("tcp_state", port)
        filtered = wrench.get_output_port()
        builder.Connect(filtered, motion.GetInputPort("wrench"))
        builder.Connect(filtered, actor.GetInputPort("wrench"))
        builder.Connect(scheduler.GetOutputPort("request"), motion.GetInputPort("request"))
        builder.Connect(motion.GetOutputPort("chunk"), scheduler.GetInputPort("chunk"))
        builder.Connect(safety.GetOutputPort("accepted"),
                        scheduler.GetInputPort("dispatch_accepted"))
        for name in ("base_command", "base_gripper", "selection"):
            builder.Connect(scheduler.GetOutputPort(name), actor.GetInputPort(name))
        initial = np.r_[init.tcp_pose, init.gripper_command]
        if operator is None:
            source = actor
            takeover = builder.AddNamedSystem("no_takeover", ConstantVectorSource([0.0]))
            takeover_port = takeover.get_output_port()
            constants = {"arbiter": np.zeros(2), "human_base": np.zeros(6),
                         "operator_target": initial,
                         "operator_decision": np.zeros(OPERATOR_DECISION_SIZE)}
            for name, value in constants.items():
                builder.ExportOutput(builder.AddNamedSystem(
                    f"no_operator_{name}", ConstantVectorSource(value)).get_output_port(), name)
        else:
            operator = builder.AddNamedSystem("operator", operator)
            source = builder.AddNamedSystem("human_arbiter", HumanArbiter(stats.action,
                                                                          initial))
            builder.ConnectInput("tcp_state", operator.GetInputPort("tcp_state"))
            builder.Connect(filtered, operator.GetInputPort("wrench"))
            for index in range(operator.num_input_ports()):
                port = operator.get_input_port(index)
                if port.get_name() not in ("tcp_state", "wrench"):
                    builder.ExportInput(port, port.get_name())
            for name in ("takeover", "target", "decision"):
                builder.Connect(operator.GetOutputPort(name),
                                source.GetInputPort(f"operator_{name}"))
            for name in ("tcp_target", "gripper_target", "decision"):
                builder.Connect(actor.GetOutputPort(name), source.GetInputPort(f"actor_{name}"))
            takeover_port = source.GetOutputPort("takeover")
            for name in ("arbiter", "human_base"):
                builder.ExportOutput(source.GetOutputPort(name), name)
            builder.ExportOutput(operator.GetOutputPort("target"), "operator_target")
            builder.ExportOutput(operator.GetOutputPort("decision"), "operator_decision")
        builder.Connect(takeover_port, scheduler.GetInputPort("takeover"))
        builder.Connect(takeover_port, actor.GetInputPort("takeover"))
        for name in ("tcp_target", "gripper_target"):
            builder.Connect(source.GetOutputPort(name), safety.GetInputPort(f"proposed_{name}"))
            builder.ExportOutput(safety.GetOutputPort(name), name)
        builder.ExportOutput(actor.GetOutputPort("residual"), "residual")
        builder.ExportOutput(actor.GetOutputPort("decision"), "decision")
        builder.ExportOutput(safety.GetOutputPort("status"), "filter_status")
        builder.ExportOutput(safety.GetOutputPort("reference"), "filter_reference")
        builder.ExportOutput(scheduler.GetOutputPort("selection"), "selection")
        builder.ExportOutput(filtered, "filtered_wrench")
        builder.BuildInto(self)


class TeleopController(Diagram):
    """A human drives the TCP and the gripper with a TeleopOperator in ``direct`` mode: its
    absolute target (7) is the proposed command of the SafetyFilter (R4), whose accepted
    command goes to the station, as the ForceRFT controller's does. There is no prior, so
    no HumanArbiter: nobody to take over from.

    Inputs ``tcp_state`` and ``wrench`` (raw); outputs ``tcp_target``, ``gripper_target``,
    ``filter_status``, ``filter_reference``, ``filtered_wrench`` (R1's 8 Hz wrench, the
    one a demonstration records), ``operator_target`` and ``operator_decision``."""

    def __init__(self, operator, init, time_step: float, limits: SafetyLimits | None = None):
        super().__init__()
        if not getattr(operator, "direct", False):
            raise ForceRFTError("the teleop controller needs a TeleopOperator in direct mode")
        builder = DiagramBuilder()
        initial = np.r_[init.tcp_pose, init.gripper_command]
        wrench = builder.AddNamedSystem("wrench_filter", WrenchFilter(time_step))
        operator = builder.AddNamedSystem("operator", operator)
        split = builder.AddNamedSystem("operator_command", Demultiplexer([6, 1]))
        safety = builder.AddNamedSystem("safety_filter", SafetyFilter(
            initial, limits or SafetyLimits()))
        builder.ExportInput(wrench.get_input_port(), "wrench")
        builder.ExportInput(operator.GetInputPort("tcp_state"), "tcp_state")
        builder.Connect(wrench.get_output_port(), operator.GetInputPort("wrench"))
        builder.Connect(operator.GetOutputPort("target"), split.get_input_port())
        builder.Connect(split.get_output_port(0), safety.GetInputPort("proposed_tcp_target"))
        builder.Connect(split.get_output_port(1),
                        safety.GetInputPort("proposed_gripper_target"))
        for name in ("tcp_target", "gripper_target"):
            builder.ExportOutput(safety.GetOutputPort(name), name)
        builder.ExportOutput(safety.GetOutputPort("status"), "filter_status")
        builder.ExportOutput(safety.GetOutputPort("reference"), "filter_reference")
        builder.ExportOutput(wrench.get_output_port(), "filtered_wrench")
        builder.ExportOutput(operator.GetOutputPort("target"), "operator_target")
        builder.ExportOutput(operator.GetOutputPort("decision"), "operator_decision")
        builder.BuildInto(self)
