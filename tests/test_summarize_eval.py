"""scripts/summarize_eval.py: the wiping table separates what R28's success needs (no ink
left, the eraser lifted) so a prior that cleans a board and stays on it is visible."""

import json
import runpy
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "summarize_eval.py"


def _wiping_result(cells_total, cells_remaining, felt_clearance, success=False):
    return {"success": success, "protective_stop": False, "stop_cause": "none",
            "duration": 180.0, "seed": 1000,
            "final_task_state": {"cells_total": cells_total, "cells_remaining": cells_remaining,
                                 "felt_clearance": felt_clearance}}


def test_the_wiping_table_counts_ink_clean_boards_and_lifts(tmp_path, capsys, monkeypatch):
    results = [_wiping_result(8, 0, -0.0001), _wiping_result(12, 5, 0.02),
               _wiping_result(9, 0, 0.03, success=True)]
    path = tmp_path / "wiping_prior.json"
    path.write_text(json.dumps({"task": "wiping", "successes": 1, "episodes": 3,
                                "results": results}))
    monkeypatch.setattr(sys, "argv", ["summarize_eval.py", str(path)])
    runpy.run_path(str(SCRIPT), run_name="__main__")
    out = capsys.readouterr().out
    assert "| wiping_prior | 1/3 |" in out
    # 29 cells, 5 left; two boards clean; two trials ended with the felt above 10 mm.
    assert "| wiping_prior | 24/29 | 2/3 | 2/3 |" in out
