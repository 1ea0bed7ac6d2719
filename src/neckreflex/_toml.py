"""The one reader of the project's TOML files (run config, preset, sweep and calibration specs,
dataset manifests), with one error style: ``ORIGIN: [table] key: problem`` in one line, as a
:class:`neckreflex.errors.ConfigError` (``ORIGIN`` names the file, e.g. ``config file x.toml``).

A root module: it imports nothing from the package's layers.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

from neckreflex.errors import ConfigError


_UNSET = object()


def error(origin: str, problem: str, *, table: str | None = None, key: str | None = None,
          value=_UNSET, file: str | None = None) -> ConfigError:
    """The one-line error ``ORIGIN: [table] key = value: problem`` (table, key and value where
    given; without a key: ``ORIGIN: [table] problem``)."""
    where = f"[{table}] " if table else ""
    if key:
        where += key + ("" if value is _UNSET else f" = {value!r}") + ": "
    field = ".".join(p for p in (table, key) if p) or None
    return ConfigError(" ".join(f"{origin}: {where}{problem}".split()), file=file, field=field)


def parse(text: str, origin: str, *, file: str | None = None) -> dict:
    """Parse TOML ``text``; invalid TOML is ``ORIGIN: invalid TOML: …``."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(origin, f"invalid TOML: {exc}", file=file) from None


def read(path: str | Path, origin: str, *, encoding: str = "utf-8-sig") -> dict:
    """Read and parse the TOML file ``path``: a missing file, a folder, a FIFO or device (never
    opened), a binary file or one that cannot be read is one ``ORIGIN: …`` line."""
    path = Path(path)
    if not path.is_file():
        why = "not found" if not path.exists() else (
            "not found (a folder)" if path.is_dir() else "not a regular file")
        raise error(origin, why, file=str(path))
    try:
        text = path.read_bytes().decode(encoding)
    except UnicodeDecodeError:
        raise error(origin, "not a UTF-8 text file (binary?)", file=str(path)) from None
    except OSError as exc:
        raise error(origin, f"cannot be read ({exc.strerror or exc})", file=str(path)) from None
    return parse(text, origin, file=str(path))


def check_tables(doc: dict, origin: str, allowed, *, file: str | None = None) -> None:
    """Refuse a top-level name outside ``allowed``, and any of them that is not a table."""
    unknown = sorted(set(doc) - set(allowed))
    if unknown:
        raise error(origin, f"unknown table(s) {unknown}; allowed: {', '.join(sorted(allowed))}", file=file)


def table(doc: dict, name: str, origin: str, *, file: str | None = None, default=None) -> dict:
    """``doc[name]`` as a table (``default``, an empty one unless given, when absent)."""
    t = doc.get(name, {} if default is None else default)
    if not isinstance(t, dict):
        raise error(origin, "must be a table", table=name, file=file)
    return t


def check_keys(tbl: dict, origin: str, name: str, allowed, *, file: str | None = None) -> None:
    """Refuse a key of table ``name`` outside ``allowed``."""
    unknown = sorted(set(tbl) - set(allowed))
    if unknown:
        raise error(origin, f"unknown key(s) {unknown}; allowed: {', '.join(sorted(allowed))}",
                    table=name, file=file)


__all__ = ["error", "parse", "read", "check_tables", "table", "check_keys"]
