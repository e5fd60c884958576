"""Acceptance figures of issue 2 under the R29 protocol (30 seeded trials, success within the
time limit, a protective stop fails), kept out of CI (about an hour on two cores):

    .venv/bin/python -m pytest -m slow tests/test_acceptance_slow.py

The same numbers come from `bash scripts/evaluate_scripted.sh` (README)."""

from pathlib import Path

import pytest

from forcerft_drake.evaluation import evaluate
from forcerft_drake.scenario import load_scenario

SEEDS = range(1000, 1030)
DIAGRAMS = Path(__file__).resolve().parents[1] / "diagrams"


@pytest.mark.slow
@pytest.mark.parametrize("task", ["plug_insertion", "ring_on_peg", "wiping"])
def test_scripted_expert_succeeds_at_least_27_of_30(task):
    report = evaluate(load_scenario(DIAGRAMS / f"{task}.yaml"), "expert", SEEDS, jobs=2,
                      quiet=True)
    assert report["successes"] >= 27


@pytest.mark.slow
@pytest.mark.parametrize("task", ["plug_insertion", "ring_on_peg"])
def test_without_force_feedback_is_much_worse(task):
    scenario = load_scenario(DIAGRAMS / f"{task}.yaml")
    expert = evaluate(scenario, "expert", SEEDS, jobs=2, quiet=True)["successes"]
    nominal = evaluate(scenario, "nominal", SEEDS, jobs=2, quiet=True)["successes"]
    assert nominal <= expert - 10


@pytest.mark.slow
@pytest.mark.parametrize("task", ["plug_insertion", "ring_on_peg", "wiping"])
def test_doing_nothing_never_succeeds(task):
    report = evaluate(load_scenario(DIAGRAMS / f"{task}.yaml"), "idle", SEEDS, jobs=2,
                      quiet=True)
    assert report["successes"] == 0
