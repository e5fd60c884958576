"""`forcerft reproduce` (R28-R31) on tiny plans with a deterministic stand-in for the unit
runner: the plan grows as online runs finish, every unit is one atomic result file, a second
call only runs what is missing, a failing unit is retried once and reported, the executors
(--jobs 1, --jobs 2, a local Ray with 2 CPUs) give identical results, and the report's
tables match the result files. The statistics are checked against published values."""

import json
import sys

import pytest

from forcerft_drake import reproduce
from forcerft_drake.errors import ForceRFTError
from forcerft_drake.report import fisher_exact, wilson, write_report
from forcerft_drake.reproduce import ReproduceConfig, Unit, execute, make_executor, plan

TINY = ReproduceConfig(tasks=["plug_insertion"], trials=3, budget_minutes=1.0)


def fake_runner(unit: Unit, config, out) -> dict:
    """Deterministic results shaped like run_unit's: an online run with checkpoints at 0,
    512, 1010 and 1400 cycles; trials succeed by a fixed rule on seed and method."""
    if unit.kind == "online":
        names = [[f"cycle_{c:07d}_ep_{e:05d}", c] for c, e in ((0, 5), (512, 10),
                                                               (1010, 15), (1400, 17))]
        return {"counters": {"episodes": 17, "takeovers": 9, "sim_seconds": 61.0},
                "final": names[-1][0], "checkpoints": names, "resumed": False,
                "unit": {"kind": unit.kind, "task": unit.task, "method": unit.method,
                         "seed": unit.seed, "checkpoint": unit.checkpoint},
                "timing": {"unit_wall_s": 1.0}}
    rank = {"smolvla_sft": 0, "force_prior": 1, "residual-imitation": 2, "no-wrist": 2,
            "no-dw": 3, "forcerft": 3}[unit.method]
    success = (unit.seed % 4) < rank
    return {"success": success, "protective_stop": False, "stop_cause": "none",
            "timed_out": not success, "reset_needed": False, "takeovers": 0,
            "duration": 20.0 if success else 60.0, "seed": unit.seed,
            "unit": {"kind": unit.kind, "task": unit.task, "method": unit.method,
                     "seed": unit.seed, "checkpoint": unit.checkpoint},
            "timing": {"unit_wall_s": 2.0}}


def _results(out):
    """Every result file without its timing, keyed by unit."""
    return {k: {f: v for f, v in r.items() if f != "timing"}
            for k, r in reproduce.load_done(out).items()}


def test_statistics_match_published_values():
    lo, hi = wilson(25, 30)
    assert (round(lo, 3), round(hi, 3)) == (0.664, 0.927)
    assert wilson(0, 30)[0] == 0.0 and 0.11 < wilson(0, 30)[1] < 0.12
    # Fisher's tea-tasting-style table [[1, 9], [11, 3]]: two-sided p = 0.002759.
    assert fisher_exact(1, 10, 11, 14) == pytest.approx(0.002759, abs=2e-6)
    assert fisher_exact(12, 30, 12, 30) == pytest.approx(1.0)
    assert fisher_exact(25, 30, 12, 30) == pytest.approx(fisher_exact(12, 30, 25, 30))


