"""Where an episode's wall time goes (issue 14): one episode of a scenario, and a table of
its wall time by part, ending with ``plant share: NN %``.

How each row is measured:
- **plant discrete step**: the plant alone (MultibodyPlant and SceneGraph in a diagram of
  their own, no Python system in it) replaying the episode's plant inputs (the arm's
  torques and the fingers' desired state, recorded at every 2 ms step of a third run of
  the episode and played back step for step), from the same initial state to the same
  time, in 0.1 s windows that start from the episode's own states (see replay_plant);
  its wall time. (Until session 38 this row sampled one step on copies of
  the context and counted it 149 % of an expert episode: the copies' cold caches.)
- **camera rendering**: the renders the episode made (calls of the RGBA->RGB converter after
  each sensor) times the median cost of rendering both cameras in place, every 0.5 s of a
  third run, between decisions (the images stale, the step's caches warm);
- **Python systems** (impedance loop and F/T sensor; prior inference; actor, filter and
  arbiter; recorder; tasks' operators and detectors): their self time under cProfile in a
  second run of the same episode, with the C calls they make (torch, numpy, pydrake
  evaluations that do not re-enter the simulator) counted to their caller; cProfile inflates
  Python time, so these rows are scaled by the second run's overhead: estimates, as
  cProfile's cost per call falls unevenly (timed in place with perf_counter, the expert's
  impedance loop took 28 % of the episode where this row reads 17 %). The
  prior decodes in a thread of its own (``MotionPrior``, overlapped with the plant), whose
  time (which cProfile sees since Python 3.12) is left out of the row: the row is the
  prior's work in the diagram's thread plus the time that thread waited for decodings in
  the first run, and a line below the table gives the decodings' own total;
- **Drake framework and the rest**: the episode's wall time minus the rows above (event
  dispatch, cache, the visualizer's publishing, pybind11 crossings).

With ``--perf`` a fourth run is sampled in place by Linux ``perf`` (the diagram's thread
only, one sample per 5 ms of its CPU time, with DWARF call stacks): each sample is counted
to the plant's step when its stack passes through ``MultibodyPlant::CalcStepUnrestricted``,
to the Python systems' updates when it passes through the simulator's discrete updates (or
the other unrestricted ones), to renders through the render engine, else to the rest of the
simulator; the wall time the thread spent off the CPU (waiting for the decoding thread and
the render threads) is the remainder. The replay above times the plant alone, its caches
warm; in place, beside the Python systems and the decoding thread, the same steps cost
more (session 40: 0.75 against 0.52 ms a step), so with ``--perf`` the last line gives the
plant's share in place. Needs ``perf`` on the PATH and permission to sample this process
(``kernel.perf_event_paranoid`` <= 1, or root).

Usage: .venv/bin/python scripts/profile_episode.py SCENARIO [--seed N] [--controller K]
           [--no-record] [--replay] [--perf] [--json OUT.json]
"""

import argparse
import cProfile
import json
import platform
import pstats
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import torch

from forcerft_drake.episode import CHECK_PERIOD, run_episode
from forcerft_drake.scenario import PRIOR_CONTROLLERS, load_scenario

GROUPS = (  # (row, path fragments of the Python files it owns), first match wins
    ("impedance loop and F/T sensor", ("stations/impedance.py", "stations/ft_sensor.py",
                                       "stations/tcp_sensor.py", "systems/wrench_filter.py")),
    ("prior inference", ("forcerft_drake/prior/", "systems/motion_prior.py", "/torch/",
                         "/lerobot/", "/transformers/", "/safetensors/")),
    ("actor, filter and arbiter", ("systems/residual_actor.py", "systems/safety_filter.py",
                                   "systems/human_arbiter.py", "systems/chunk_scheduler.py",
                                   "systems/chunk_schedule.py", "residual_features.py",
                                   "residual_policy.py", "forcerft_drake/actions.py")),
    ("recorder", ("systems/episode_recorder.py", "forcerft_drake/records.py", "/mcap/",
                  "/PIL/")),
    ("tasks: scripted controllers, operators, detectors", ("forcerft_drake/tasks/",
                                                            "systems/operator_base.py")),
)
# C calls that re-enter the simulator (their time belongs to whatever they trigger).
REENTRANT = ("AdvanceTo", "Eval", "Publish", "ForcedPublish")


