"""`forcerft reproduce` (R28-R31) on tiny plans with a deterministic stand-in for the unit
runner: the plan grows as online runs finish, every unit is one atomic result file, a second
call only runs what is missing, a failing unit is retried once and reported, the executors
(--jobs 1, --jobs 2, a local Ray with 2 CPUs) give identical results, and the report's
tables match the result files. The statistics are checked against published values."""

import json
import sys

import pytest

from forcerft_drake import reproduce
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
    online = Unit("online", "plug_insertion", "forcerft")
    done = {online.id: fake_runner(online, TINY, None)}
    grown = plan(TINY, done)
    checkpoints = {u.checkpoint for u in grown if u.method == "forcerft" and u.kind == "trial"}
    # The final actor, and the first checkpoints past 500 and 1000 cycles (R30's curve).
    assert checkpoints == {"final", "cycle_0000512_ep_00010", "cycle_0001010_ep_00015"}
    assert all(u.depends_on == online.id for u in grown
               if u.kind == "trial" and u.method == "forcerft")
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


@pytest.mark.slow
def test_a_tiny_real_plan_end_to_end(tmp_path):
    """The real units: plug insertion, 2 trials, 1-minute online budgets (R29, R30). The
    report's Table I counts are those of the trial result files."""
    from forcerft_drake import cli

    out = tmp_path / "tiny"
    argv = ["reproduce", "--out", str(out), "--tasks", "plug_insertion", "--trials", "2",
            "--budget-minutes", "1", "--no-ablations", "--jobs", "2", "--quiet"]
    assert cli.main(argv) == 0
    done = reproduce.load_done(out)
    assert len(done) == 2 * 2 + 2 + 2 * 2  # prior trials, two online runs, their actors
    report = (out / "report.md").read_text()
    for method, label in (("smolvla_sft", "SmolVLA-SFT"), ("force_prior",
                                                          "force-conditioned prior")):
        k = sum(r["success"] for r in done.values()
                if r["unit"]["kind"] == "trial" and r["unit"]["method"] == method)
        assert f"| {label} | {k}/2 [" in report
    assert cli.main(argv) == 0  # a second call finds everything done
    assert len(reproduce.load_done(out)) == len(done)
