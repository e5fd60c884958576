"""Regenerate the description files in models/ from forcerft_drake/model_files.py."""

from forcerft_drake.model_files import MODELS, write_all

if __name__ == "__main__":
    for path in write_all():
        print(f"wrote {path.relative_to(MODELS.parent)}")