def _group(filename: str) -> str | None:
    for row, fragments in GROUPS:
        if any(f in filename for f in fragments):
            return row
    return None


def python_rows(profile: cProfile.Profile) -> dict[str, float]:
    """Self time per group; a C function's self time goes to its callers' groups in
    proportion to their calls, unless it re-enters the simulator."""
    stats = pstats.Stats(profile).stats
    rows: dict[str, float] = {}
    for (filename, _, name), (_, _, tottime, _, callers) in stats.items():
        if filename == "~":  # a C function
            if any(name.endswith(f"{r}'") or f".{r}" in name or f"'{r}'" in name
                   for r in REENTRANT):
                continue
            total = sum(c[1] for c in callers.values()) or 1
            for (caller_file, _, _), counts in callers.items():
                row = _group(caller_file)
                if row:
                    rows[row] = rows.get(row, 0.0) + tottime * counts[1] / total
            continue
        row = _group(filename)
        if row:
            rows[row] = rows.get(row, 0.0) + tottime
    # Since Python 3.12 cProfile sees every thread (sys.monitoring), the MotionPrior's
    # decoding thread included: that time is not the diagram's thread's, and the first
    # run's wait for it is added below.
    threaded = sum(cumtime for (filename, _, name), (_, _, _, cumtime, _) in stats.items()
                   if filename.endswith("systems/motion_prior.py") and name == "_in_thread")
    if threaded and "prior inference" in rows:
        rows["prior inference"] = max(0.0, rows["prior inference"] - threaded)
    return rows


def renders(profile: cProfile.Profile) -> int:
    for (filename, _, name), (_, calls, *_rest) in pstats.Stats(profile).stats.items():
        if filename.endswith("stations/cameras.py") and name == "_calc":
            return calls
    return 0


class Snapshots:
    """The times at which the cost samples are taken: every ``period`` s of the episode (a
    periodic publish of a tap system added through ``add_systems``)."""

    def __init__(self, period: float = 0.5):
        self.period, self.times = period, []

    def add_systems(self, builder, station, controller):
        from pydrake.systems.framework import LeafSystem

        snapshots = self

        class Tap(LeafSystem):
            def __init__(self):
                super().__init__()
                self.DeclarePeriodicPublishEvent(snapshots.period, snapshots.period / 4,
                                                 self._take)

            def _take(self, context):
                snapshots.times.append(context.get_time())

        builder.AddNamedSystem("profile_tap", Tap())


