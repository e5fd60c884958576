"""Where an episode's wall time goes (issue 14): one episode of a scenario, and a table of
its wall time by part, ending with ``plant share: NN %``.

How each row is measured:
- **plant discrete step**: the episode's number of 2 ms steps times the median cost of one
  ``MultibodyPlant`` discrete update (contact geometry, SAP solve), timed on copies of the
  simulation context saved every 0.5 s of the episode, with the plant's inputs evaluated
  first so that only the plant's own step is timed;
- **camera rendering**: the renders the episode made (calls of the RGBA->RGB converter after
  each sensor) times the median cost of rendering both cameras on those saved contexts;
- **Python systems** (impedance loop and F/T sensor; prior inference; actor, filter and
  arbiter; recorder; tasks' operators and detectors): their self time under cProfile in a
  second run of the same episode, with the C calls they make (torch, numpy, pydrake
  evaluations that do not re-enter the simulator) counted to their caller; cProfile inflates
  Python time, so these rows are upper bounds, scaled by the second run's overhead. The
  prior decodes in a thread of its own (``MotionPrior``, overlapped with the plant), which
  cProfile does not see: its row adds the time the diagram's thread waited for decodings
  in the first run, and a line below the table gives the decodings' own total;
- **Drake framework and the rest**: the episode's wall time minus the rows above (event
  dispatch, cache, the visualizer's publishing, pybind11 crossings).

Usage: .venv/bin/python scripts/profile_episode.py SCENARIO [--seed N] [--controller K]
           [--no-record] [--replay] [--json OUT.json]
"""

import argparse
import cProfile
import json
import platform
import pstats
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

from forcerft_drake.episode import run_episode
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


def _timed(fn, repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def sample_costs(scenario, seed: int, times: list[float]) -> tuple[float, float]:
    """Median cost of one plant discrete update and of one render of both cameras, on
    contexts of the same episode replayed to ``times``."""
    from pydrake.systems.analysis import Simulator

    from forcerft_drake.episode import build_episode

    bundle = build_episode(scenario, seed)
    if bundle.prior is not None:
        bundle.prior.reset(seed)
    simulator = Simulator(bundle.diagram)
    station = bundle.station
    station.set_initial_state(simulator.get_mutable_context())
    simulator.Initialize()
    plant_costs, render_costs = [], []
    for t in times:
        simulator.AdvanceTo(t)
        root = simulator.get_context()
        for _ in range(2):
            clone = root.Clone()
            plant = station.plant
            plant_context = plant.GetMyContextFromRoot(clone)
            # A clone keeps its cache; setting the state (to itself) makes the step compute.
            plant.SetPositionsAndVelocities(plant_context,
                                            plant.GetPositionsAndVelocities(plant_context))
            for index in range(plant.num_input_ports()):  # inputs first: not the plant's
                port = plant.get_input_port(index)
                if port.HasValue(plant_context):
                    port.Eval(plant_context)
            # The plant's forced discrete update is its time step (the same computation as
            # the periodic one the simulator runs: contact geometry, then the SAP solve).
            plant_costs.append(_timed(lambda c=plant_context, p=plant: (
                p.ExecuteForcedEvents(c, publish=False)), repeats=1))
            if scenario.station.cameras:
                station_context = station.GetMyContextFromRoot(clone)
                render_costs.append(_timed(lambda c=station_context: [
                    station.GetOutputPort(n).Eval(c) for n in ("camera_ext",
                                                                "camera_wrist")], repeats=1))
    return (statistics.median(plant_costs),
            statistics.median(render_costs) / 2 if render_costs else 0.0)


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
    parser.add_argument("--json", type=Path, help="also write the table as JSON")
    args = parser.parse_args()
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
    steps = round(result.duration / scenario.station.time_step)
    plant_cost, render_cost = sample_costs(scenario, seed, snapshots.times)
    overhead = profiled.wall_time / wall  # cProfile's slowdown of the same episode
    rows = {"plant discrete step": steps * plant_cost,
            "camera rendering": renders(profile) * render_cost}
    rows.update({row: t / overhead for row, t in python_rows(profile).items()})
    decoding = None
    if bundle.prior is not None:  # decoded in its own thread, which cProfile does not see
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
    share = rows["plant discrete step"] / wall
    print(f"plant share: {100 * share:.0f} %")
    if args.json:
        args.json.write_text(json.dumps({
            "scenario": scenario.name, "seed": seed, "controller": scenario.controller,
            "record": record, "duration_s": result.duration, "wall_s": wall, "cpu": cpu,
            "rows_s": rows, "plant_share": share, "cprofile_overhead": overhead}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
