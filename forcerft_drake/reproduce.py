"""``forcerft reproduce``: the paper's evaluation protocol (R28-R31) as one resumable pipeline.

**Units.** Every piece of work is one unit with one result file under ``DIR/units/``, written
atomically:

- a *trial*: one autonomous evaluation episode (R29) of a method on a task and seed;
- an *online* run (R30) of a variant on a task, in ``DIR/online/<task>/<variant>/``, with its
  own budget and the task's scripted operator (the same takeover criteria for every variant).

**The plan** (``plan``), for ``trials`` seeds from ``first_seed``:

- Table I, every task: SmolVLA-SFT and the force prior; the online runs of residual imitation
  and ForceRFT, then trials of each run's final actor;
- Table II, plug insertion: the online runs of ForceRFT without Δw and without wrist
  feedback, then trials of their final actors;
- the checkpoint curve, every task: ForceRFT's actor at each 500-cycle checkpoint of its run
  (the first checkpoint at or past each multiple of 500 joint cycles) and at its end.

Trials of an online method wait for its run; the plan grows as runs finish. A second call
skips finished units and continues an unfinished run from its newest checkpoint. A unit that
raises is retried once; if it fails again, ``<unit>.failed.json`` says why, the pipeline goes
on, and the next call tries it again.

**Executors.** ``jobs`` local worker processes (the default, no extra package), or Ray
(``ray="local"`` starts one with ``jobs`` CPUs, ``"auto"`` or an address joins a cluster),
one CPU per unit. A unit's result does not depend on which executor ran it: episodes and
online runs are seeded, and timings are kept apart under ``timing``.
"""

from __future__ import annotations

import json
import os
import statistics
import time
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path

from forcerft_drake.errors import ForceRFTError
from forcerft_drake.outputs import write_atomic

TASKS = ("plug_insertion", "ring_on_peg", "wiping")
PRIOR_METHODS = ("smolvla_sft", "force_prior")
TABLE1_VARIANTS = ("residual-imitation", "forcerft")
ABLATIONS = ("no-dw", "no-wrist")  # Table II, plug insertion only (R30)
ABLATION_TASK = "plug_insertion"
CURVE_EVERY = 500  # joint cycles between the curve's checkpoints (R30)
FINAL = "final"
UNITS, ONLINE, PLAN_FILE = "units", "online", "plan.json"
RECORDS = "records"  # a trial's MCAP record: DIR/records/<unit>.mcap
CODE_FILE = "code.json"  # the code versions that ran units here


@dataclass
class ReproduceConfig:
    tasks: list[str] = field(default_factory=lambda: list(TASKS))
    trials: int = 30
    budget_minutes: float = 30.0
    first_seed: int = 1000
    curve: bool = True  # the checkpoint curve's evaluations
    ablations: bool = True  # Table II (when plug insertion is among the tasks)
    scenarios: str = ""  # folder of <task>.yaml and <task>_operator.yaml (default diagrams/)

    def scenario_dir(self) -> Path:
        from forcerft_drake.scenario import DIAGRAMS

        return Path(self.scenarios) if self.scenarios else DIAGRAMS


@dataclass(frozen=True)
class Unit:
    kind: str  # "trial" | "online"
    task: str
    method: str  # a prior controller, or an online variant
    seed: int = -1  # trials
    checkpoint: str = ""  # trials of an online variant: a checkpoint name or FINAL

    @property
    def id(self) -> str:
        if self.kind == "online":
            return f"online__{self.task}__{self.method}"
        at = f"@{self.checkpoint}" if self.checkpoint else ""
        return f"trial__{self.task}__{self.method}{at}__{self.seed}"

    @property
    def depends_on(self) -> str | None:
        """The online unit whose checkpoints this trial evaluates."""
        return Unit("online", self.task, self.method).id if self.checkpoint else None


def online_variants(config: ReproduceConfig, task: str) -> tuple[str, ...]:
    extra = ABLATIONS if config.ablations and task == ABLATION_TASK else ()
    return (*TABLE1_VARIANTS, *extra)


