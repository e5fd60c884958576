"""User-facing errors: the CLI prints them as one line and exits non-zero."""


class ForceRFTError(Exception):
    """A problem with the user's input (scenario, paths, options)."""
