"""The ForceRFT controller: WrenchFilter -> MotionPrior -> ChunkScheduler -> ResidualActor
-> SafetyFilter, one subdiagram with the station's port contract on both sides (DESIGN.md).

Inputs ``tcp_state``, ``wrench`` (raw), ``camera_ext``, ``camera_wrist``; outputs the
accepted ``tcp_target`` and ``gripper_target`` and, for records and tests, ``selection``
(valid, chunk id, slot), ``residual``, ``filter_status`` and ``filtered_wrench``. Without a
residual network this runs the bare prior: SmolVLA-SFT or the force prior (R8), through the
same controller processing (R4) as every other variant.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from forcerft_drake.errors import ForceRFTError
from forcerft_drake.systems.chunk_scheduler import ChunkScheduler
from forcerft_drake.systems.motion_prior import MotionPrior
from forcerft_drake.systems.residual_actor import ResidualActor
from forcerft_drake.systems.safety_filter import SafetyFilter, SafetyLimits
from forcerft_drake.systems.wrench_filter import WrenchFilter

PRIOR_CONTROLLERS = ("force_prior", "smolvla_sft")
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
    def __init__(self, prior, init, time_step: float, latency: float = DEFAULT_LATENCY,
                 network=None, input_mask: str = "full", image_size=(128, 128),
                 limits: SafetyLimits | None = None):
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
        # No operator yet: nobody takes over (the HumanArbiter drives these ports).
        takeover = builder.AddNamedSystem("no_takeover", ConstantVectorSource([0.0]))
        arbiter = builder.AddNamedSystem("autonomous_only", ConstantVectorSource([0.0, 0.0]))
        builder.ExportOutput(arbiter.get_output_port(), "arbiter")  # mode, segment id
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
        builder.Connect(takeover.get_output_port(), scheduler.GetInputPort("takeover"))
        builder.Connect(takeover.get_output_port(), actor.GetInputPort("takeover"))
        builder.Connect(safety.GetOutputPort("accepted"),
                        scheduler.GetInputPort("dispatch_accepted"))
        for name in ("base_command", "base_gripper", "selection"):
            builder.Connect(scheduler.GetOutputPort(name), actor.GetInputPort(name))
        for name in ("tcp_target", "gripper_target"):
            builder.Connect(actor.GetOutputPort(name), safety.GetInputPort(f"proposed_{name}"))
            builder.ExportOutput(safety.GetOutputPort(name), name)
        builder.ExportOutput(actor.GetOutputPort("residual"), "residual")
        builder.ExportOutput(actor.GetOutputPort("decision"), "decision")
        builder.ExportOutput(safety.GetOutputPort("status"), "filter_status")
        builder.ExportOutput(scheduler.GetOutputPort("selection"), "selection")
        builder.ExportOutput(filtered, "filtered_wrench")
        builder.BuildInto(self)
        self.actor = actor
