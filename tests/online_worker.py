"""A real ``OnlineRun`` with the synthetic episode runner of ``test_online``, as its own
process, so the fault test can kill -9 it: ``python online_worker.py OUT [--resume]``."""

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

import torch  # noqa: E402
from test_online import SyntheticRunner, _config  # noqa: E402
from test_residual_actor import STATS  # noqa: E402

from forcerft_drake.online import OnlineRun  # noqa: E402


class SlowRunner(SyntheticRunner):
    """Episodes that take wall time, as simulated ones do, so a kill lands mid-run."""

    def __call__(self, *args):
        time.sleep(0.2)
        return super().__call__(*args)


if __name__ == "__main__":
    torch.set_num_threads(1)
    OnlineRun(_config(), Path(sys.argv[1]), STATS, SlowRunner(),
              resume="--resume" in sys.argv).run()
