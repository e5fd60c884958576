"""Give prior checkpoints saved before issue 11 lerobot's pre/post-processor pipelines.

    .venv/bin/python scripts/add_prior_processors.py [CHECKPOINT ...]

Without arguments: every shipped prior under models/priors/<task>/<kind>/. Each directory gets
policy_preprocessor.json, policy_postprocessor.json and their statistics files, built from its
own config.json and forcerft_prior.json (R2, R3); its weights, config and statistics JSON are
left as they are, and nothing is retrained. `forcerft train-prior` writes the same files into
every checkpoint it saves.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from forcerft_drake.prior.backbone import REPO_ROOT
from forcerft_drake.prior.processor_force_smolvla import add_processors_to_checkpoint

SHIPPED = REPO_ROOT / "models" / "priors"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="*", type=Path)
    args = parser.parse_args()
    directories = args.checkpoints or sorted(p.parent for p in SHIPPED.glob("*/*/config.json"))
    for directory in directories:
        files = add_processors_to_checkpoint(directory)
        size = sum(p.stat().st_size for p in directory.iterdir() if p.is_file())
        print(f"{directory}: {len(files)} processor files, {size / 1e6:.2f} MB in all")


if __name__ == "__main__":
    main()
