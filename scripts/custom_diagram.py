"""Build the ForceRFT diagram from your own Python, draw it, and put your own system in it.

Three steps, each printed as it runs:

1. From a scenario: ``build_episode(load_scenario(...), seed)`` wires the station and the
   scenario's controller; ``run_episode`` simulates it until success, a protective stop or
   the time limit (R29). Here: the scripted expert for a few seconds.
2. By hand: a ``DiagramBuilder`` with the ``SimStation`` and the ``ForceRFTController``
   running the shipped force prior, wired through the station's port contract
   (``tcp_state``, ``wrench``, ``camera_ext``, ``camera_wrist`` in; ``tcp_target``,
   ``gripper_target`` out), drawn to an SVG.
3. Swapped: the same controller with *your own* operator behind the HumanArbiter (R11): a
   small ``Operator`` subclass that takes over at 1 s, lifts the TCP 2 cm and releases at
   2 s. The HumanArbiter, the SafetyFilter and the recorder do not change.

Usage: .venv/bin/python scripts/custom_diagram.py [--out runs/custom_diagram] [--seconds 3]
"""

import argparse
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from forcerft_drake.controller import ForceRFTController, default_prior
from forcerft_drake.episode import build_episode
from forcerft_drake.prior.runtime import load_prior
from forcerft_drake.render import render_graphviz
from forcerft_drake.scenario import DIAGRAMS, load_scenario
from forcerft_drake.stations.sim_station import SimStation, StationConfig
from forcerft_drake.systems.operator_base import Operator
from forcerft_drake.tasks import make_task


class LiftOperator(Operator):
    """Your own operator: in control from ``start`` to ``stop`` (s), lifting the TCP target
    ``lift`` metres above where it took over. Its memory (one number: whether it has taken
    over yet) is Drake state, so a context holds everything."""

    def __init__(self, initial_command, start=1.0, stop=2.0, lift=0.02):
        super().__init__(initial_command, memory_size=1)
        self.start, self.stop, self.lift = start, stop, lift

    def decide(self, context, t, s, w, in_control, target, memory):
        if not self.start <= t < self.stop:
            return False, target
        if memory[0] == 0:  # taking over: start from the measured pose (no jump)
            memory[0] = 1
            target = np.asarray(s, dtype=float).copy()
            target[2] += self.lift
        return True, target


def wire(task, init, controller, config: StationConfig):
    """Station + controller through the port contract; returns (diagram, station)."""
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", SimStation(task, init, config))
    controller = builder.AddNamedSystem("controller", controller)
    for name in ("tcp_state", "wrench", "camera_ext", "camera_wrist"):
        builder.Connect(station.GetOutputPort(name), controller.GetInputPort(name))
    for name in ("tcp_target", "gripper_target"):
        builder.Connect(controller.GetOutputPort(name), station.GetInputPort(name))
    return builder.Build(), station


def simulate(diagram, station, seconds: float) -> np.ndarray:
    simulator = Simulator(diagram)
    station.set_initial_state(simulator.get_mutable_context())
    simulator.AdvanceTo(seconds)
    return station.GetOutputPort("tcp_state").Eval(
        station.GetMyContextFromRoot(simulator.get_context()))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/custom_diagram"))
    parser.add_argument("--seconds", type=float, default=3.0)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)

    # 1. From a scenario, with one key overridden as --set would.
    scenario = load_scenario(DIAGRAMS / "plug_insertion.yaml", {"controller": "expert"})
    bundle = build_episode(scenario, seed=0)
    z0 = bundle.init.tcp_pose[2]
    s = simulate(bundle.diagram, bundle.station, args.seconds)
    print(f"1. scenario {scenario.name}, {scenario.controller}: TCP z {z0:.3f} -> {s[2]:.3f} m "
          f"after {args.seconds:.1f} s")

    # 2. By hand: the force prior's controller on the simulated station.
    task = make_task("plug_insertion")
    init = task.sample_initial_state(0)
    prior = load_prior(str(default_prior(task.name, "force_prior")))
    config = StationConfig()
    controller = ForceRFTController(prior, init, config.time_step)
    diagram, station = wire(task, init, controller, config)
    svg = args.out / "force_prior_diagram.svg"
    svg.write_bytes(render_graphviz(diagram.GetGraphvizString(1), "svg"))
    s = simulate(diagram, station, args.seconds)
    print(f"2. by hand, force prior: TCP z {init.tcp_pose[2]:.3f} -> {s[2]:.3f} m; drew {svg}")

    # 3. The same wiring with your own operator behind the HumanArbiter.
    initial = np.r_[init.tcp_pose, init.gripper_command]
    controller = ForceRFTController(prior, init, config.time_step,
                                    operator=LiftOperator(initial))
    diagram, station = wire(task, init, controller, config)
    svg = args.out / "own_operator_diagram.svg"
    svg.write_bytes(render_graphviz(diagram.GetGraphvizString(1), "svg"))
    simulator = Simulator(diagram)
    station.set_initial_state(simulator.get_mutable_context())
    simulator.AdvanceTo(1.9)  # inside the operator's window
    root = simulator.get_context()
    arbiter = controller.GetSubsystemByName("human_arbiter")
    mode = arbiter.GetOutputPort("arbiter").Eval(arbiter.GetMyContextFromRoot(root))[0]
    s = station.GetOutputPort("tcp_state").Eval(station.GetMyContextFromRoot(root))
    print(f"3. own operator: mode at 1.9 s {'human' if mode > 0.5 else 'autonomous'}, "
          f"TCP z {s[2]:.3f} m; drew {svg}")


if __name__ == "__main__":
    main()
