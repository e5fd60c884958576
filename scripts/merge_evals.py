"""One result file from evaluations of the same scenario on disjoint seeds, as when a
30-trial evaluation runs as two processes of 15 seeds each (``forcerft evaluate
--first-seed 1000 --episodes 15`` and ``--first-seed 1015 --episodes 15``):

    .venv/bin/python scripts/merge_evals.py A.json B.json [...] --out F.json

The totals are recounted from the episodes' results (forcerft_drake.evaluation.merge);
evaluations of different scenarios or sharing a seed are refused, and an existing
``--out`` is never overwritten.
"""

import argparse
import json
import sys
from pathlib import Path

from forcerft_drake.errors import ForceRFTError
from forcerft_drake.evaluation import merge
from forcerft_drake.outputs import write_atomic


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("evaluations", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    try:
        if args.out.exists():
            raise ForceRFTError(f"{args.out} exists; nothing written")
        merged = merge([json.loads(path.read_text()) for path in args.evaluations])
    except (ForceRFTError, OSError, ValueError, KeyError) as error:
        print(f"merge_evals: error: {error}", file=sys.stderr)
        return 2
    write_atomic(args.out, json.dumps(merged, indent=2))
    print(f"{merged['task']} / {merged['controller']}: {merged['successes']}/"
          f"{merged['episodes']} successes; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
