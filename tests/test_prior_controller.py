"""The ForceRFT controller diagram on the simulated station (R5, R8-R12, R17): the prior
sees both cameras and the filtered wrench, its chunks are re-anchored and executed; wrong
checkpoints are refused before anything runs."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from forcerft_drake.actions import ActionNormalizer, relative
from forcerft_drake.controller import ForceRFTController
from forcerft_drake.episode import build_episode
from forcerft_drake.errors import ForceRFTError
from forcerft_drake.prior.demo_data import PriorStats
from forcerft_drake.stations.sim_station import SimStation, StationConfig
from forcerft_drake.systems.chunk_schedule import HORIZON
from forcerft_drake.tasks import make_task

NORMALIZER = ActionNormalizer(np.r_[np.zeros(6), 0.02], np.r_[[0.02] * 3, [0.1] * 3, 0.01])
STATS = PriorStats(np.zeros(7), np.ones(7), np.zeros(6), np.ones(6), NORMALIZER,
                   "insert the plug into the socket", "plug_insertion")


class AimAt:
    """A fake prior: every slot aims at one absolute TCP target, expressed relative to the
    request state as the real prior's chunks are (R3, R5)."""

    def __init__(self, target):
        self.target = np.asarray(target, float)
        self.stats = STATS
        self.observations = []

    def __call__(self, observation):
        self.observations.append(observation)
        delta = relative(self.target, observation["tcp_state"])
        return np.tile(NORMALIZER.normalize(delta), (HORIZON, 1))


def closed_loop(seed: int, offset, operator=None, record=None):
    """The simulated plug station driven by a ForceRFTController on an AimAt prior that
    aims ``offset`` (m) from the initial TCP position; optionally an operator behind the
    arbiter and an EpisodeRecorder at ``record``. Returns (simulator, station, controller,
    prior, recorder, init), initial state set."""
    from pydrake.systems.framework import DiagramBuilder

    from forcerft_drake.episode import add_recorder

    task = make_task("plug_insertion")
    init = task.sample_initial_state(seed)
    prior = AimAt(np.r_[np.asarray(init.tcp_pose[:3]) + offset, init.tcp_pose[3:],
                        init.gripper_command])
    builder = DiagramBuilder()
    config = StationConfig()
    station = builder.AddSystem(SimStation(task, init, config))
    controller = builder.AddSystem(ForceRFTController(prior, init, 0.002, operator=operator))
    for name in ("tcp_state", "wrench", "camera_ext", "camera_wrist"):
        builder.Connect(station.GetOutputPort(name), controller.GetInputPort(name))
    for name in ("tcp_target", "gripper_target"):
        builder.Connect(controller.GetOutputPort(name), station.GetInputPort(name))
    recorder = None
    if record is not None:
        recorder = add_recorder(builder, station, controller, record, {"seed": seed}, config)
    simulator = Simulator(builder.Build())
    station.set_initial_state(simulator.get_mutable_context())
    return simulator, station, controller, prior, recorder, init


def test_controller_executes_the_chunks_of_its_prior():
    simulator, station, controller, prior, _, _ = closed_loop(2000, [0.02, -0.01, 0.03])
    target = prior.target
    simulator.AdvanceTo(1.5)
    context = simulator.get_context()
    s = station.GetOutputPort("tcp_state").Eval(station.GetMyContextFromRoot(context))
    assert np.linalg.norm(s[:3] - target[:3]) < 0.004
    first = prior.observations[0]
    assert first["images"]["camera_ext"].shape == (128, 128, 3)
    assert first["images"]["camera_wrist"].dtype == np.uint8
    assert first["instruction"] == STATS.instruction
    # A new chunk is requested once at most 7 of the 8 dispatches remain (R10).
    assert len(prior.observations) >= 5
    selection = controller.GetOutputPort("selection").Eval(
        controller.GetMyContextFromRoot(context))
    assert selection[0] == 1 and 0 <= selection[2] < HORIZON


def _save_untrained(path, use_force):
    from forcerft_drake.prior.factory import make_policy, make_prior_config, save_policy

    save_policy(make_policy(make_prior_config(use_force=use_force)), path)
    STATS.save(path)
    return path


def test_wrong_checkpoints_are_refused(tmp_path):
    from forcerft_drake.scenario import PriorSection, Scenario

    def scenario(task, controller, checkpoint):
        return Scenario(task=task, controller=controller,
                        prior=PriorSection(checkpoint=str(checkpoint)))

    sft = _save_untrained(tmp_path / "sft", use_force=False)
    with pytest.raises(ForceRFTError, match="smolvla checkpoint, not a force_prior"):
        build_episode(scenario("plug_insertion", "force_prior", sft), 0)
    with pytest.raises(ForceRFTError, match="prior checkpoint not found"):
        build_episode(scenario("plug_insertion", "smolvla_sft", tmp_path / "missing"), 0)
    with pytest.raises(ForceRFTError, match="trained on plug_insertion, not ring_on_peg"):
        build_episode(scenario("ring_on_peg", "smolvla_sft", sft), 0)


def test_actor_executes_exactly_the_decision_the_scheduler_stored():
    """Unrestricted updates (scheduler, prior) run before discrete ones (actor) at a tick:
    the actor must still execute the chunk and slot the scheduler counted (R9, R10)."""
    from forcerft_drake.systems.residual_actor import split_decision

    simulator, _, controller, _, _, _ = closed_loop(2003, [0.01, 0.0, 0.02])
    scheduler = controller.GetSubsystemByName("chunk_scheduler")
    compared = 0
    for k in range(1, 16):
        simulator.AdvanceTo(0.1 * k + 0.05)
        root = simulator.get_context()
        stored = scheduler.GetMyContextFromRoot(root).get_abstract_state(0).get_value()
        actor = controller.GetSubsystemByName("residual_actor")
        record = split_decision(actor.GetOutputPort("decision").Eval(
            actor.GetMyContextFromRoot(root)))
        selection = stored["selection"]
        if selection is None:
            continue
        assert record["t"][0] == pytest.approx(0.1 * k)
        assert record["selection"][1] == selection.chunk.request_id
        assert record["selection"][2] == selection.slot
        compared += 1
    assert compared >= 12
