"""The errors placecell raises on purpose: each names the file or request, what is wrong and what to
do.

One family, so that the command line turns any of them into one clear line (exit code 2) and
studies can tell a user's mistake from a bug in one run:

- :class:`DataError`: a dataset that cannot be read (missing table, not a dataset, bad CSV);
- :class:`ScanError`: one scan file that cannot be used; counted and reported, never fatal;
- :class:`ConfigError`: a config file or override that does not fit the schema;
- :class:`CheckpointError`: a checkpoint that is unreadable or does not fit the model or classes.
"""

from __future__ import annotations

from pathlib import Path


class PlacecellError(Exception):
    """The base of every deliberate placecell error; ``str()`` is the one line a user sees."""

    def __init__(self, path: Path | str, problem: str, hint: str = "") -> None:
        self.path = Path(path)
        self.problem = problem
        self.hint = hint
        msg = f"{self.path}: {problem}"
        if hint:
            msg += f". {hint}"
        super().__init__(msg)


class DataError(PlacecellError):
    """A dataset-level problem that stops reading (missing table, not a dataset, ...)."""


class ScanError(DataError):
    """A problem with one scan file (missing, truncated, NaN, empty). Counted and reported, not
    fatal."""


class ConfigError(PlacecellError):
    """A config file or override that cannot be used; names the source and the key."""


class CheckpointError(PlacecellError):
    """A checkpoint that is unreadable or does not fit this model / class set."""