def test_the_plan_grows_as_online_runs_finish():
    units = plan(TINY, {})
    trials = [u for u in units if u.kind == "trial"]
    assert len(trials) == 2 * 3  # SmolVLA-SFT and the force prior: 3 seeds each
    assert {u.method for u in units if u.kind == "online"} == {
        "forcerft", "residual-imitation", "no-dw", "no-wrist"}  # Table I + Table II
    # The submission order: task by task, Table I's runs (the heads of the longest chains)
    # before the priors' trials, Table II's runs last.
    assert [u.method for u in units if u.kind == "online"] == [
        "residual-imitation", "forcerft", "no-dw", "no-wrist"]
    assert [u.kind for u in units] == ["online"] * 2 + ["trial"] * 6 + ["online"] * 2
    two = ReproduceConfig(**{**TINY.__dict__, "tasks": ["ring_on_peg", "plug_insertion"]})
    assert [(u.task, u.kind) for u in plan(two, {})] == (
        [("ring_on_peg", "online")] * 2 + [("ring_on_peg", "trial")] * 6
        + [("plug_insertion", "online")] * 2 + [("plug_insertion", "trial")] * 6
        + [("plug_insertion", "online")] * 2)
    online = Unit("online", "plug_insertion", "forcerft")
    done = {online.id: fake_runner(online, TINY, None)}
    grown = plan(TINY, done)
    checkpoints = {u.checkpoint for u in grown if u.method == "forcerft" and u.kind == "trial"}
    # The final actor, and the first checkpoints past 500 and 1000 cycles (R30's curve).
    assert checkpoints == {"final", "cycle_0000512_ep_00010", "cycle_0001010_ep_00015"}
    assert all(u.depends_on == online.id for u in grown
               if u.kind == "trial" and u.method == "forcerft")
    # Once its run is done: ForceRFT's final actor right after the runs, its curve after the
    # priors' trials, Table II's runs last.
    order = [(u.method, u.checkpoint) for u in grown]
    assert order[2:5] == [("forcerft", "final")] * 3
    assert order[5:11] == [("smolvla_sft", "")] * 3 + [("force_prior", "")] * 3
    assert {c for _, c in order[11:17]} == {"cycle_0000512_ep_00010", "cycle_0001010_ep_00015"}
    assert order[17:] == [("no-dw", ""), ("no-wrist", "")]
    no_curve = ReproduceConfig(**{**TINY.__dict__, "curve": False, "ablations": False})
    assert {u.method for u in plan(no_curve, done) if u.kind == "online"} == {
        "forcerft", "residual-imitation"}


def test_a_second_call_runs_only_what_is_missing_and_failures_are_retried_once(tmp_path):
    calls = []

    def flaky(unit, config, out):
        calls.append(unit.id)
        if unit.method == "no-dw":
            raise RuntimeError("simulated crash")
        return fake_runner(unit, config, out)

    out = tmp_path / "rep"
    reproduce.start(out, TINY)
    counts = execute(out, TINY, make_executor(1, None), runner=flaky, log=lambda m: None)
    assert calls.count("online__plug_insertion__no-dw") == 2  # retried once
    assert counts["failed"] == 1 and counts["blocked"] == 0
    failed = json.loads((out / "units" / "online__plug_insertion__no-dw.failed.json")
                        .read_text())
    assert "simulated crash" in failed["error"]
    first = len(calls)
    counts = execute(out, TINY, make_executor(1, None), runner=fake_runner, log=lambda m: None)
    assert counts["failed"] == 0
    again = reproduce.load_done(out)
    # Only the failed run and the trials that waited for it ran the second time.
    assert len(again) - (first - 2) == 1 + 3
    assert not (out / "units" / "online__plug_insertion__no-dw.failed.json").exists()
    with pytest.raises(Exception, match="other settings"):
        reproduce.start(out, ReproduceConfig(**{**TINY.__dict__, "trials": 4}))


@pytest.mark.parametrize("jobs, ray", [(2, None), (2, "local")])
def test_every_executor_gives_the_same_results(tmp_path, jobs, ray):
    if ray is not None:
        ray_module = pytest.importorskip("ray")
        # The stand-in runner lives in this test module, which Ray's workers cannot import.
        ray_module.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    reference = tmp_path / "one"
    reproduce.start(reference, TINY)
    execute(reference, TINY, make_executor(1, None), runner=fake_runner)
    other = tmp_path / "other"
    reproduce.start(other, TINY)
    executor = make_executor(jobs, ray)
    try:
        execute(other, TINY, executor, runner=fake_runner)
    finally:
        executor.shutdown()
    assert _results(other) == _results(reference)


