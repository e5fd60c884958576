"""Regenerate the tiny local SmolVLM2-style backbone in models/smolvlm2_tiny (R5; DESIGN.md).

Usage: .venv/bin/python scripts/generate_backbone.py [OUT_DIR]
tests/test_backbone.py checks that the committed files equal what this writes.
"""

import sys
from pathlib import Path

from forcerft_drake.prior.backbone import REPO_ROOT, TINY_BACKBONE, build_tiny_backbone


def main(argv: list[str]) -> int:
    out = Path(argv[0]) if argv else REPO_ROOT / TINY_BACKBONE
    build_tiny_backbone(out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
