"""Named parameter sets (SPEC §5): ``reference`` (the reference's printed values) and
``calibrated`` (fitted to the training volunteers by ``neckreflex calibrate``).

``load(name)`` returns ``{"name", "controller": {...}, "plant": {...}, "provenance": {...}}``.
A preset supplies defaults: a scenario's own ``controller`` (and ``plant``) entries win over it.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from neckreflex import _toml
from neckreflex.errors import InputError

NAMES = ("reference", "calibrated")
_TABLES = {"controller", "plant", "provenance"}


def preset_path(name: str) -> Path:
    if name not in NAMES:
        raise InputError(f"unknown preset {name!r}; allowed: {', '.join(NAMES)}")
    return Path(str(resources.files(__name__).joinpath(f"{name}.toml")))


def parse(text: str, origin: str) -> dict:
    """Parse and validate a preset TOML text (``origin`` names it in errors)."""
    where = f"preset {origin}"
    doc = _toml.parse(text, where)
    _toml.check_tables(doc, where, _TABLES)
    for t in sorted(_TABLES):
        _toml.table(doc, t, where)
    ctl = dict(doc.get("controller", {}))
    for k in ("mode", "a_min"):
        if k in ctl:
            raise _toml.error(where, "belongs to the scenario, not to a preset", table="controller", key=k)
    from neckreflex.control import ControllerConfig

    try:
        ControllerConfig.from_dict(ctl)
    except ValueError as exc:
        raise _toml.error(where, str(exc), table="controller") from None
    plant = dict(doc.get("plant", {}))
    if plant:
        check_plant_fields(plant, f"preset {origin}")
    prov = dict(doc.get("provenance", {}))
    return {"name": prov.get("name", origin), "controller": ctl, "plant": plant, "provenance": prov}


_CACHE: dict = {}


def _kind(path: Path) -> str:
    """What a path that is not a regular file is, in words."""
    import stat

    try:
        mode = path.stat().st_mode
    except OSError:
        return "a broken symbolic link" if path.is_symlink() else "not readable"
    for test, what in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return what
    return "not a regular file"


def load(name: str) -> dict:
    """The named preset: ``{"name", "controller", "plant", "provenance"}`` (a fresh copy)."""
    path = preset_path(name)
    if not path.is_file():
        if path.exists() or path.is_symlink():  # a folder, FIFO or device is never read; a dangling link
            raise InputError(f"preset {name!r}: {path} is not a regular file ({_kind(path)}); "
                             f"restore the preset file there (`neckreflex calibrate ... --write-preset` writes it)")
        raise InputError(f"preset {name!r}: {path} is missing (run `neckreflex calibrate ... --write-preset`)")
    key = (name, path.stat().st_mtime_ns)
    if key not in _CACHE:
        try:
            text = path.read_bytes().decode("utf-8")
        except UnicodeDecodeError as exc:
            raise InputError(f"preset {name!r}: {path} is not a UTF-8 text file (binary? byte {exc.start}); "
                             "restore the preset file (`neckreflex calibrate ... --write-preset` writes it)") from None
        except OSError as exc:
            raise InputError(f"preset {name!r}: {path}: {exc.strerror or exc}") from None
        p = parse(text, f"{name} ({path})")
        p["name"] = name
        _CACHE[key] = p
    p = _CACHE[key]
    return {k: (dict(v) if isinstance(v, dict) else v) for k, v in p.items()}


def plant_option_fields() -> tuple[str, ...]:
    """Field names of ``neckreflex.model.plant.PlantOptions``."""
    import dataclasses

    from neckreflex.model.plant import PlantOptions

    return tuple(f.name for f in dataclasses.fields(PlantOptions))


def check_plant_fields(plant: dict, where: str) -> None:
    have = plant_option_fields()
    for k in plant:
        if k not in have:
            raise InputError(f"{where}: plant.{k}: this plant has no option {k!r}; options: {', '.join(have)}")


def apply_preset(scenario: dict, preset: dict) -> dict:
    """A scenario dict with the preset's values under its own (the scenario's entries win)."""
    out = dict(scenario)
    out["controller"] = {**preset.get("controller", {}), **scenario.get("controller", {})}
    if preset.get("plant") or scenario.get("plant"):
        out["plant"] = {**preset.get("plant", {}), **scenario.get("plant", {})}
    return out


__all__ = ["NAMES", "load", "parse", "preset_path", "apply_preset", "plant_option_fields",
           "check_plant_fields"]