def test_the_report_matches_the_result_files(tmp_path):
    out = tmp_path / "rep"
    reproduce.start(out, TINY)
    execute(out, TINY, make_executor(1, None), runner=fake_runner)
    done = reproduce.load_done(out)
    report = write_report(out, TINY, done).read_text()
    # Seeds 1000-1002 (mod 4: 0, 1, 2): SmolVLA-SFT 0/3, the prior 1/3, ForceRFT 3/3.
    expected = {"SmolVLA-SFT": 0, "force-conditioned prior": 1, "residual imitation": 2,
                "ForceRFT": 3}
    for label, k in expected.items():
        lo, hi = wilson(k, 3)
        assert f"| {label} | {k}/3 [{100 * lo:.0f}–{100 * hi:.0f} %] | " in report
    assert f"p = {fisher_exact(3, 3, 1, 3):.3g}" in report
    assert "| ForceRFT without Δw | 3/3" in report and "25/30" in report
    assert "- plug_insertion: holds (ForceRFT 3 > residual imitation 2 > " in report
    assert "512 cycles 3/3" in report and "1010 cycles 3/3" in report
    # Named relative to the checkout, so that two clones' reports name them alike.
    assert "  - `diagrams/plug_insertion.yaml` sha256 `" in report
    for figure in ("table1.png", "curve_plug_insertion.png"):
        assert (out / "figures" / figure).read_bytes()[:4] == b"\x89PNG"


def test_dry_run_states_units_and_time(tmp_path, capsys):
    from forcerft_drake import cli

    assert cli.main(["reproduce", "--out", str(tmp_path / "r"), "--tasks", "plug_insertion",
                     "--trials", "2", "--budget-minutes", "1", "--dry-run"]) == 0
    plan_ = json.loads(capsys.readouterr().out)
    assert plan_["online_runs"] == 4 and plan_["done"] == 0
    assert plan_["trials"] == 2 * 2 + 4 * 2  # priors, and each run's final actor
    assert plan_["wall_hours_here"] > plan_["wall_hours_on_32_cpus"] > 0
    assert not (tmp_path / "r").exists()  # a dry run writes nothing
    assert cli.main(["reproduce", "--out", str(tmp_path / "r"), "--tasks", "juggling"]) == 2


def _tiny_real_plan(out, trials: int, budget_minutes: float, jobs: int):
    """The real units on plug insertion (R29, R30): ``trials`` seeds, online budgets of
    ``budget_minutes``. The report's Table I counts are those of the trial result files;
    every trial wrote its record; a second call finds everything done."""
    from forcerft_drake import cli
    from forcerft_drake.records import read_episode

    argv = ["reproduce", "--out", str(out), "--tasks", "plug_insertion", "--trials",
            str(trials), "--budget-minutes", str(budget_minutes), "--no-ablations", "--jobs",
            str(jobs), "--quiet"]
    assert cli.main(argv) == 0
    done = reproduce.load_done(out)
    # prior trials, two online runs, their actors' trials
    assert len(done) == trials * 2 + 2 + 2 * trials
    report = (out / "report.md").read_text()
    for method, label in (("smolvla_sft", "SmolVLA-SFT"), ("force_prior",
                                                          "force-conditioned prior")):
        k = sum(r["success"] for r in done.values()
                if r["unit"]["kind"] == "trial" and r["unit"]["method"] == method)
        assert f"| {label} | {k}/{trials} [" in report
    # Every trial wrote its MCAP record, and the report reads them where the order fails.
    for result in done.values():
        if result["unit"]["kind"] == "trial":
            record = read_episode(out / result["record"])
            assert record.decisions
            assert result["residual_bound"]["c_res"] > 0
            assert result["record_digest"]["decisions"] == sum(
                d["mode"] == "autonomous" for d in record.decisions)
    if "### Where the order does not hold, and why" in report:
        assert "trials have no records" not in report
    assert cli.main(argv) == 0  # a second call finds everything done
    assert len(reproduce.load_done(out)) == len(done)


@pytest.mark.runs_first
def test_a_tiny_real_plan_end_to_end(tmp_path):
    """The real units, as small as they go: one trial per method and 15 s online budgets,
    on one worker: with two, beside the suite's other worker, three busy processes on two
    cores starved the paced loopback tests (a 100 ms libfranka timeout in CI, session 38);
    two workers are tested with stand-in units (test_every_executor_gives_the_same_results)
    and in the slow test below. Issue 14: the 2-trial, 1-minute plan that the default suite
    ran until session 38 took 147 s alone with two workers, its slowest test by 6x."""
    _tiny_real_plan(tmp_path / "tiny", trials=1, budget_minutes=0.25, jobs=1)


