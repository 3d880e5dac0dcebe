"""User-facing errors: one line, naming the file, the field and the fix."""

from __future__ import annotations


class IcrlBenchError(Exception):
    """An error the command line prints as one line (no stack trace) and exits non-zero on."""


class DatasetError(IcrlBenchError):
    """A dataset file or manifest is missing, corrupt, foreign or inconsistent."""


class RecipeError(IcrlBenchError):
    """A recipe is unknown or conflicts with an immutable, already built version."""