def _timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def record_plant_inputs(scenario, seed: int, duration: float, times: list[float]):
    """A third run of the episode to ``duration``, recording the plant's inputs at every
    step and timing both cameras' renders on copies of the context at ``times``. Returns
    (step times, arm torques, finger desired states and plant states at each, the median
    cost of one render)."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import EventStatus

    from forcerft_drake.episode import build_episode

    bundle = build_episode(scenario, seed)
    if bundle.prior is not None:
        bundle.prior.reset(seed)
    station, plant = bundle.station, bundle.station.plant
    simulator = Simulator(bundle.diagram)
    station.set_initial_state(simulator.get_mutable_context())
    steps, torques, fingers, states = [], [], [], []

    h = scenario.station.time_step

    def monitor(root):
        # After each step the plant's inputs are the controller's new state: what the
        # plant's next step reads. The monitor also runs where an AdvanceTo ends between
        # two steps: nothing has changed there, and one value per step is kept.
        t = root.get_time()
        if abs(t / h - round(t / h)) > 1e-6:
            return EventStatus.Succeeded()
        if steps and abs(t - steps[-1]) < h / 2:
            steps.pop(), torques.pop(), fingers.pop(), states.pop()
        context = plant.GetMyContextFromRoot(root)
        steps.append(t)
        states.append(plant.GetPositionsAndVelocities(context))
        torques.append(plant.get_actuation_input_port(station.arm).Eval(context).copy())
        fingers.append(plant.get_desired_state_input_port(station.tool).Eval(context).copy())
        return EventStatus.Succeeded()

    simulator.set_monitor(monitor)
    simulator.Initialize()
    render_costs = []
    for t in [t for t in times if t < duration] + [duration]:
        simulator.AdvanceTo(t)
        if scenario.station.cameras and t < duration:
            # In place: the sample times fall between decisions, so the images are stale
            # and render afresh, on the caches the step left warm. (Until session 39 this
            # timed copies of the context, whose copied render engine renders its first
            # frame at several times the cost: 17 ms a render where 4-6 ms are paid.)
            station_context = station.GetMyContextFromRoot(simulator.get_context())
            render_costs.append(_timed(lambda c=station_context: [
                station.GetOutputPort(n).Eval(c) for n in ("camera_ext", "camera_wrist")]))
    if bundle.prior is not None:
        bundle.controller.GetSubsystemByName("motion_prior").finish()
    render = statistics.median(render_costs) / 2 if render_costs else 0.0
    return steps, torques, fingers, states, render


def replay_plant(scenario, seed: int, steps, torques, fingers, states):
    """The plant alone on the recorded inputs, window by window: (its wall time over all
    windows, the largest difference between a window's last positions and the episode's).

    Each 0.1 s window (the episode's outcome-check period) starts from the episode's own
    state: torques replayed open loop drift from a closed-loop trajectory within about a
    second (the impedance loop's feedback is not there to correct them), and the episode's
    contact states are what is to be timed. Setting the state clears the plant's caches,
    as the episode's 10 Hz unrestricted updates do."""
    import numpy as np
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial

    from forcerft_drake.scenario import scenario_task
    from forcerft_drake.stations.sim_station import add_station_plant

    task = scenario_task(scenario)
    builder = DiagramBuilder()
    plant, _, arm, tool, _ = add_station_plant(builder, task, task.sample_initial_state(seed),
                                               scenario.station)
    h = scenario.station.time_step
    # Zero-order holds switching half a step before each recorded step time, so that the
    # step at t reads the value recorded at t however t's last bits fall.
    breaks = np.concatenate([np.asarray(steps) - h / 2, [steps[-1] + h / 2]])
    for values, port in ((torques, plant.get_actuation_input_port(arm)),
                         (fingers, plant.get_desired_state_input_port(tool))):
        values = np.asarray(values).T
        source = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(
            breaks, np.hstack([values, values[:, -1:]]))))
        builder.Connect(source.get_output_port(), port)
    simulator = Simulator(builder.Build())
    root = simulator.get_mutable_context()
    context = plant.GetMyMutableContextFromRoot(root)
    plant.SetPositionsAndVelocities(context, states[0])
    simulator.Initialize()
    window = max(1, round(CHECK_PERIOD / h))
    wall, deviation = 0.0, 0.0
    for start in range(0, len(steps) - 1, window):
        end = min(start + window, len(steps) - 1)
        plant.SetPositionsAndVelocities(context, states[start])
        wall += _timed(lambda t=steps[end]: simulator.AdvanceTo(t))
        deviation = max(deviation, float(abs(plant.GetPositionsAndVelocities(context)
                                             - states[end])[:plant.num_positions()].max()))
    return wall, deviation


PERF_PERIOD_NS = 5_000_000  # one sample per 5 ms of the diagram thread's CPU time
# (row, a frame that puts a sample in it), first match wins; samples outside the simulator's
# AdvanceTo and Initialize (building, the recorder's closing) are not the episode's.
PERF_ROWS = (("plant discrete step", "MultibodyPlant<double>::CalcStepUnrestricted"),
             ("camera rendering (the diagram thread's part)", "Render"),
             ("Python systems' updates (compiled loop included)",
              "Simulator<double>::HandleDiscreteUpdate"),
             ("Python systems' updates (compiled loop included)",
              "Simulator<double>::HandleUnrestrictedUpdate"),
             ("the rest of the simulator", "Simulator<double>::"))


