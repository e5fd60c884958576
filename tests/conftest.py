import importlib.util
import os
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

# Timing deadlines make property tests flaky on two shared cores; the examples' count, not
# their speed, is what these tests are about.
settings.register_profile("forcerft", deadline=None)
settings.load_profile("forcerft")


def pytest_collection_modifyitems(config, items):
    """The long tests first (``runs_first``): the README's command runs the suite on two
    workers (``-n 2 --dist worksteal``), and one started last would run alone at the end."""
    items.sort(key=lambda item: item.get_closest_marker("runs_first") is None)


SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


@pytest.fixture(scope="session")
def script_module():
    """``script_module(NAME)``: scripts/NAME.py imported as a module (the scripts are
    programs, not a package)."""
    def load(name: str):
        spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module
    return load


@pytest.fixture(scope="session")
def plug_demos(tmp_path_factory):
    """One recorded expert demonstration of plug insertion (seed 0) as a LeRobotDataset."""
    from forcerft_drake.demos import collect_demos

    out = tmp_path_factory.mktemp("demos") / "plug"
    from forcerft_drake.scenario import Scenario

    summary = collect_demos(Scenario(task="plug_insertion"), 1, out, first_seed=0)
    assert summary.seeds_kept == [0] and summary.attempts == 1
    return out