@pytest.mark.slow
def test_a_small_real_plan_end_to_end(tmp_path):
    """The same with 2 trials and 1-minute online budgets: 121 s alone on the 2-core AMD
    EPYC VM (session 29), within issue 13's CI goal of 5 min; in the default suite from
    session 30 to 37, its workers spawned (forked ones hung there once, on inherited
    locks)."""
    _tiny_real_plan(tmp_path / "small", trials=2, budget_minutes=1, jobs=2)


# -- the report's "why" paragraphs -------------------------------------------------------------
BOUND = {"c_res": 0.05, "translation_mm": [0.6, 0.6, 0.6]}
RING_ENTRY = {"entry_z": 0.05, "goal_depth_z": 0.01}  # the peg's top 40 mm above its seat


def _trial(task, method, seed, success, kind="timeout", offset=(0.0, 0.0), height=0.0,
           duration=None, record=None):
    key = "plug" if task == "plug_insertion" else "ring"
    result = {"success": success, "protective_stop": kind == "force",
              "stop_cause": "force" if kind == "force" else "none",
              "timed_out": kind == "timeout" and not success,
              "reset_needed": kind == "reset", "takeovers": 0,
              "duration": duration or (20.0 if success else 60.0), "seed": seed,
              "final_task_state": {f"{key}_offset_xy": list(offset),
                                   f"{key}_bottom_height": height},
              "initial_state": {"params": RING_ENTRY},
              "unit": {"kind": "trial", "task": task, "method": method, "seed": seed,
                       "checkpoint": "" if method in reproduce.PRIOR_METHODS else "final"},
              "timing": {"unit_wall_s": 1.0}}
    if method not in reproduce.PRIOR_METHODS:
        result["residual_bound"] = BOUND
    if record is not None:
        result["record"] = record
    return result


def _method(task, method, successes, failures, n=30, first=1000):
    """``successes`` succeed (the first seeds), then ``failures``: (kind, offset, height)
    for the rest, cycled."""
    out = []
    for i in range(n):
        seed = first + i
        if i < successes:
            out.append(_trial(task, method, seed, True, duration=10.0 + i))
        else:
            kind, offset, height = failures[(i - successes) % len(failures)]
            out.append(_trial(task, method, seed, False, kind, offset, height))
    return out


def _hand_made(tmp_path):
    """Plug insertion in the paper's order and separated (28 > 18 > 6 > 0 of 30);
    ring-on-peg with ForceRFT 3 > residual imitation 2 not separated, residual imitation 2
    < force prior 14 reversed, force prior 14 > SmolVLA-SFT 2 separated. Two failed ring
    trials of ForceRFT have records (its residual at half the bound on x, 5 N of contact
    force), and two of residual imitation (no residual, 10 N)."""
    from forcerft_drake.records import write_record

    out = tmp_path / "rep"
    (out / "records").mkdir(parents=True)
    rim = ("timeout", (0.003, 0.004), 0.0401)  # 5 mm off the axis, on the peg's top
    results = []
    for method, k in (("forcerft", 28), ("residual-imitation", 18), ("force_prior", 6),
                      ("smolvla_sft", 0)):
        results += _method("plug_insertion", method, k, [rim])
    results += _method("ring_on_peg", "forcerft", 3, [rim] * 25 + [("force", (0.0, 0.001),
                                                                        0.03)] * 2)
    results += _method("ring_on_peg", "residual-imitation", 2,
                       [("timeout", (0.0036, 0.0048), 0.03)] * 26 + [("reset", (0.0, 0.0),
                                                                           0.06)] * 2)
    results += _method("ring_on_peg", "force_prior", 14, [rim])
    results += _method("ring_on_peg", "smolvla_sft", 2, [rim])
    recorded = {("forcerft", 1003): (0.025, [3.0, 4.0, 0.0]),  # 5 N
                ("forcerft", 1004): (0.025, [3.0, 4.0, 0.0]),
                ("residual-imitation", 1005): (0.0, [0.0, 6.0, 8.0]),  # 10 N
                ("residual-imitation", 1006): (0.0, [0.0, 6.0, 8.0])}
    for result in results:
        unit = result["unit"]
        key = (unit["method"], unit["seed"])
        if unit["task"] == "ring_on_peg" and key in recorded:
            dx, force = recorded[key]
            name = f"records/ring_{unit['method']}_{unit['seed']}.mcap"
            decisions = [{"index": i, "t_selection": 0.1 * i, "t_feedback": 0.1 * i,
                          "mode": "human" if i < 2 else "autonomous",
                          "residual": [dx, 0.0, 2 * dx if i == 5 else 0.0, 0.0, 0.0, 0.0],
                          "w": [*force, 0.0, 0.0, 0.0]} for i in range(20)]
            write_record(out / name, decisions, [], {"t": 2.0, "terminal": "timeout"})
            result["record"] = name
    done = {Unit(**r["unit"]).id: r for r in results}
    for task in ("plug_insertion", "ring_on_peg"):
        for variant in ("forcerft", "residual-imitation"):
            done[f"online__{task}__{variant}"] = {
                "counters": {"episodes": 40, "takeovers": 12, "sim_seconds": 1800.0,
                             "imitation_updates": 900},
                "final": "cycle_0001502_ep_00040", "checkpoints": [
                    ["cycle_0001502_ep_00040", 1502]],
                "unit": {"kind": "online", "task": task, "method": variant, "seed": -1,
                         "checkpoint": ""}, "timing": {"unit_wall_s": 2000.0}}
    return out, done