def perf_rows(script: str) -> tuple[dict[str, float], int]:
    """CPU seconds by PERF_ROWS from ``perf script`` output (samples separated by blank
    lines, a header line, then one frame per line, innermost first), and the sample count."""
    seconds: dict[str, float] = {}
    count = 0
    for sample in script.split("\n\n"):
        lines = [line.strip() for line in sample.splitlines() if line.strip()]
        if not lines:
            continue
        count += 1
        frames = [re.sub(r"\+0x[0-9a-f]+$", "", line.split(" ", 1)[-1]) for line in lines]
        for row, frame in PERF_ROWS:
            if any(frame in f for f in frames):
                seconds[row] = seconds.get(row, 0.0) + PERF_PERIOD_NS * 1e-9
                break
    return seconds, count


def perf_run(scenario, seed: int, scratch: Path, record: bool, args):
    """The episode once more under ``perf record`` (the diagram's thread); returns (its
    result, the CPU seconds by PERF_ROWS, the number of samples)."""
    data = scratch / "perf.data"
    perf = subprocess.Popen(
        ["perf", "record", "-q", "-e", "cpu-clock", "-c", str(PERF_PERIOD_NS),
         "--call-graph", "dwarf,32768", "-t", str(threading.get_native_id()), "-o", str(data)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    time.sleep(0.5)  # perf attaches before the episode starts
    if perf.poll() is not None:
        sys.exit(f"profile_episode: perf record failed: {perf.stderr.read().decode().strip()}")
    try:
        result, _ = run_episode(scenario, seed, meshcat=meshcat(args),
                                record_path=scratch / "c.mcap" if record else None)
    finally:
        perf.send_signal(signal.SIGINT)
        perf.wait()
    # --no-inline: resolving inlined frames runs addr2line per address (minutes, not s).
    script = subprocess.run(["perf", "script", "--no-inline", "-F", "ip,sym", "-i", str(data)],
                            capture_output=True, text=True, check=True).stdout
    seconds, count = perf_rows(script)
    return result, seconds, count


def meshcat(args):
    if not args.replay:
        return None
    from pydrake.geometry import Meshcat

    return Meshcat()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario")
    parser.add_argument("--seed", type=int)
    parser.add_argument("--controller")
    parser.add_argument("--no-record", action="store_true", help="no MCAP recorder")
    parser.add_argument("--replay", action="store_true", help="with the Meshcat visualizer "
                        "recording the replay, as `forcerft run` does")
    parser.add_argument("--perf", action="store_true", help="also sample a fourth run in "
                        "place with Linux perf, and give the plant's share in place")
    parser.add_argument("--json", type=Path, help="also write the table as JSON")
    args = parser.parse_args()
    if args.perf and shutil.which("perf") is None:
        sys.exit("profile_episode: --perf needs Linux perf on the PATH")
    torch.set_num_threads(1)
    overrides = {k: v for k, v in (("seed", args.seed), ("controller", args.controller))
                 if v is not None}
    scenario = load_scenario(args.scenario, overrides)
    seed = scenario.seed
    record = scenario.controller in PRIOR_CONTROLLERS and not args.no_record

    with tempfile.TemporaryDirectory() as scratch:
        snapshots = Snapshots()
        path = Path(scratch) / "a.mcap" if record else None
        result, bundle = run_episode(scenario, seed, record_path=path, meshcat=meshcat(args),
                                     add_systems=snapshots.add_systems)
        wall = result.wall_time
        profile = cProfile.Profile()
        path = Path(scratch) / "b.mcap" if record else None
        profile.enable()
        profiled, _ = run_episode(scenario, seed, record_path=path, meshcat=meshcat(args))
        profile.disable()
        sampled = perf_run(scenario, seed, Path(scratch), record, args) if args.perf else None
    steps = round(result.duration / scenario.station.time_step)
    times, torques, fingers, states, render_cost = record_plant_inputs(
        scenario, seed, result.duration, snapshots.times)
    plant_wall, deviation = replay_plant(scenario, seed, times, torques, fingers, states)
    plant_cost = plant_wall / max(1, len(times) - 1)
    overhead = profiled.wall_time / wall  # cProfile's slowdown of the same episode
    rows = {"plant discrete step": plant_wall,
            "camera rendering": renders(profile) * render_cost}
    rows.update({row: t / overhead for row, t in python_rows(profile).items()})
    decoding = None
    if bundle.prior is not None:  # the diagram's thread waited this long for the decoding thread
        motion = bundle.controller.GetSubsystemByName("motion_prior")
        decoding = (len(motion.chunk_seconds), sum(motion.chunk_seconds),
                    motion.waited_seconds)
        rows["prior inference"] = rows.get("prior inference", 0.0) + motion.waited_seconds
    rows["Drake framework and the rest"] = wall - sum(rows.values())
    cpu = platform.processor() or platform.machine()
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in
                   Path("/proc/cpuinfo").read_text().splitlines()
                   if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    print(f"{scenario.name} seed {seed}, {scenario.controller}, record {record}: "
          f"{result.duration:.1f} s simulated in {wall:.1f} s wall (real-time factor "
          f"{result.duration / wall:.2f}); {steps} plant steps at {1e3 * plant_cost:.2f} ms, "
          f"{renders(profile)} renders at {1e3 * render_cost:.2f} ms; CPU {cpu}")
    print(f"{'part':<52}{'wall s':>9}{'share':>8}")
    for row, seconds in rows.items():
        print(f"{row:<52}{seconds:>9.1f}{100 * seconds / wall:>7.1f}%")
    if decoding is not None:
        print(f"prior decoding, in its own thread: {decoding[0]} chunks, {decoding[1]:.1f} s; "
              f"the diagram's thread waited {decoding[2]:.1f} s of it (the row above)")
    print(f"the plant alone replayed the episode's {len(times) - 1} steps in 0.1 s windows "
          f"from its states; every window ended within {deviation:.1e} (m or rad) of them")
    share = rows["plant discrete step"] / wall
    in_place = None
    if sampled is not None:
        perf_result, cpu_rows, samples = sampled
        perf_wall = perf_result.wall_time
        off_cpu = perf_wall - sum(cpu_rows.values())
        print(f"replayed alone, the plant is {100 * share:.0f} % of the episode")
        print(f"in place, sampled by perf (a fourth run, {perf_wall:.1f} s wall; the diagram "
              f"thread's CPU, {samples} samples of {PERF_PERIOD_NS / 1e6:.0f} ms):")
        for row in dict.fromkeys(r for r, _ in PERF_ROWS):
            seconds = cpu_rows.get(row, 0.0)
            print(f"  {row:<50}{seconds:>9.1f}{100 * seconds / perf_wall:>7.1f}%")
        print(f"  {'off the CPU (waiting: decoding, render threads)':<50}{off_cpu:>9.1f}"
              f"{100 * off_cpu / perf_wall:>7.1f}%")
        plant_in_place = cpu_rows.get("plant discrete step", 0.0)
        steps_sampled = max(1, round(perf_result.duration / scenario.station.time_step))
        in_place = plant_in_place / perf_wall
        print(f"  the plant's step in place: {1e3 * plant_in_place / steps_sampled:.2f} ms a "
              f"step (replayed alone: {1e3 * plant_cost:.2f} ms)")
        share = in_place
    print(f"plant share: {100 * share:.0f} %")
    if args.json:
        args.json.write_text(json.dumps({
            "scenario": scenario.name, "seed": seed, "controller": scenario.controller,
            "record": record, "duration_s": result.duration, "wall_s": wall, "cpu": cpu,
            "rows_s": rows, "plant_share": share, "cprofile_overhead": overhead,
            "replay_deviation": deviation,
            "perf": None if sampled is None else {
                "wall_s": sampled[0].wall_time, "cpu_rows_s": sampled[1],
                "samples": sampled[2], "plant_share_in_place": in_place}}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
