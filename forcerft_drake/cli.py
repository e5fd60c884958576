"""The ``forcerft`` command."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from forcerft_drake.errors import ForceRFTError

# Literal so that `forcerft --help` does not import drake; a test keeps it in sync.
CONTROLLER_CHOICES = ["expert", "nominal", "idle", "force_prior", "smolvla_sft", "teleop"]
# = PretrainConfig's updates, peak_lr, warmup and near_fraction; literal for the same reason
PRETRAIN_DEFAULTS = {"updates": 8_000, "peak_lr": 5e-4, "warmup": 300, "near_fraction": 0.0}

DESCRIPTION = """ForceRFT on Drake: simulated FR3 station, contact tasks and controllers.

Every simulation command reads one scenario file (diagrams/*.yaml; --set KEY=VALUE
overrides a key). commands:
  run       run one episode of a scenario and write summary.json, replay.html, diagram.svg
            (and episode.mcap, the decision record, for the prior controllers)
  draw      render a scenario's diagram graph to SVG or PNG
  evaluate  run many seeded episodes of a scenario and count successes (R29)
  collect-demos  record demonstrations (scripted expert, or a human teleoperating) as a
                 LeRobotDataset v3
  collect-corrections  record the scripted operator's corrections of a prior as more
                       demonstrations (human-gated DAgger, issue 10)
  train-prior    supervised fine-tuning of the force prior or the SmolVLA-SFT baseline (R7)
  check-dataset  check that a LeRobotDataset has what the force prior needs (one line a problem)
  online         human-in-the-loop residual RL with an operator in the loop (R18-R27, R30)
  reproduce      the paper's whole protocol (Table I, Table II, curves) with a report
  render-corpus      render the station's randomized scenes for backbone pretraining
  pretrain-backbone  pretrain the prior's vision-language backbone on that corpus
  probe-ft       read a HEX-E force/torque sensor's first samples (wiring a real cell)
"""


def _scenario(args, overrides: dict, operator_default: bool = False):
    """The scenario of a command: its file (or ``--task``'s shipped one), then ``--set``
    KEY=VALUE pairs, then the command's own flags (each overrides one key)."""
    from forcerft_drake.scenario import default_scenario, load_scenario, parse_override

    path = getattr(args, "scenario", None)
    task = getattr(args, "task", None)
    if path is None:
        if task is None:
            raise ForceRFTError("give a scenario file (see diagrams/) or --task TASK")
        path = default_scenario(task, operator=operator_default)
    merged = dict(parse_override(text) for text in getattr(args, "set", None) or [])
    merged.update({key: value for key, value in overrides.items() if value is not None})
    scenario = load_scenario(path, merged)
    if task is not None and scenario.task != task:
        raise ForceRFTError(f"scenario {path} is for task {scenario.task}, not {task}")
    return scenario


def _preflight(scenario, devices: bool = True) -> None:
    """Load and check the prior, the actor and the operator's device before anything is
    written, so that a bad checkpoint or an absent device is one line and no output."""
    from forcerft_drake.scenario import PRIOR_CONTROLLERS

    if devices:
        from forcerft_drake.episode import check_station_devices

        check_station_devices(scenario)
    if scenario.controller == "teleop" and devices:
        from forcerft_drake.episode import check_operator_device

        check_operator_device(scenario.operator)
    if scenario.controller not in PRIOR_CONTROLLERS:
        return
    from forcerft_drake.episode import (
        check_operator_device,
        load_checked_prior,
        load_scenario_actor,
    )
    from forcerft_drake.scenario import scenario_task

    load_checked_prior(scenario_task(scenario), scenario.controller, scenario.station,
                       scenario.prior.checkpoint, scenario.prior.server)
    load_scenario_actor(scenario)
    if devices:
        check_operator_device(scenario.operator)


def _add_scenario_arguments(parser, task: bool = False) -> None:
    if task:
        parser.add_argument("scenario", nargs="?", help="scenario YAML file (see diagrams/); "
                            "default: --task's shipped scenario")
        parser.add_argument("--task", help="shorthand for the task's shipped scenario "
                            "(plug_insertion, ring_on_peg or wiping)")
    else:
        parser.add_argument("scenario", help="scenario YAML file (see diagrams/)")
    parser.add_argument("--set", action="append", metavar="KEY=VALUE",
                        help="override one scenario key, e.g. --set "
                        "station.impedance.max_force=40 (repeatable)")


def cmd_run(args) -> int:
    from forcerft_drake.episode import run_episode
    from forcerft_drake.outputs import fresh_directory, write_atomic
    from forcerft_drake.render import render_graphviz
    from forcerft_drake.scenario import PRIOR_CONTROLLERS

    scenario = _scenario(args, {"seed": args.seed, "controller": args.controller,
                                "operator.kind": args.operator,
                                "actor.checkpoint": args.actor,
                                "prior.checkpoint": args.prior})
    _preflight(scenario)
    seed = scenario.seed
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = Path(args.out) if args.out else Path("runs") / f"{scenario.name}_seed{seed}_{stamp}"
    out = fresh_directory(out)
    meshcat = None
    if not args.no_replay:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
    print(f"running {scenario.name} ({scenario.task}, {scenario.controller} controller, seed "
          f"{seed})", file=sys.stderr)
    from tqdm import tqdm

    from forcerft_drake.scenario import scenario_task

    task = scenario_task(scenario)
    with tqdm(total=task.time_limit, unit="sim s", disable=args.quiet,
              bar_format="{l_bar}{bar}| {n:.1f}/{total:.0f} sim s [{elapsed}]") as bar:
        def progress(t):
            bar.update(t - bar.n)

        record = (out / "episode.mcap" if scenario.controller in PRIOR_CONTROLLERS
                  and not args.no_record else None)
        result, bundle = run_episode(scenario, seed, task=task, meshcat=meshcat,
                                     progress=progress, record_path=record)
    summary = result.to_dict()
    summary["scenario"] = scenario.name
    summary["scenario_settings"] = scenario.to_dict()
    summary["instruction"] = task.instruction
    write_atomic(out / "summary.json", json.dumps(summary, indent=2))
    if meshcat is not None:
        write_atomic(out / "replay.html", meshcat.StaticHtml())
    write_atomic(out / "diagram.svg", render_graphviz(bundle.diagram.GetGraphvizString(2),
                                                      "svg"))
    verdict = "success" if result.success else (
        f"protective stop ({result.stop_cause})" if result.protective_stop else
        "object lost outside its goal (reset needed)" if result.reset_needed else "timeout")
    print(f"{verdict} after {result.duration:.1f} s (real-time factor "
          f"{result.real_time_factor:.2f}); wrote {out}")
    return 0


def cmd_draw(args) -> int:
    from forcerft_drake.episode import build_episode
    from forcerft_drake.outputs import fresh_file, write_atomic
    from forcerft_drake.render import render_graphviz

    scenario = _scenario(args, {"controller": args.controller,
                                "operator.kind": args.operator,
                                "prior.checkpoint": args.prior})
    _preflight(scenario, devices=False)
    out = Path(args.out) if args.out else Path("runs") / f"{scenario.name}_diagram.svg"
    fmt = out.suffix.lstrip(".").lower()
    if fmt not in ("svg", "png"):
        raise ForceRFTError(f"unsupported diagram format {out.suffix!r} (use .svg or .png)")
    out = fresh_file(out)
    # A drawing needs the operator's system, not its device: a still one stands in.
    bundle = build_episode(scenario, scenario.seed, devices=False)
    write_atomic(out, render_graphviz(bundle.diagram.GetGraphvizString(args.depth), fmt))
    print(f"wrote {out}")
    return 0


def cmd_evaluate(args) -> int:
    from forcerft_drake.evaluation import evaluate, progress_path
    from forcerft_drake.outputs import fresh_file, write_atomic

    scenario = _scenario(args, {"controller": args.controller,
                                "actor.checkpoint": args.actor,
                                "prior.checkpoint": args.prior,
                                "evaluation.episodes": args.episodes,
                                "evaluation.first_seed": args.first_seed,
                                "evaluation.jobs": args.jobs})
    _preflight(scenario)
    out = fresh_file(Path(args.out))
    progress = progress_path(out)
    if args.resume and not progress.is_file():
        raise ForceRFTError(f"--resume: no interrupted evaluation for {out} ({progress})")
    if not args.resume and progress.exists():
        raise ForceRFTError(f"an interrupted evaluation for {out} is in {progress}: --resume "
                            "continues it (or remove it)")
    records = None
    if args.records is not None:
        from forcerft_drake.outputs import fresh_directory
        from forcerft_drake.scenario import PRIOR_CONTROLLERS

        if scenario.controller not in PRIOR_CONTROLLERS:
            raise ForceRFTError("--records: episode records need a prior controller")
        records = (Path(args.records) if args.resume and Path(args.records).is_dir()
                   else fresh_directory(Path(args.records)))
    try:
        report = evaluate(scenario, quiet=args.quiet, records=records, progress=progress,
                          resume=args.resume)
    except KeyboardInterrupt:
        print(f"forcerft: interrupted; the episodes finished are in {progress}, and the same "
              "command with --resume continues", file=sys.stderr)
        return 130
    write_atomic(out, json.dumps(report, indent=2))
    progress.unlink()
    print(f"{scenario.task} / {report['controller']}: {report['successes']}/"
          f"{report['episodes']} successes; wrote {out}")
    return 0


def cmd_collect_demos(args) -> int:
    from tqdm import tqdm

    from forcerft_drake.demos import DEMO_SUMMARY, collect_demos

    # An unknown task fails before anything is created; --operator makes the human the
    # demonstrator, through the teleop controller.
    scenario = _scenario(args, {"operator.kind": args.operator,
                                "controller": "teleop" if args.operator else None})
    bars = []  # opened after the first episode, so that bad input stays one line

    def progress(summary, result):
        if not bars:
            bars.append(tqdm(total=summary.episodes_wanted, unit="demo", disable=args.quiet))
        bars[0].set_postfix(attempts=summary.attempts, failed=len(summary.seeds_failed))
        bars[0].update(len(summary.seeds_kept) - bars[0].n)

    try:
        summary = collect_demos(scenario, args.episodes, Path(args.out), args.first_seed,
                                args.max_attempts, progress, args.fixture_error,
                                resume=args.resume, jobs=args.jobs)
    except KeyboardInterrupt:
        for bar in bars:
            bar.close()
        progress_file = Path(args.out) / DEMO_SUMMARY
        if not progress_file.is_file():
            print("forcerft: interrupted; nothing was written", file=sys.stderr)
            return 130
        kept = json.loads(progress_file.read_text())["seeds_kept"]
        print(f"forcerft: interrupted: {len(kept)} demonstrations kept in {args.out}; "
              "the same command with --resume continues", file=sys.stderr)
        return 130
    finally:
        for bar in bars:
            bar.close()
    if summary.already_complete:
        print(f"{args.out}: already complete ({len(summary.seeds_kept)} demonstrations, "
              f"{summary.episodes_wanted} wanted); nothing to do")
        return 0
    print(f"{summary.task}: {len(summary.seeds_kept)} demonstrations "
          f"({summary.demonstrator}) from {summary.attempts} "
          f"attempts ({summary.frames} frames, {summary.wall_time:.0f} s); wrote {args.out}")
    return 0


def cmd_collect_corrections(args) -> int:
    from tqdm import tqdm

    from forcerft_drake.corrections import CORRECTIONS_SUMMARY, collect_corrections

    scenario = _scenario(args, {"controller": args.controller,
                                "prior.checkpoint": args.prior})
    bars = []

    def progress(summary, result):
        if not bars:
            bars.append(tqdm(total=summary.runs_wanted, initial=summary.runs - 1, unit="run",
                             disable=args.quiet))
        bars[0].set_postfix(segments=summary.episodes - summary.demo_episodes,
                            frames=summary.frames)
        bars[0].update(summary.runs - bars[0].n)

    try:
        summary = collect_corrections(scenario, Path(args.demos) if args.demos else None,
                                      Path(args.out), args.runs, args.first_seed,
                                      resume=args.resume, progress=progress)
    except KeyboardInterrupt:
        for bar in bars:
            bar.close()
        done = (Path(args.out) / CORRECTIONS_SUMMARY).is_file()
        print("forcerft: interrupted; " + ("the same command with --resume continues"
                                           if done else "nothing was written"),
              file=sys.stderr)
        return 130
    finally:
        for bar in bars:
            bar.close()
    print(f"{summary.task}: {summary.episodes - summary.demo_episodes} correction segments "
          f"({summary.frames} frames) from {summary.runs} runs of the prior, after "
          f"{summary.demo_episodes} demonstrations ({summary.wall_time:.0f} s); wrote "
          f"{args.out}")
    return 0


def cmd_train_prior(args) -> int:
    from forcerft_drake.prior.sft import SFTConfig, train_prior

    init_from = None
    if args.init_from is not None:
        from forcerft_drake.prior.init_from import source_name

        init_from = source_name(args.init_from)
    config = SFTConfig(use_force=not args.no_force, steps=args.steps, seed=args.seed,
                       init_from=init_from, backbone=args.backbone,
                       freeze_vision_encoder=args.freeze_vision, gate_lr=args.gate_lr,
                       recovery_weight=args.recovery_weight,
                       recovery_seconds=args.recovery_seconds,
                       final_weight=args.final_weight, final_seconds=args.final_seconds,
                       approach_weight=args.approach_weight,
                       correction_weight=args.correction_weight)
    if args.steps < 1:
        raise ForceRFTError("--steps must be at least 1")
    if args.recovery_weight <= 0 or args.recovery_seconds <= 0:
        raise ForceRFTError("--recovery-weight and --recovery-seconds must be > 0")
    if args.final_weight <= 0 or args.final_seconds <= 0:
        raise ForceRFTError("--final-weight and --final-seconds must be > 0")
    if args.approach_weight <= 0:
        raise ForceRFTError("--approach-weight must be > 0")
    if args.correction_weight <= 0:
        raise ForceRFTError("--correction-weight must be > 0")
    summary = train_prior(Path(args.dataset), Path(args.out), config, resume=args.resume,
                          progress=not args.quiet,
                          log=lambda message: print(message, file=sys.stderr))
    kind = "force prior" if config.use_force else "SmolVLA-SFT prior"
    print(f"trained the {kind} on {summary['frames']} frames: final loss "
          f"{summary['final_loss_mean_last_500']:.4f}, median update "
          f"{1000 * summary['update_time_median_s']:.0f} ms; wrote {args.out}")
    return 0


def cmd_check_dataset(args) -> int:
    from forcerft_drake.prior.dataset_check import check_dataset

    problems, summary = check_dataset(Path(args.dataset))
    for problem in problems:
        print(f"forcerft: error: {args.dataset}: {problem}", file=sys.stderr)
    if problems:
        return 2
    cameras = ", ".join(f"{name} {h}x{w}" for name, (h, w) in summary["cameras"].items())
    print(f"{args.dataset}: ok for the force prior: {summary['episodes']} episode(s), "
          f"{summary['frames']} frames at {summary['fps']} fps, cameras {cameras}, "
          f"task {summary['tasks'][0]!r}")
    return 0


def cmd_online(args) -> int:
    import dataclasses

    from tqdm import tqdm

    from forcerft_drake.controller import resolve_prior
    from forcerft_drake.online import OnlineConfig, OnlineRun, simulated_runner
    from forcerft_drake.prior.demo_data import PriorStats

    scenario = _scenario(args, {"online.variant": args.variant,
                                "online.budget_minutes": args.budget_minutes,
                                "online.seed": args.seed,
                                "prior.checkpoint": args.prior}, operator_default=True)
    if scenario.controller != "force_prior":
        raise ForceRFTError(f"controller: online learning refines the force_prior, not "
                            f"{scenario.controller}")
    if scenario.operator.kind == "none":
        raise ForceRFTError("operator.kind: online learning needs an operator (scripted, "
                            "spacemouse or keyboard)")
    if scenario.actor.checkpoint is not None:
        raise ForceRFTError("actor.checkpoint: an online run starts its own actor (use "
                            "--resume to continue a run)")
    _preflight(scenario)
    checkpoint = resolve_prior(scenario.task, "force_prior", scenario.prior.checkpoint)
    config = OnlineConfig(task=scenario.task, **dataclasses.asdict(scenario.online))
    out = Path(args.out)
    run = OnlineRun(config, out, PriorStats.load(checkpoint), simulated_runner(scenario),
                    resume=args.resume, limits=scenario.limits)
    total = config.budget_minutes * 60
    with tqdm(total=total, initial=total - run.budget_left(), unit="sim s",
              disable=args.quiet,
              bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} sim s [{elapsed}]") as bar:
        def progress(metrics):
            bar.update(min(total, total - run.budget_left()) - bar.n)
            bar.set_postfix(ep=metrics["episode"], ok=metrics["success"],
                            n_td=metrics["n_td"], cycles=metrics["cycles"])

        counters = run.run(progress)
    print(f"{scenario.task} / {config.variant}: {counters['episodes']} episodes, "
          f"{counters['takeovers']} takeovers, {run.learner.schedule.cycles_done} joint "
          f"cycles; wrote {out}")
    return 0


def _failed_units(out: Path) -> dict[str, str]:
    from forcerft_drake import reproduce

    return {p.name.removesuffix(".failed.json"): json.loads(p.read_text())["error"]
            for p in sorted((out / reproduce.UNITS).glob("*.failed.json"))}


def _units_code(out: Path) -> list[str] | None:
    from forcerft_drake import reproduce

    path = out / reproduce.CODE_FILE
    return json.loads(path.read_text())["versions"] if path.is_file() else None


def cmd_export_actor(args) -> int:
    from forcerft_drake.rl.checkpoints import export_actor

    print(f"export-actor: {export_actor(args.source, args.out)}")
    return 0


def cmd_reproduce(args) -> int:
    from tqdm import tqdm

    from forcerft_drake import reproduce
    from forcerft_drake.report import code_version, write_report

    out = Path(args.out)
    if args.report_only:
        # The settings are the directory's own, so nothing on the command line can make
        # the report disagree with the units it renders.
        saved = out / reproduce.PLAN_FILE
        if not saved.is_file():
            raise ForceRFTError(f"--report-only: {out} holds no reproduction (no {saved.name})")
        config = reproduce.ReproduceConfig(**json.loads(saved.read_text()))
        done = reproduce.load_done(out)
        report = write_report(out, config, done, _failed_units(out),
                              units_code=_units_code(out))
        print(f"reproduce: rendered {report} from {len(done)} unit files; ran nothing")
        return 0
    if args.archive:
        kept = reproduce.archive(out, Path(args.archive))
        unfinished = (f"; unfinished online runs left out (started again by a call on the "
                      f"archive): {', '.join(kept['unfinished'])}" if kept["unfinished"] else "")
        unfinished += "".join(
            f"; {run} kept unfinished at episode {c['episodes']} "
            f"({c['sim_seconds'] / 60:.1f} simulated min), continued by a call on the archive"
            for run, c in kept["continued"].items())
        print(f"reproduce: archived {kept['units']} unit files, {len(kept['online_runs'])} "
              f"finished online runs and {kept['actors']} new actors to {args.archive}"
              f"{unfinished}")
        return 0
    unknown = sorted(set(args.tasks) - set(reproduce.TASKS))
    if unknown:
        raise ForceRFTError(f"--tasks: unknown task(s) {', '.join(unknown)} (choose from "
                            f"{', '.join(reproduce.TASKS)})")
    if args.trials < 1 or args.budget_minutes <= 0 or args.jobs < 1:
        raise ForceRFTError("--trials and --jobs must be at least 1, --budget-minutes positive")
    config = reproduce.ReproduceConfig(
        tasks=list(dict.fromkeys(args.tasks)), trials=args.trials,
        budget_minutes=args.budget_minutes, first_seed=args.first_seed,
        curve=not args.no_curve, ablations=not args.no_ablations,
        scenarios=str(Path(args.scenarios).resolve()) if args.scenarios else "")
    for task in config.tasks:
        for name in (f"{task}.yaml", f"{task}_operator.yaml"):
            if not (config.scenario_dir() / name).is_file():
                raise ForceRFTError(f"--scenarios: {config.scenario_dir() / name} not found")
    if args.dry_run:
        done = reproduce.load_done(out) if (out / reproduce.PLAN_FILE).is_file() else {}
        plan = reproduce.estimate(config, done)
        print(json.dumps({**plan, "wall_hours_here": round(reproduce.wall_time(
            plan, args.jobs) / 3600, 2), "workers_here": args.jobs,
            "wall_hours_on_32_cpus": round(reproduce.wall_time(plan, 32) / 3600, 2)},
            indent=2))
        return 0
    reproduce.start(out, config)
    reproduce.note_code_version(out, code_version())
    executor = reproduce.make_executor(args.jobs, args.ray)
    try:
        with tqdm(unit="unit", disable=args.quiet) as bar:
            def progress(done, total):
                bar.total = total
                bar.update(done - bar.n)

            counts = reproduce.execute(out, config, executor, progress=progress,
                                       log=lambda m: print(m, file=sys.stderr))
    finally:
        executor.shutdown()
    report = write_report(out, config, reproduce.load_done(out), _failed_units(out),
                          units_code=_units_code(out))
    print(f"reproduce: {counts['done']} units done, {counts['failed']} failed, "
          f"{counts['blocked']} blocked; wrote {report}")
    return 1 if counts["failed"] else 0


def cmd_render_corpus(args) -> int:
    from forcerft_drake.prior.corpus import render_corpus

    if args.samples_per_task < 1:
        raise ForceRFTError("--samples-per-task must be at least 1")
    out = render_corpus(Path(args.out), args.samples_per_task, progress=not args.quiet)
    print(f"corpus: {out}")
    return 0


def cmd_pretrain_backbone(args) -> int:
    from forcerft_drake.prior.pretrain import PretrainConfig, pretrain_backbone

    if args.updates < 1:
        raise ForceRFTError("--updates must be at least 1")
    if not (Path(args.corpus) / "corpus.json").is_file():
        raise ForceRFTError(f"{args.corpus}: not a corpus (no corpus.json; make one with "
                            "forcerft render-corpus)")
    if not 0.0 <= args.near_fraction <= 1.0:
        raise ForceRFTError("--near-fraction must be between 0 and 1")
    if args.yaw_weight < 0:
        raise ForceRFTError("--yaw-weight must be at least 0")
    if args.peak_lr <= 0 or args.warmup < 0:
        raise ForceRFTError("--peak-lr must be positive and --warmup at least 0")
    config = PretrainConfig(updates=args.updates, batch_size=args.batch_size, seed=args.seed,
                            peak_lr=args.peak_lr, warmup=args.warmup,
                            near_fraction=args.near_fraction, yaw_weight=args.yaw_weight)
    init_from = None if args.init_from is None else Path(args.init_from)
    summary = pretrain_backbone(Path(args.corpus), Path(args.out), config, resume=args.resume,
                                progress=not args.quiet, init_from=init_from,
                                log=lambda message: print(message, file=sys.stderr))
    near = summary["held_out"].get("fixture_lateral_mm_near", {})
    print(json.dumps({"backbone": args.out, "held_out_fixture_lateral_mm_near": near,
                      "wall_time_s": round(summary["wall_time_s"], 1)}, indent=2))
    return 0


def cmd_probe_ft(args) -> int:
    """A HEX-E's first samples (issue 12): the first check of a newly wired cell."""
    from forcerft_drake.hardware.hexe import probe

    if args.samples < 1:
        raise ForceRFTError("--samples must be at least 1")
    if not 1 <= args.speed <= 255:
        raise ForceRFTError("--speed must be 1..255 ms between samples")
    for sample in probe(args.host, args.port, args.samples, args.timeout, args.speed):
        data = sample.to_dict()
        if args.json:
            print(json.dumps(data), flush=True)
        else:
            print(f"seq {data['sequence']:>8}  status {data['status']}  "
                  + "  ".join(f"{key} {data[key]:+9.4f}" for key in
                              ("fx", "fy", "fz", "tx", "ty", "tz")), flush=True)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="forcerft", description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    operators = ["none", "scripted", "spacemouse", "keyboard"]
    run = sub.add_parser("run", help="run one episode of a scenario",
                         description="Run one simulated episode and write summary.json, a "
                         "self-contained Meshcat replay.html and the diagram's diagram.svg.")
    _add_scenario_arguments(run)
    run.add_argument("--seed", type=int, help="initial-state seed (key seed)")
    run.add_argument("--out", help="output directory, must be new or empty "
                     "(default: runs/<scenario>_seed<N>_<time>)")
    run.add_argument("--controller", choices=CONTROLLER_CHOICES, help="key controller")
    run.add_argument("--prior", help="prior checkpoint directory (key prior.checkpoint)")
    run.add_argument("--actor", help="online checkpoint (or run directory): run ForceRFT, "
                     "the force prior with this residual actor (key actor.checkpoint)")
    run.add_argument("--operator", choices=operators,
                     help="who may take over behind a HumanArbiter (key operator.kind; "
                     "prior controllers), or who drives the teleop controller")
    run.add_argument("--no-replay", action="store_true", help="skip the Meshcat replay")
    run.add_argument("--no-record", action="store_true",
                     help="skip the MCAP episode record (written for prior controllers)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(func=cmd_run)

    draw = sub.add_parser("draw", help="render a scenario's diagram graph",
                          description="Render the episode diagram of a scenario with pydot.")
    _add_scenario_arguments(draw)
    draw.add_argument("--out", help="output .svg or .png, must not exist "
                      "(default: runs/<scenario>_diagram.svg)")
    draw.add_argument("--controller", choices=CONTROLLER_CHOICES, help="key controller")
    draw.add_argument("--prior", help="prior checkpoint directory (key prior.checkpoint)")
    draw.add_argument("--operator", choices=operators, help="key operator.kind")
    draw.add_argument("--depth", type=int, default=1,
                      help="subdiagram depth to expand (default 1)")
    draw.set_defaults(func=cmd_draw)

    ev = sub.add_parser("evaluate", help="success count over seeded episodes",
                        description="Run the scenario's evaluation.episodes seeded episodes "
                        "(seeds evaluation.first_seed, +1, ...) and write per-episode results "
                        "as JSON.")
    _add_scenario_arguments(ev)
    ev.add_argument("--controller", choices=CONTROLLER_CHOICES, help="key controller")
    ev.add_argument("--prior", help="prior checkpoint directory (key prior.checkpoint)")
    ev.add_argument("--episodes", type=int, help="key evaluation.episodes (default 30)")
    ev.add_argument("--actor", help="online checkpoint (or run directory): evaluate ForceRFT, "
                    "the force prior with this residual actor (key actor.checkpoint)")
    ev.add_argument("--first-seed", type=int, help="key evaluation.first_seed (default 1000)")
    ev.add_argument("--jobs", type=int, help="parallel worker processes (key "
                    "evaluation.jobs, default 1)")
    ev.add_argument("--out", required=True, help="output JSON file, must not exist")
    ev.add_argument("--records", metavar="DIR", help="write each episode's MCAP record "
                    "into DIR (new or empty; prior controllers)")
    ev.add_argument("--resume", action="store_true", help="continue an interrupted "
                    "evaluation (its finished episodes are in OUT.part)")
    ev.add_argument("--quiet", action="store_true", help="no progress bar")
    ev.set_defaults(func=cmd_evaluate)

    demos = sub.add_parser(
        "collect-demos", help="record demonstrations (LeRobotDataset v3)",
        description="Run the scenario task's scripted expert on its station on seeds "
        "first-seed, first-seed+1, ... and keep the successful episodes as a LeRobotDataset v3 "
        "(30 Hz, two RGB videos through pyav, observation.state, observation.wrench, action). "
        "With --operator (or controller: teleop), and always on a hardware station, a human "
        "drives the TCP with the device instead and annotates each episode: y / button 2 "
        "keeps it, n / button 3 discards it (docs/hardware.md). Every kept episode is saved "
        "at once, and forcerft_demos.json records the progress: an interrupted collection "
        "keeps its episodes, and --resume continues it.")
    _add_scenario_arguments(demos, task=True)
    demos.add_argument("--episodes", type=int,
                       help="successful episodes to keep (default 50; with --resume the "
                       "recorded number)")
    demos.add_argument("--out", required=True,
                       help="dataset directory, must be new or empty (or --resume)")
    demos.add_argument("--first-seed", type=int,
                       help="first initial-state seed (default 0; evaluation uses 1000+)")
    demos.add_argument("--max-attempts", type=int,
                       help="give up after this many episodes in all (default 3x --episodes)")
    demos.add_argument("--resume", action="store_true",
                       help="continue an interrupted collection from its next seed (same "
                       "task, station, demonstrator and fixture error)")
    demos.add_argument("--operator", choices=["spacemouse", "keyboard"],
                       help="a human demonstrates with this device (keys controller: "
                       "teleop, operator.kind)")
    demos.add_argument("--fixture-error", type=float, metavar="M",
                       help="the insertion expert's fixture perception error, m per axis "
                       "(1 sigma; default the task's 0.0025)")
    demos.add_argument("--jobs", type=int, default=1,
                       help="the scripted expert's episodes in this many worker processes, "
                       "kept in seed order: the same dataset as one process (default 1)")
    demos.add_argument("--quiet", action="store_true", help="no progress bar")
    demos.set_defaults(func=cmd_collect_demos)

    corr = sub.add_parser(
        "collect-corrections", help="the scripted operator's corrections of a prior as "
        "demonstrations",
        description="Run the scenario's prior (force_prior or smolvla_sft) with the task's "
        "scripted corrective operator behind the HumanArbiter on seeds first-seed, "
        "first-seed+1, ..., and write a dataset that holds the expert's demonstrations "
        "(--demos, copied) followed by each takeover as one more episode: human-gated DAgger "
        "for `forcerft train-prior` (docs/prior.md). Only the operator's commands become "
        "labels. Progress in forcerft_corrections.json; --resume continues.")
    _add_scenario_arguments(corr, task=True)
    corr.add_argument("--controller", choices=["force_prior", "smolvla_sft"],
                      help="the prior corrected (key controller)")
    corr.add_argument("--prior", help="prior checkpoint directory (key prior.checkpoint)")
    corr.add_argument("--demos", help="the expert's demonstrations (collect-demos) to start "
                      "from; not needed with --resume")
    corr.add_argument("--out", required=True, help="dataset directory, must be new or empty "
                      "(or --resume)")
    corr.add_argument("--runs", type=int, help="episodes of the prior (default 30)")
    corr.add_argument("--first-seed", type=int, help="first initial-state seed (default 100)")
    corr.add_argument("--resume", action="store_true",
                      help="continue an interrupted collection from its next seed")
    corr.add_argument("--quiet", action="store_true", help="no progress bar")
    corr.set_defaults(func=cmd_collect_corrections)

    train = sub.add_parser(
        "train-prior", help="supervised fine-tuning of a prior (R7)",
        description="Flow-matching SFT on 50-step demonstration chunks relative to the request "
        "state: 10,000 updates, batch 4, AdamW 1e-4 with 500 warm-up updates and cosine decay "
        "to 2.5e-6. Checkpoints every 500 updates (atomic); --resume continues.")
    train.add_argument("--dataset", required=True, help="demonstration dataset directory")
    train.add_argument("--out", required=True, help="checkpoint directory, must be new "
                       "(or an interrupted run with --resume)")
    train.add_argument("--no-force", action="store_true",
                       help="the SmolVLA-SFT baseline: plain SmolVLA without wrench input")
    train.add_argument("--steps", type=int, default=10_000, help="updates (default 10000)")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--resume", action="store_true", help="continue an interrupted run")
    train.add_argument("--init-from", metavar="PATH_OR_HUB_ID",
                       help="start from a plain SmolVLA checkpoint (a directory, or a hub id such "
                       "as lerobot/smolvla_base): its SmolVLA weights load, the force modules "
                       "start fresh with the gate closed; --resume needs the run's same value")
    train.add_argument("--backbone", default="models/smolvlm2_tiny",
                       help="the backbone a fresh prior starts from: a directory (e.g. one "
                       "made by pretrain-backbone) or a hub id (default: models/smolvlm2_tiny)")
    train.add_argument("--freeze-vision", action="store_true",
                       help="keep the backbone's vision encoder frozen (lerobot's default for "
                       "a pretrained VLM)")
    train.add_argument("--gate-lr", type=float, metavar="LR",
                       help="peak learning rate of the force gate alpha (default: R7's 1e-4 "
                       "like every parameter)")
    train.add_argument("--recovery-weight", type=float, default=1.0, metavar="K",
                       help="draw the chunks that start within --recovery-seconds after a "
                       "demonstrator's injected noise (imitable 0) K times as often (default "
                       "1: R7's uniform draw)")
    train.add_argument("--recovery-seconds", type=float, default=2.0, metavar="T",
                       help="how long after the noise a chunk start counts as recovery "
                       "(default 2)")
    train.add_argument("--final-weight", type=float, default=1.0, metavar="K",
                       help="draw the chunks that start within --final-seconds before their "
                       "demonstration's last contact (f_z > 2 N: how it finishes, e.g. wiping's "
                       "final lift) K times as often (default 1: R7's uniform draw)")
    train.add_argument("--final-seconds", type=float, default=1.0, metavar="T",
                       help="how long before the last contact a chunk start counts as "
                       "finishing (default 1)")
    train.add_argument("--approach-weight", type=float, default=1.0, metavar="K",
                       help="draw the chunks that start at or before their demonstration's "
                       "first contact (f_z > 2 N: the approach to where it touches) K times "
                       "as often (default 1: R7's uniform draw)")
    train.add_argument("--correction-weight", type=float, default=1.0, metavar="K",
                       help="draw the chunks that start in a collect-corrections dataset's "
                       "takeover episodes (the operator correcting the prior) K times as "
                       "often (default 1: R7's uniform draw)")
    train.add_argument("--quiet", action="store_true", help="no progress bar")
    train.set_defaults(func=cmd_train_prior)

    check = sub.add_parser(
        "check-dataset", help="check a LeRobotDataset against what the force prior needs",
        description="Check a LeRobotDataset v3 (one of collect-demos, or a recording of your "
        "own) for the features the force prior trains on (docs/prior.md, 'Datasets for the "
        "prior'): both cameras, observation.state, observation.wrench, action, 30 fps, an "
        "instruction, finite values in plausible units. One line per problem and exit code "
        "2; nothing is written.")
    check.add_argument("dataset", help="dataset directory (with meta/info.json)")
    check.set_defaults(func=cmd_check_dataset)

    online = sub.add_parser(
        "online", help="online residual RL with an operator in the loop (R18-R27)",
        description="Run episodes of the force prior + residual actor with the scenario's "
        "operator in the loop (--task T: the task's scripted operator, "
        "diagrams/T_operator.yaml); learn between episodes from their MCAP records (replay "
        "rules R20-R22, twin critics, the R27 schedule); checkpoints every 500 joint cycles "
        "and at the end. The budget counts simulated time of data collection (R30).")
    _add_scenario_arguments(online, task=True)
    online.add_argument("--variant", choices=["forcerft", "residual-imitation", "no-dw",
                                              "no-wrist"], help="key online.variant")
    online.add_argument("--budget-minutes", type=float, help="key online.budget_minutes "
                        "(default 30)")
    online.add_argument("--out", required=True, help="run directory (new, or --resume)")
    online.add_argument("--prior", help="force-prior checkpoint (key prior.checkpoint; "
                        "default: the shipped one)")
    online.add_argument("--seed", type=int, help="key online.seed")
    online.add_argument("--resume", action="store_true")
    online.add_argument("--quiet", action="store_true")
    online.set_defaults(func=cmd_online)

    export = sub.add_parser(
        "export-actor", help="the residual actor of an online checkpoint, alone",
        description="Write the residual actor of an online checkpoint (or of a run "
        "directory's latest) to a new directory, without the critics and optimizers: about "
        "0.3 MB, loaded by --actor and the key actor.checkpoint as the checkpoint is.")
    export.add_argument("source", help="online checkpoint or run directory")
    export.add_argument("--out", required=True, help="new directory (never overwritten)")
    export.set_defaults(func=cmd_export_actor)

    rep = sub.add_parser(
        "reproduce", help="the paper's protocol (R28-R31): Table I, Table II, curves",
        description="Run the evaluation protocol as one resumable pipeline: for every task "
        "SmolVLA-SFT and the force prior over --trials seeds, online runs of residual "
        "imitation and ForceRFT (--budget-minutes each) and trials of their final actors; "
        "on plug insertion the ablations without dw and without wrist feedback; ForceRFT at "
        "every 500-cycle checkpoint. Every unit is one result file in DIR/units; a second "
        "call continues. Writes DIR/report.md and DIR/figures/.")
    rep.add_argument("--out", required=True, help="reproduction directory (new, or one to "
                     "continue)")
    rep.add_argument("--tasks", nargs="+", default=["plug_insertion", "ring_on_peg", "wiping"])
    rep.add_argument("--trials", type=int, default=30)
    rep.add_argument("--budget-minutes", type=float, default=30.0)
    rep.add_argument("--first-seed", type=int, default=1000)
    rep.add_argument("--no-curve", action="store_true", help="skip the checkpoint curve")
    rep.add_argument("--no-ablations", action="store_true", help="skip Table II")
    rep.add_argument("--scenarios", help="folder of <task>.yaml and <task>_operator.yaml "
                     "(default diagrams/)")
    rep.add_argument("--jobs", type=int, default=1, help="local worker processes (default 1)")
    rep.add_argument("--ray", metavar="ADDRESS", help="run units as Ray tasks: local (a "
                     "local Ray with --jobs CPUs), auto, or a cluster address")
    rep.add_argument("--dry-run", action="store_true", help="print the plan, what is done "
                     "and the estimated wall time; run nothing")
    rep.add_argument("--report-only", action="store_true", help="re-render DIR/report.md "
                     "and its figures from DIR's unit files and records with DIR's own "
                     "settings (plan.json); run nothing")
    rep.add_argument("--archive", metavar="DEST", help="copy DIR to DEST without its trials' "
                     "MCAP records and learner checkpoints (units, report, metrics, the actors "
                     "its trials evaluate; an unfinished online run as far as its newest "
                     "checkpoint), to keep it or continue it elsewhere; run nothing")
    rep.add_argument("--quiet", action="store_true")
    rep.set_defaults(func=cmd_reproduce)

    corpus = sub.add_parser(
        "render-corpus", help="render randomized scenes of every task for pretraining",
        description="Both cameras (128 px) over randomized scenes of all three tasks: fixture "
        "poses, TCP poses over the initial-state distributions and near the fixtures, grasp "
        "offsets, ink patterns, light variation, with their geometric labels. Seeds from "
        "200000, disjoint from demonstrations (0+) and evaluations (1000+). Shards are "
        "written atomically; a second call resumes.")
    corpus.add_argument("--out", required=True, help="corpus directory (new or unfinished)")
    corpus.add_argument("--samples-per-task", type=int, default=10_000)
    corpus.add_argument("--quiet", action="store_true", help="no progress bar")
    corpus.set_defaults(func=cmd_render_corpus)

    pretrain = sub.add_parser(
        "pretrain-backbone", help="pretrain the prior's backbone on a rendered corpus",
        description="Regress the scene's geometry (fixture relative to the TCP, in-hand "
        "offset, gripper opening, ink) from both cameras through the prefix features P_i "
        "of SmolVLA's own prefix path; no demonstration actions. Writes a SmolVLM checkpoint "
        "directory with pretrain.json (held-out errors). Checkpoints are atomic; --resume "
        "continues.")
    pretrain.add_argument("--corpus", required=True, help="directory from render-corpus")
    pretrain.add_argument("--out", required=True, help="backbone directory, must be new "
                          "(or an interrupted run with --resume)")
    pretrain.add_argument("--updates", type=int, default=PRETRAIN_DEFAULTS["updates"])
    pretrain.add_argument("--batch-size", type=int, default=32)
    pretrain.add_argument("--seed", type=int, default=0)
    pretrain.add_argument("--peak-lr", type=float, default=PRETRAIN_DEFAULTS["peak_lr"],
                          help="AdamW's peak learning rate (cosine decay after warm-up)")
    pretrain.add_argument("--warmup", type=int, default=PRETRAIN_DEFAULTS["warmup"],
                          help="linear warm-up updates")
    pretrain.add_argument("--near-fraction", type=float, default=PRETRAIN_DEFAULTS["near_fraction"],
                          help="share of each batch drawn from scenes near a fixture "
                          "(default: uniform over the corpus)")
    pretrain.add_argument("--yaw-weight", type=float, default=0.0,
                          help="weight of the dense yaw loss: the fixture's token in the "
                          "wrist image regresses its relative yaw (default 0: off)")
    pretrain.add_argument("--init-from", metavar="BACKBONE", help="continue training this "
                          "pretrained backbone's weights (its geometry) with a fresh readout")
    pretrain.add_argument("--resume", action="store_true", help="continue an interrupted run")
    pretrain.add_argument("--quiet", action="store_true", help="no progress bar")
    pretrain.set_defaults(func=cmd_pretrain_backbone)

    probe_ft = sub.add_parser(
        "probe-ft", help="read a HEX-E force/torque sensor's first samples",
        description="Connect to an OnRobot HEX-E (Ethernet DAQ UDP protocol), start "
        "streaming and print N samples in N and N m with their sequence and status. No "
        "answer is one line and exit code 2. The first check when wiring a cell "
        "(docs/hardware.md).")
    probe_ft.add_argument("--host", required=True, help="the sensor's (Compute Box's) "
                          "address")
    probe_ft.add_argument("--port", type=int, default=49152, help="UDP port (default 49152)")
    probe_ft.add_argument("--samples", type=int, default=10, help="samples to print")
    probe_ft.add_argument("--speed", type=int, default=1,
                          help="ms between samples (the sensor streams at 1000/SPEED Hz)")
    probe_ft.add_argument("--timeout", type=float, default=1.0,
                          help="seconds to wait for an answer (default 1)")
    probe_ft.add_argument("--json", action="store_true",
                          help="one JSON object per line: fx fy fz tx ty tz, sequence, "
                          "sample, status")
    probe_ft.set_defaults(func=cmd_probe_ft)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command in ("run", "evaluate", "train-prior", "online", "reproduce", "render-corpus",
                        "pretrain-backbone"):
        import torch

        torch.set_num_threads(1)  # small models on 2 shared cores: one thread is faster
    try:
        return args.func(args)
    except ForceRFTError as error:
        print(f"forcerft: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