def _paragraph(report, task, high, low):
    lines = [line for line in report.splitlines()
             if line.startswith(f"- **{task}, {high} vs {low}:**")]
    assert len(lines) <= 1
    return lines[0] if lines else None


def test_the_report_says_why_exactly_where_the_order_fails(tmp_path):
    config = ReproduceConfig(tasks=["plug_insertion", "ring_on_peg"], trials=30,
                             curve=False, ablations=False)
    out, done = _hand_made(tmp_path)
    report = write_report(out, config, done).read_text()
    assert "### Where the order does not hold, and why" in report
    # Plug insertion holds, every pair separated: no paragraph, one line that says so.
    for high, low in (("ForceRFT", "residual imitation"),
                      ("residual imitation", "force-conditioned prior"),
                      ("force-conditioned prior", "SmolVLA-SFT")):
        assert _paragraph(report, "plug_insertion", high, low) is None
    assert "- **plug_insertion**: every adjacent pair is in the paper's order and separated" \
        in report
    assert _paragraph(report, "ring_on_peg", "force-conditioned prior", "SmolVLA-SFT") is None

    first = _paragraph(report, "ring_on_peg", "ForceRFT", "residual imitation")
    lo3, hi3 = wilson(3, 30)
    lo2, hi2 = wilson(2, 30)
    assert (f"3/30 vs 2/30, in the paper's order but not separated (Fisher p = "
            f"{fisher_exact(3, 30, 2, 30):.3g}; Wilson 95 % intervals {100 * lo3:.0f}–"
            f"{100 * hi3:.0f} % and {100 * lo2:.0f}–{100 * hi2:.0f} % overlap)") in first
    assert ("Failures: ForceRFT 25 timeouts (25 resting on the peg's top), 2 protective "
            "stops (force); residual imitation 26 timeouts, 2 resets needed.") in first
    # Medians of the failures: 5.0 and 6.0 mm off the axis, beyond 0.6 mm per axis.
    assert "a median 5.0 and 6.0 mm off the fixture's axis" in first
    assert "the residual's bound (R16) is 0.6 mm per lateral axis, so those offsets are " \
        "beyond its reach" in first
    assert "Median time to success: ForceRFT 11.0 s, residual imitation 10.5 s." in first
    assert "ForceRFT's online run: 40 episodes, 12 takeovers and 1502 joint cycles" in first
    # The records: 18 autonomous decisions each, x at half of c_res (one at the bound on z).
    assert ("ForceRFT's residual used a median 50 % of its bound (a lateral shift of 0.30 mm)"
            " over 36 autonomous decisions in 2 trial records, at the bound in 6 % of them"
            ) in first
    assert ("Residual imitation's residual used a median 0 % of its bound (a lateral shift "
            "of 0.00 mm) over 36 autonomous decisions in 2 trial records") in first
    assert "Median contact force over the failures' last second: 5.0 and 10.0 N." in first

    second = _paragraph(report, "ring_on_peg", "residual imitation",
                        "force-conditioned prior")
    assert f"2/30 vs 14/30, reversed (Fisher p = {fisher_exact(2, 30, 14, 30):.3g};" in second
    assert "Per seed they agree on 18 of 30 trials" in second
    assert "Median contact force" not in second  # the force prior's trials have no records


