"""The project's own error types: bad input from the user, as opposed to a bug.

:class:`InputError` is raised where a value given by the user (a command-line option, a config
or spec file, a data file, an output folder) is refused. It is a ``ValueError``, so library
callers that catch ``ValueError`` keep working; the command line exits 2 ("bad input") for it
and for nothing else: any other exception is an internal error (exit 1). Each error carries,
where known, the file and the field it is about (``exc.file``, ``exc.field``).

A root module: it imports nothing from the package's layers, so every layer may use it.
"""

from __future__ import annotations


class InputError(ValueError):
    """A value given by the user is refused (one-line message naming the file or field)."""

    def __init__(self, message: str, *, file: str | None = None, field: str | None = None):
        super().__init__(message)
        self.file = None if file is None else str(file)
        self.field = field


class ConfigError(InputError):
    """A configuration or spec file (TOML: run config, preset, sweep, calibration, dataset
    manifest) is unreadable or holds a refused table, key or value."""


class DataFileError(InputError):
    """A data file (a pulse CSV, a tuning table, a dataset's channel, a rated curve) is
    unreadable or holds refused content."""


class OutputFolderError(InputError):
    """The output folder (or file) given is refused: it would replace something neckreflex did
    not write, or cannot be used."""


__all__ = ["InputError", "ConfigError", "DataFileError", "OutputFolderError"]