def curve_checkpoints(online_result: dict) -> list[str]:
    """The run's first checkpoint at or past each multiple of CURVE_EVERY cycles."""
    picked, next_mark = [], CURVE_EVERY
    for name, cycles in online_result["checkpoints"]:
        if cycles >= next_mark:
            picked.append(name)
            next_mark = (cycles // CURVE_EVERY + 1) * CURVE_EVERY
    return [c for c in picked if c != online_result["final"]]


def plan(config: ReproduceConfig, done: dict[str, dict]) -> list[Unit]:
    """Every unit of the protocol that is known now: the trials of an online variant appear
    once its run is done (their checkpoints are named by it).

    The order is the order of submission, task by task (so that a run that goes session
    by session finishes tasks in turn). Within a task: Table I's online runs first (each
    heads the longest chain, a run some 40 trials long and then the trials of its actor),
    then the trials of their final actors (ForceRFT's first), the priors' trials, ForceRFT's
    curve, and last Table II's runs and their trials. On two workers this gives a task's
    Table I, its headline, in one stretch; on a cluster (twice as many units submitted as
    CPUs) every run still starts among the first."""
    seeds = range(config.first_seed, config.first_seed + config.trials)
    units: list[Unit] = []

    def trials_of(online: Unit, curve: bool = False) -> list[Unit]:
        result = done.get(online.id)
        if result is None:
            return []
        checkpoints = curve_checkpoints(result) if curve else [FINAL]
        return [Unit("trial", online.task, online.method, s, c)
                for c in checkpoints for s in seeds]

    for task in config.tasks:
        runs = [Unit("online", task, v) for v in TABLE1_VARIANTS]
        units += runs
        for online in sorted(runs, key=lambda u: u.method != "forcerft"):
            units += trials_of(online)
        units += [Unit("trial", task, m, s) for m in PRIOR_METHODS for s in seeds]
        if config.curve:
            units += trials_of(Unit("online", task, "forcerft"), curve=True)
        for variant in online_variants(config, task)[len(TABLE1_VARIANTS):]:
            ablation = Unit("online", task, variant)
            units += [ablation, *trials_of(ablation)]
    return units


# -- running one unit (in a worker) -----------------------------------------------------------
def _unit_file(out: Path, unit: Unit, failed: bool = False) -> Path:
    return out / UNITS / f"{unit.id}{'.failed' if failed else ''}.json"


def _checkpoint_dir(out: Path, unit: Unit) -> Path:
    run = out / ONLINE / unit.task / unit.method
    if unit.checkpoint == FINAL:
        return run  # a run directory means its latest checkpoint (load_actor)
    return run / "checkpoints" / unit.checkpoint


def run_unit(unit: Unit, config: ReproduceConfig, out: Path) -> dict:
    """Run ``unit`` and return its result (the caller writes it)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    started = time.perf_counter()
    result = _run_trial(unit, config, out) if unit.kind == "trial" else _run_online(
        unit, config, out)
    result["unit"] = asdict(unit)
    result["timing"] = {**result.get("timing", {}), "unit_wall_s": time.perf_counter() - started}
    return result


def record_path(out: Path, unit: Unit) -> Path:
    return Path(out) / RECORDS / f"{unit.id}.mcap"


def residual_bound_summary(action_std) -> dict:
    """R16's c_res and what it allows per translation axis in mm (c_res · σ_j)."""
    from forcerft_drake.actions import residual_bound

    c_res = residual_bound(action_std)
    return {"c_res": c_res,
            "translation_mm": [1000.0 * c_res * float(s) for s in list(action_std)[:3]]}


def scenario_residual_bound(config: ReproduceConfig, task: str) -> dict | None:
    """The bound of the force prior the task's scenario names now: for results written
    before trials carried their own (``residual_bound``)."""
    from forcerft_drake.controller import resolve_prior
    from forcerft_drake.prior.demo_data import PriorStats
    from forcerft_drake.scenario import load_scenario

    try:
        scenario = load_scenario(config.scenario_dir() / f"{task}.yaml")
        checkpoint = resolve_prior(task, "force_prior", scenario.prior.checkpoint)
        return residual_bound_summary(PriorStats.load(checkpoint).action.std)
    except (ForceRFTError, OSError, ValueError):
        return None


def _run_trial(unit: Unit, config: ReproduceConfig, out: Path) -> dict:
    from forcerft_drake.episode import run_episode
    from forcerft_drake.records import PART_SUFFIX, read_episode, record_digest
    from forcerft_drake.scenario import load_scenario

    overrides = {"controller": unit.method if unit.method in PRIOR_METHODS else "force_prior"}
    if unit.checkpoint:
        overrides["actor.checkpoint"] = str(_checkpoint_dir(out, unit).resolve())
    scenario = load_scenario(config.scenario_dir() / f"{unit.task}.yaml", overrides)
    record = record_path(out, unit)
    record.parent.mkdir(parents=True, exist_ok=True)
    # A record without a result file is from an attempt that was killed or raised: this
    # attempt writes it again (the recorder refuses to overwrite).
    record.unlink(missing_ok=True)
    record.with_name(record.name + PART_SUFFIX).unlink(missing_ok=True)
    result, bundle = run_episode(scenario, unit.seed, record_path=record)
    data = result.to_dict()
    timing = {"wall_time": data.pop("wall_time"),
              "real_time_factor": data.pop("real_time_factor")}
    # Relative, so the result is the same on every executor and the directory can move.
    data["record"] = record.relative_to(out).as_posix()
    data["residual_bound"] = residual_bound_summary(bundle.prior.stats.action.std)
    # The report's facts from the record, kept beside it: a reproduction whose MCAP files
    # are not kept (they are ~0.3 MB a trial) still says why.
    data["record_digest"] = record_digest(read_episode(record), data["residual_bound"])
    return {**data, "timing": timing}


def _run_online(unit: Unit, config: ReproduceConfig, out: Path) -> dict:
    import dataclasses

    from forcerft_drake.controller import resolve_prior
    from forcerft_drake.online import OnlineConfig, OnlineRun, simulated_runner
    from forcerft_drake.prior.demo_data import PriorStats
    from forcerft_drake.scenario import load_scenario

    scenario = load_scenario(config.scenario_dir() / f"{unit.task}_operator.yaml",
                             {"online.variant": unit.method,
                              "online.budget_minutes": config.budget_minutes})
    run_dir = out / ONLINE / unit.task / unit.method
    resume = (run_dir / "checkpoints" / "latest").is_file()
    if run_dir.exists() and not resume:
        # Killed before its first checkpoint: nothing to continue from. Kept aside, not lost.
        run_dir.rename(run_dir.with_name(f"{run_dir.name}.stale-{time.strftime('%Y%m%d-%H%M%S')}"))
    online_config = OnlineConfig(task=unit.task, **dataclasses.asdict(scenario.online))
    checkpoint = resolve_prior(unit.task, "force_prior", scenario.prior.checkpoint)
    run = OnlineRun(online_config, run_dir, PriorStats.load(checkpoint),
                    simulated_runner(scenario), resume=resume, limits=scenario.limits)
    counters = run.run()
    root = run_dir / "checkpoints"
    return {"counters": counters, "final": (root / "latest").read_text().strip(),
            "checkpoints": _checkpoints_of(root), "resumed": resume}


def _checkpoints_of(root: Path) -> list[list]:
    """[name, joint cycles] of every checkpoint under ``root`` (names start cycle_NNNNNNN)."""
    names = sorted(p.name for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    return [[n, int(n.split("_")[1])] for n in names]


# -- executors -----------------------------------------------------------------------------
class InlineExecutor:
    """One unit at a time in this process (--jobs 1)."""

    capacity = 1  # submit runs the unit, so one at a time keeps the progress live

    def submit(self, fn, *args) -> Future:
        future: Future = Future()
        try:
            future.set_result(fn(*args))
        except BaseException as error:  # noqa: BLE001 - handed to the caller like a pool's
            future.set_exception(error)
        return future

    def shutdown(self) -> None:
        pass


class RayExecutor:
    """Units as Ray tasks of one CPU each; ``address`` "local" starts a local Ray with
    ``cpus`` CPUs, anything else ("auto", "ray://host:10001", "host:6379") joins a cluster."""

    def __init__(self, address: str, cpus: int):
        try:
            import ray
        except ImportError:
            raise ForceRFTError("--ray needs Ray: pip install 'forcerft_drake[ray]'") from None
        self._ray = ray
        env = {"env_vars": {"OMP_NUM_THREADS": "1"}}
        # Ray gives its raylet 30 s to register; on a loaded 2-core machine that is not
        # always enough.
        os.environ.setdefault("RAY_raylet_start_wait_time_s", "120")
        try:
            if address == "local":
                # This Ray ignores the variable and waits 30 s; a local start that timed
                # out (twice in four CI runs here: the raylet's registration, or once the
                # GCS server's port file) is tried again from scratch.
                for attempt in (1, 2, 3):
                    try:
                        ray.init(num_cpus=cpus, include_dashboard=False, runtime_env=env,
                                 log_to_driver=False)
                        break
                    except Exception as error:  # noqa: BLE001 - Ray raises a bare one
                        if attempt == 3 or "timed out" not in str(error).lower():
                            raise RuntimeError(str(error)) from None
                        ray.shutdown()
            else:
                ray.init(address=address, runtime_env=env, log_to_driver=False)
        except (ConnectionError, RuntimeError, ValueError) as error:
            raise ForceRFTError(f"--ray {address}: cannot start or join Ray "
                                f"({str(error).splitlines()[0]})") from None
        self._remotes: dict = {}
        self.capacity = 4 * max(1, int(ray.cluster_resources().get("CPU", cpus)))

    def submit(self, fn, *args) -> Future:
        if fn not in self._remotes:
            self._remotes[fn] = self._ray.remote(num_cpus=1, max_retries=0)(fn)
        return self._remotes[fn].remote(*args).future()

    def shutdown(self) -> None:
        self._ray.shutdown()


def make_executor(jobs: int, ray: str | None):
    if ray is not None:
        return RayExecutor(ray, jobs)
    if jobs <= 1:
        return InlineExecutor()
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    # Spawned, not forked: a fork copies whatever locks the caller's threads (torch's, a
    # gRPC server's, a test suite's) held at that moment, and the tiny plan hung so inside
    # the full test suite (session 29) while it passed alone.
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"))
    pool.capacity = 2 * jobs
    return pool


# -- the pipeline -------------------------------------------------------------------------------
def load_done(out: Path) -> dict[str, dict]:
    done = {}
    for path in sorted((out / UNITS).glob("*.json")):
        if not path.name.endswith(".failed.json"):
            done[path.stem] = json.loads(path.read_text())
    return done


def start(out: Path, config: ReproduceConfig) -> None:
    """Create ``out`` or check that it holds a run of the same configuration."""
    out = Path(out)
    saved = out / PLAN_FILE
    settings = json.loads(json.dumps(asdict(config)))
    if saved.is_file():
        if json.loads(saved.read_text()) != settings:
            raise ForceRFTError(f"{out} holds a reproduction with other settings "
                                f"({saved}); use a new directory")
        return
    if out.exists() and any(out.iterdir()):
        raise ForceRFTError(f"output directory {out} already exists and is not a reproduction")
    (out / UNITS).mkdir(parents=True, exist_ok=True)
    write_atomic(saved, json.dumps(settings, indent=2))


def note_code_version(out: Path, version: str) -> None:
    """Append ``version`` to ``out/code.json`` unless it is the last one there: a report
    re-rendered later by other code still names the code that ran the units."""
    path = Path(out) / CODE_FILE
    versions = json.loads(path.read_text())["versions"] if path.is_file() else []
    if not versions or versions[-1] != version:
        write_atomic(path, json.dumps({"versions": [*versions, version]}, indent=1))


def execute(out: Path, config: ReproduceConfig, executor, runner=run_unit,
            progress=None, log=print) -> dict:
    """Run every unit not done yet; returns {"done", "failed", "blocked"} counts."""
    out = Path(out)
    done = load_done(out)
    running: dict[Future, Unit] = {}
    attempts: dict[str, int] = {}
    failed: dict[str, str] = {}

    capacity = getattr(executor, "capacity", 1)

    def submit_ready() -> None:
        busy = {u.id for u in running.values()}
        for unit in plan(config, done):
            if len(running) >= capacity:
                return
            if unit.id in done or unit.id in busy or unit.id in failed:
                continue
            if unit.depends_on is not None and unit.depends_on not in done:
                continue
            attempts[unit.id] = attempts.get(unit.id, 0) + 1
            running[executor.submit(runner, unit, config, out)] = unit
            busy.add(unit.id)

    submit_ready()
    while running:
        finished, _ = wait(list(running), return_when=FIRST_COMPLETED)
        for future in finished:
            unit = running.pop(future)
            error = future.exception()
            if error is None:
                result = future.result()
                write_atomic(_unit_file(out, unit), json.dumps(result, indent=1))
                _unit_file(out, unit, failed=True).unlink(missing_ok=True)
                done[unit.id] = result
            elif attempts[unit.id] < 2:
                log(f"reproduce: {unit.id} failed ({type(error).__name__}: {error}); "
                    "retrying once")
                attempts[unit.id] += 1
                running[executor.submit(runner, unit, config, out)] = unit
                continue
            else:
                message = f"{type(error).__name__}: {error}"
                log(f"reproduce: {unit.id} failed twice ({message}); going on")
                failed[unit.id] = message
                write_atomic(_unit_file(out, unit, failed=True),
                             json.dumps({"unit": asdict(unit), "error": message}, indent=1))
            if progress is not None:
                progress(len(done), len(plan(config, done)))
        submit_ready()
    units = plan(config, done)
    blocked = [u.id for u in units if u.id not in done and u.id not in failed]
    return {"done": len(done), "failed": len(failed), "blocked": len(blocked)}


def _curve_so_far(config: ReproduceConfig, unit: Unit, run: Path) -> list[str]:
    """The checkpoints of unfinished run ``run`` that the curve will evaluate once it ends
    (those after its newest are not written yet, and the newest is kept whole)."""
    from forcerft_drake.rl.checkpoints import CHECKPOINTS

    if not (config.curve and unit.method == "forcerft"):
        return []
    root = run / CHECKPOINTS
    return curve_checkpoints({"checkpoints": _checkpoints_of(root),
                              "final": (root / "latest").read_text().strip()})


def archive(out: Path, dest: Path) -> dict:
    """Copy reproduction ``out`` to ``dest`` without its bulky files, so that it can be kept
    (committed) and continued elsewhere: the plan, the code versions, every unit result file
    (each trial's carries its record's digest), the report and figures; of every finished
    online run its metrics and, as actors alone (``export_actor``), the checkpoints its
    trials evaluate. Left out: the trials' MCAP records (0.3 MB each) and the learner's full
    checkpoints. An unfinished online run is kept as far as its newest checkpoint
    (``online.copy_for_resume``: that checkpoint whole, its records without camera frames,
    its curve points as actors), so that a call on the archive continues it, to the same
    end as if it had not stopped; one with no checkpoint yet is left out and starts again
    (seeded, so the same run). ``dest`` may be an earlier archive of the same plan, which
    is brought up to date; anything else is refused. Returns what was kept."""
    import shutil

    from forcerft_drake.online import RECORDS as RUN_RECORDS
    from forcerft_drake.online import copy_for_resume
    from forcerft_drake.rl.checkpoints import CHECKPOINTS, export_actor

    out, dest = Path(out), Path(dest)
    saved = out / PLAN_FILE
    if not saved.is_file():
        raise ForceRFTError(f"--archive: {out} holds no reproduction (no {PLAN_FILE})")
    config = ReproduceConfig(**json.loads(saved.read_text()))
    if (dest / PLAN_FILE).is_file():
        if (dest / PLAN_FILE).read_text() != saved.read_text():
            raise ForceRFTError(f"--archive: {dest} archives a reproduction with other "
                                "settings; use a new directory")
    elif dest.exists() and any(dest.iterdir()):
        raise ForceRFTError(f"--archive: {dest} exists and is not an archive of {out}")
    (dest / UNITS).mkdir(parents=True, exist_ok=True)
    # First, so that an archive cut short is still recognised, and completed by a new call.
    write_atomic(dest / PLAN_FILE, saved.read_text())
    for name in (CODE_FILE, "report.md"):
        if (out / name).is_file():
            write_atomic(dest / name, (out / name).read_text())
    if (out / "figures").is_dir():
        shutil.copytree(out / "figures", dest / "figures", dirs_exist_ok=True)
    for path in sorted((out / UNITS).glob("*.json")):
        # One line a unit: the same content, smaller, and a diff of the kept copy lists
        # the units that changed rather than thousands of lines of digests.
        compact = json.dumps(json.loads(path.read_text()), separators=(",", ":"))
        write_atomic(dest / UNITS / path.name, compact + "\n")
    done = load_done(out)
    kept = {"units": len(done), "online_runs": [], "actors": 0, "unfinished": [],
            "continued": {}}
    for unit in plan(config, done):
        if unit.kind == "online":
            run = out / ONLINE / unit.task / unit.method
            run_dest = dest / ONLINE / unit.task / unit.method
            if unit.id in done:
                if (run_dest / RUN_RECORDS).exists():  # an earlier archive kept it unfinished
                    shutil.rmtree(run_dest)
                (run_dest / CHECKPOINTS).mkdir(parents=True, exist_ok=True)
                shutil.copyfile(run / "metrics.jsonl", run_dest / "metrics.jsonl")
                shutil.copyfile(run / CHECKPOINTS / "latest", run_dest / CHECKPOINTS / "latest")
                kept["online_runs"].append(unit.id)
            elif run.exists():
                counters = copy_for_resume(run, run_dest, _curve_so_far(config, unit, run))
                if counters is None:
                    kept["unfinished"].append(unit.id)
                else:
                    kept["continued"][unit.id] = counters
            continue
        if not unit.checkpoint:
            continue
        name = done[unit.depends_on]["final"] if unit.checkpoint == FINAL else unit.checkpoint
        target = dest / ONLINE / unit.task / unit.method / CHECKPOINTS / name
        if not target.exists():
            export_actor(out / ONLINE / unit.task / unit.method / CHECKPOINTS / name, target)
            kept["actors"] += 1
    return kept


# -- the plan on paper -----------------------------------------------------------------------
# Measured on this project's 2-core Xeon (README "Measured figures"): a prior trial runs at a
# real-time factor of about 1 (54.5 s a plug episode over 10 seeds), a 30-minute online run
# took 43.5 min of wall time (docs/online.md), with about 50 joint cycles per simulated minute.
DEFAULT_TRIAL_RTF = 1.0
DEFAULT_ONLINE_WALL_PER_BUDGET = 43.5 / 30.0
CYCLES_PER_SIM_MINUTE = 50.0


def estimate(config: ReproduceConfig, done: dict[str, dict]) -> dict:
    """Units of the whole protocol (those not known yet estimated from the budget) and their
    predicted wall time: from finished units' measured costs where there are any (median per
    task and kind), from the defaults above otherwise."""
    from forcerft_drake.tasks import make_task

    measured: dict[tuple, list[float]] = {}
    for result in done.values():
        unit = result["unit"]
        measured.setdefault((unit["task"], unit["kind"]), []).append(
            result["timing"]["unit_wall_s"])
    units, cost = [], 0.0
    known = plan(config, done)
    for unit in known:
        units.append((unit, unit.id in done))
    expected_curve = int(config.budget_minutes * CYCLES_PER_SIM_MINUTE // CURVE_EVERY)
    for task in config.tasks:
        for variant in online_variants(config, task):
            if Unit("online", task, variant).id in done:
                continue
            count = 1 + (expected_curve if config.curve and variant == "forcerft" else 0)
            units += [(Unit("trial", task, variant, -1, "?"), False)] * (count * config.trials)
    per_task = {}
    for unit, finished in units:
        if finished:
            continue
        if (unit.task, unit.kind) in measured:
            seconds = statistics.median(measured[(unit.task, unit.kind)])
        elif unit.kind == "online":
            seconds = config.budget_minutes * 60 * DEFAULT_ONLINE_WALL_PER_BUDGET
        else:
            seconds = make_task(unit.task).time_limit / DEFAULT_TRIAL_RTF
        cost += seconds
        per_task[unit.task] = per_task.get(unit.task, 0.0) + seconds
    online_cost = max((config.budget_minutes * 60 * DEFAULT_ONLINE_WALL_PER_BUDGET
                       for _ in config.tasks), default=0.0)
    return {"units": len(units), "done": sum(f for _, f in units),
            "trials": sum(u.kind == "trial" for u, _ in units),
            "online_runs": sum(u.kind == "online" for u, _ in units),
            "cpu_seconds_left": cost, "per_task_cpu_seconds_left": per_task,
            # The longest chain (an online run, then its trials) bounds any cluster.
            "critical_path_s": online_cost + max(
                (make_task(t).time_limit / DEFAULT_TRIAL_RTF for t in config.tasks),
                default=0.0)}


def wall_time(estimate_: dict, workers: int) -> float:
    return max(estimate_["cpu_seconds_left"] / workers,
               estimate_["critical_path_s"] if estimate_["cpu_seconds_left"] else 0.0)