def test_a_wiping_paragraph_names_the_ink_left(tmp_path):
    from forcerft_drake.report import why_paragraphs

    def trials(method, successes, remaining):
        return [{"success": i < successes, "protective_stop": False, "stop_cause": "none",
                 "reset_needed": False, "duration": 90.0 if i < successes else 180.0,
                 "final_task_state": {"cells_remaining": 0 if i < successes else remaining,
                                      "cells_total": 40},
                 "unit": {"kind": "trial", "task": "wiping", "method": method,
                          "seed": 1000 + i, "checkpoint": ""}} for i in range(10)]

    groups = {"forcerft": trials("forcerft", 2, 10), "residual-imitation": trials(
        "residual-imitation", 3, 4), "force_prior": trials("force_prior", 1, 20),
        "smolvla_sft": trials("smolvla_sft", 0, 40)}
    lines = why_paragraphs(tmp_path, ReproduceConfig(tasks=["wiping"]), {},
                           lambda task, method: groups[method], lambda task: None)
    first = next(line for line in lines if "ForceRFT vs residual imitation" in line)
    assert "2/10 vs 3/10, reversed" in first
    assert "The failures leave a median 25 and 10 % of the board's cells inked." in first
    assert "off the fixture's axis" not in first
    assert "Median time to success: ForceRFT 90.0 s, residual imitation 90.0 s." in first


def test_report_only_re_renders_the_committed_tiny_reproduction(tmp_path, capsys):
    """docs/results/reproduce_tiny (unit files without records or bounds) still renders,
    names the code that ran its units, and says why its order does not hold."""
    import shutil
    from pathlib import Path

    from forcerft_drake import cli

    tiny = Path(__file__).resolve().parents[1] / "docs" / "results" / "reproduce_tiny"
    out = tmp_path / "tiny"
    shutil.copytree(tiny, out)
    units = sorted((out / "units").iterdir())
    assert cli.main(["reproduce", "--out", str(out), "--report-only"]) == 0
    assert sorted((out / "units").iterdir()) == units  # nothing ran
    report = (out / "report.md").read_text()
    assert "| force-conditioned prior | 0/2 [0–66 %] | 12/30 |" in report
    assert "units run by forcerft_drake 0.1.0 (9ec14d6)" in report
    why = _paragraph(report, "plug_insertion", "ForceRFT", "residual imitation")
    assert "0/2 vs 0/2, tied, not separated (Fisher p = 1;" in why
    assert "2 timeouts (2 resting on the socket's rim)" in why
    assert "ForceRFT's trials have no records" in why
    assert cli.main(["reproduce", "--out", str(tmp_path / "none"), "--report-only"]) == 2


