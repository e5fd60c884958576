"""Evaluations split across processes merge into one (forcerft_drake.evaluation.merge,
scripts/merge_evals.py): the R29 counts recounted from the episodes, nothing overwritten."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from forcerft_drake.errors import ForceRFTError
from forcerft_drake.evaluation import merge

ROOT = Path(__file__).resolve().parents[1]


def _result(seed, success=False, stop=False):
    return {"seed": seed, "success": success, "protective_stop": stop,
            "timed_out": not (success or stop), "reset_needed": False, "takeovers": 0}


def _evaluation(first_seed, results, checkpoint="runs/prior"):
    settings = {"task": "ring_on_peg", "prior": {"checkpoint": checkpoint},
                "evaluation": {"episodes": len(results), "first_seed": first_seed, "jobs": 1}}
    return {"scenario": "ring_on_peg", "task": "ring_on_peg", "controller": "force_prior",
            "actor": None, "scenario_settings": settings, "episodes": len(results),
            "successes": sum(r["success"] for r in results), "records": None,
            "results": results}


def test_merge_recounts_and_names_the_union_of_seeds():
    a = _evaluation(1000, [_result(1000, True), _result(1001, stop=True)])
    b = _evaluation(1002, [_result(1003), _result(1002, True)])
    merged = merge([b, a])
    assert merged["seeds"] == [1000, 1001, 1002, 1003]
    assert (merged["episodes"], merged["successes"], merged["protective_stops"],
            merged["timeouts"]) == (4, 2, 1, 1)
    assert merged["scenario_settings"]["evaluation"] == {"episodes": 4, "first_seed": 1000,
                                                         "jobs": 1}
    assert [r["seed"] for r in merged["results"]] == [1000, 1001, 1002, 1003]


def test_merge_refuses_other_scenarios_and_shared_seeds():
    a = _evaluation(1000, [_result(1000)])
    with pytest.raises(ForceRFTError, match="different scenarios"):
        merge([a, _evaluation(1001, [_result(1001)], checkpoint="runs/other")])
    with pytest.raises(ForceRFTError, match="share seeds"):
        merge([a, _evaluation(1000, [_result(1000)])])


def test_the_script_writes_once_and_never_overwrites(tmp_path):
    a, b, out = tmp_path / "a.json", tmp_path / "b.json", tmp_path / "f.json"
    a.write_text(json.dumps(_evaluation(1000, [_result(1000, True)])))
    b.write_text(json.dumps(_evaluation(1001, [_result(1001)])))
    script = [sys.executable, str(ROOT / "scripts" / "merge_evals.py"), str(a), str(b),
              "--out", str(out)]
    done = subprocess.run(script, capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert json.loads(out.read_text())["successes"] == 1
    before = out.read_text()
    again = subprocess.run(script, capture_output=True, text=True, cwd=ROOT)
    assert again.returncode == 2 and again.stderr.count("\n") == 1 and "exists" in again.stderr
    assert out.read_text() == before