def test_a_trial_unit_writes_its_record_and_the_residual_bound(tmp_path, monkeypatch):
    import numpy as np

    from forcerft_drake import episode

    seen = {}

    def fake_run(scenario, seed, record_path=None, **_):
        from forcerft_drake.records import write_record

        seen["path"] = record_path
        decisions = [{"index": i, "t_selection": 0.1 * i, "t_feedback": 0.1 * i,
                      "mode": "autonomous", "residual": [0.025, 0.05, 0.0, 0.0, 0.0, 0.0],
                      "w": [0.0, 3.0, 4.0, 0.0, 0.0, 0.0]} for i in range(20)]
        write_record(record_path, decisions, [], {"t": 2.0, "terminal": "timeout"})

        class Result:
            def to_dict(self):
                return {"seed": seed, "success": False, "wall_time": 1.0,
                        "real_time_factor": 1.0}

        class Bundle:
            class prior:
                class stats:
                    class action:
                        std = np.array([0.012, 0.006, 0.02, 0.1, 0.1, 0.1, 0.01])

        return Result(), Bundle()

    monkeypatch.setattr(episode, "run_episode", fake_run)
    out = tmp_path / "rep"
    reproduce.start(out, TINY)
    unit = Unit("trial", "plug_insertion", "force_prior", 1000)
    stale = reproduce.record_path(out, unit)
    stale.parent.mkdir(parents=True)
    stale.with_name(stale.name + ".part").write_bytes(b"killed")  # an earlier attempt
    result = reproduce.run_unit(unit, TINY, out)
    assert seen["path"] == out / "records" / "trial__plug_insertion__force_prior__1000.mcap"
    assert not stale.with_name(stale.name + ".part").exists()
    assert result["record"] == "records/trial__plug_insertion__force_prior__1000.mcap"
    # c_res = min(0.1, 1 mm / 20 mm) = 0.05: 0.6, 0.3 and 1.0 mm per translation axis.
    assert result["residual_bound"]["c_res"] == pytest.approx(0.05)
    assert result["residual_bound"]["translation_mm"] == pytest.approx([0.6, 0.3, 1.0])
    # The report's facts from the record travel in the result (half of c_res on x, all of
    # it on y: 0.3 and 0.3 mm; 5 N over the last second).
    digest = result["record_digest"]
    assert digest["decisions"] == 20 and digest["last_second_force"] == pytest.approx(5.0)
    assert digest["use"] == [1.0] * 20
    assert digest["lateral_mm"] == [pytest.approx(0.4243, abs=1e-4)] * 20


def test_a_record_digest_says_what_its_record_says(tmp_path):
    """R20: a committed reproduction keeps each trial's record digest in its result file, not
    its MCAP record; the report it renders is the same."""
    import shutil

    from forcerft_drake.records import read_episode, record_digest
    from forcerft_drake.report import _bound

    config = ReproduceConfig(tasks=["plug_insertion", "ring_on_peg"], trials=30,
                             curve=False, ablations=False)
    out, done = _hand_made(tmp_path)
    from_records = write_report(out, config, done).read_text()
    ring = [r for r in done.values() if r["unit"]["task"] == "ring_on_peg"]
    bound = _bound(config, "ring_on_peg", ring)
    for result in ring:
        if result.get("record"):
            result["record_digest"] = record_digest(read_episode(out / result["record"]),
                                                    bound)
    shutil.rmtree(out / "records")
    from_digests = write_report(out, config, done).read_text()
    assert "residual used a median 50 % of its bound" in from_digests
    assert from_digests == from_records



def test_an_archive_keeps_what_continues_the_reproduction(tmp_path):
    """A reproduction kept without its records and learner checkpoints (`--archive`): every
    unit file, each finished run's metrics and the actors its trials evaluate (alone); an
    unfinished run as far as its newest checkpoint (whole), and one killed before its first
    checkpoint left out. A call on the archive runs only what was not done, and the trials
    it runs load their actors from it. (That a run kept unfinished ends as it would have:
    tests/test_online.py.)"""
    import torch

    from forcerft_drake import cli
    from forcerft_drake.errors import ForceRFTError
    from forcerft_drake.rl.checkpoints import load_actor

    killed = {"no-dw": "mid-run", "no-wrist": "before"}

    def runner(unit, config, out):
        result = fake_runner(unit, config, out)
        if unit.kind == "online":
            run = out / "online" / unit.task / unit.method
            (run / "records").mkdir(parents=True, exist_ok=True)
            (run / "metrics.jsonl").write_text("{}\n")
            if killed.get(unit.method) == "before":
                raise RuntimeError("killed before its first checkpoint")
            for name, _ in result["checkpoints"]:
                (run / "checkpoints" / name).mkdir(parents=True, exist_ok=True)
                torch.save({"actor": {"w": torch.ones(2)}, "critics": {"w": torch.ones(9)},
                            "counters": result["counters"]},
                           run / "checkpoints" / name / "state.pt")
                (run / "checkpoints" / name / "config.json").write_text(
                    json.dumps({"variant": unit.method}))
            (run / "checkpoints" / "latest").write_text(result["final"])
            if killed.get(unit.method) == "mid-run":
                raise RuntimeError("killed mid-run")  # its directory stays, unfinished
        elif unit.checkpoint:
            load_actor(reproduce._checkpoint_dir(out, unit))  # the actor must be there
        return result

    out, kept = tmp_path / "rep", tmp_path / "kept"
    reproduce.start(out, TINY)
    execute(out, TINY, make_executor(1, None), runner=runner, log=lambda m: None)
    (out / "records").mkdir()
    (out / "records" / "trial.mcap").write_bytes(b"x" * 1000)
    assert cli.main(["reproduce", "--out", str(out), "--archive", str(kept)]) == 0
    assert _results(kept) == _results(out)
    assert not (kept / "records").exists()
    final = kept / "online" / "plug_insertion" / "forcerft" / "checkpoints"
    # The final actor and the curve's two (512 and 1010 cycles); not the 0- and 1400-cycle ones.
    assert sorted(p.name for p in final.iterdir()) == [
        "cycle_0000512_ep_00010", "cycle_0001010_ep_00015", "cycle_0001400_ep_00017",
        "latest"]
    assert set(torch.load(final / "cycle_0000512_ep_00010" / "state.pt",
                          weights_only=False)) == {"actor"}
    unfinished = kept / "online" / "plug_insertion" / "no-dw"
    assert set(torch.load(unfinished / "checkpoints" / "cycle_0001400_ep_00017" / "state.pt",
                          weights_only=False)) == {"actor", "critics", "counters"}
    assert (unfinished / "records").is_dir()
    assert sorted(p.name for p in (unfinished / "checkpoints").iterdir()) == [
        "cycle_0001400_ep_00017", "latest"]  # no curve on an ablation
    assert not (kept / "online" / "plug_insertion" / "no-wrist").exists()
    assert cli.main(["reproduce", "--out", str(out), "--archive", str(kept)]) == 0  # again
    calls = []

    def restarted(unit, config, out):  # the killed runs, this time to their end
        calls.append(unit.id)
        if unit.kind == "online":
            assert (out / "online" / unit.task / unit.method / "checkpoints" / "latest"
                    ).is_file() == (unit.method == "no-dw")  # kept, so it would resume
        return runner(unit, config, out)

    killed.clear()
    counts = execute(kept, TINY, make_executor(1, None), runner=restarted, log=lambda m: None)
    assert counts == {"done": len(_results(out)) + 2 + 6, "failed": 0, "blocked": 0}
    assert sorted(calls) == sorted(
        [f"online__plug_insertion__{v}" for v in ("no-dw", "no-wrist")] + [
            f"trial__plug_insertion__{v}@final__{s}" for v in ("no-dw", "no-wrist")
            for s in (1000, 1001, 1002)])
    with pytest.raises(ForceRFTError, match="other settings"):
        other = ReproduceConfig(**{**TINY.__dict__, "trials": 4})
        reproduce.start(tmp_path / "x", other)
        reproduce.archive(tmp_path / "x", kept)


def test_a_local_ray_start_that_times_out_is_tried_again(monkeypatch):
    """A loaded 2-core machine sometimes misses Ray's startup deadlines (the raylet's
    registration, the GCS server's port file): the local start is tried again from scratch,
    up to three times; any other error, or a third time-out, is one ForceRFTError."""
    ray = pytest.importorskip("ray")
    calls = []

    def init(**_kwargs):
        calls.append(1)
        if len(calls) < 3:
            raise Exception("Timed out waiting for file /tmp/ray/session_x/gcs_server_port_y")

    monkeypatch.setattr(ray, "init", init)
    monkeypatch.setattr(ray, "shutdown", lambda: None)
    monkeypatch.setattr(ray, "cluster_resources", lambda: {"CPU": 2})
    executor = reproduce.RayExecutor("local", 2)
    assert len(calls) == 3 and executor.capacity == 8
    calls.clear()
    monkeypatch.setattr(ray, "init", lambda **_k: (_ for _ in ()).throw(Exception("boom")))
    with pytest.raises(ForceRFTError, match="cannot start or join Ray"):
        reproduce.RayExecutor("local", 2)
