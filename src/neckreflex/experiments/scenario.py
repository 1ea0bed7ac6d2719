"""What to run, as plain validated data: a sweep is a list of :class:`Scenario` records."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

from neckreflex import _toml
from neckreflex.control.config import MODES
from neckreflex.errors import InputError
from neckreflex.presets import NAMES as PRESET_NAMES

POSTURES = ("lying", "upright")
#: a_min by posture (SPEC §3.3): 0.03 lying with the head supported, 0.05 sitting/upright.
A_MIN_DEFAULT = {"lying": 0.03, "upright": 0.05}
#: Head support before onset (s): a lying subject's head rests on a support that vanishes at
#: t = 0; an upright subject has none.
SUPPORT_DEFAULT_S = {"lying": 0.1, "upright": 0.0}


@dataclass(frozen=True)
class Scenario:
    """One simulation.

    ``direction_deg`` is the loading direction φ_load (0° anterior, +90° right): for a lying
    head drop the 1 g field points that way; for upright and pulse runs it only orients the
    local x′ axis of the outputs. ``pulse_file`` (CSV ``time_s,ax,ay,az`` of T1 acceleration
    in J211, m/s², optionally ``wx,wy,wz``: T1's angular velocity, which makes the acceleration
    T1-frame readings and turns gravity with T1) replaces the transverse gravity; upright
    posture then adds 1 g downward, lying posture adds no gravity. ``controller`` holds overrides for
    :class:`neckreflex.control.ControllerConfig` (gains, delays, ``tuning_csv`` …); ``plant``
    the fields of :class:`neckreflex.model.plant.PlantOptions` (dissipation, ``fmax_scale``).
    """

    name: str = "run"
    mode: str = "KMLF"
    direction_deg: float = 0.0
    posture: str = "lying"
    duration_s: float = 0.4
    dt_s: float = 5e-4
    record_dt_s: float = 1e-3
    a_min: float | None = None
    support_s: float | None = None
    pulse_file: str | None = None
    controller: dict = field(default_factory=dict)
    plant: dict = field(default_factory=dict)
    preset: str = "reference"  # named parameter set under ``controller`` (neckreflex.presets)

    def __post_init__(self) -> None:
        def bad(name, value, allowed):
            raise InputError(f"scenario field {name!r} = {value!r}: must be {allowed}")

        check_field_types(self.__dict__, bad)
        if self.mode not in MODES:
            bad("mode", self.mode, f"one of {', '.join(MODES)}")
        if self.posture not in POSTURES:
            bad("posture", self.posture, f"one of {', '.join(POSTURES)}")
        if not (isinstance(self.direction_deg, (int, float)) and math.isfinite(self.direction_deg)):
            bad("direction_deg", self.direction_deg, "a finite number of degrees")
        if not (-360.0 <= self.direction_deg <= 360.0):
            bad("direction_deg", self.direction_deg, "in [-360, 360] degrees")
        if not (math.isfinite(self.duration_s) and 0 < self.duration_s <= 60):
            bad("duration_s", self.duration_s, "in (0, 60] s")
        if not (math.isfinite(self.dt_s) and 1e-5 <= self.dt_s <= 2e-3):
            bad("dt_s", self.dt_s, "in [1e-5, 2e-3] s")
        if not (math.isfinite(self.record_dt_s) and 0 < self.record_dt_s <= 0.1):
            bad("record_dt_s", self.record_dt_s, "in [dt_s, 0.1] s")
        if self.record_dt_s < self.dt_s or not is_multiple(self.record_dt_s, self.dt_s):  # dt's rule first
            bad("dt_s", self.dt_s, _dt_rule(self.dt_s, self.record_dt_s, self.controller))
        if not is_multiple(self.duration_s, self.dt_s):
            n = math.floor(self.duration_s / self.dt_s)
            near = [t for t in (_fmt(k * self.dt_s) for k in sorted({max(n, 1), n + 1}))
                    if is_multiple(float(t), self.dt_s)]  # only suggestions that pass this very check
            bad("duration_s", self.duration_s, f"a whole multiple of dt_s = {self.dt_s:g} s"
                + (" (e.g. " + " or ".join(near) + ")" if near else ""))
        if self.a_min is not None and not (0 <= self.a_min < 1):
            bad("a_min", self.a_min, "in [0, 1)")
        if self.support_s is not None and not (math.isfinite(self.support_s) and 0 <= self.support_s <= 5):
            bad("support_s", self.support_s, "in [0, 5] s")
        if not is_multiple(self.support_effective_s, self.dt_s):
            bad("support_s", self.support_effective_s, f"a whole multiple of dt_s = {self.dt_s:g} s")
        if not isinstance(self.controller, dict):
            bad("controller", self.controller, "a table of controller settings")
        if not isinstance(self.plant, dict):
            bad("plant", self.plant, "a table of plant options")
        if self.preset not in PRESET_NAMES:
            bad("preset", self.preset, " or ".join(repr(n) for n in PRESET_NAMES))
        if not self.name or any(c in self.name for c in "/\\"):
            bad("name", self.name, "a non-empty name without path separators")

    @property
    def a_min_effective(self) -> float:
        return A_MIN_DEFAULT[self.posture] if self.a_min is None else float(self.a_min)

    @property
    def support_effective_s(self) -> float:
        if self.support_s is not None:
            return float(self.support_s)
        if self.pulse_file is not None:
            return 0.0
        return SUPPORT_DEFAULT_S[self.posture]

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "Scenario":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise InputError(f"unknown scenario field(s) {unknown}; allowed: {sorted(known)}")
        return cls(**d)


#: allowed types of each scenario field (booleans are not numbers)
_FIELD_TYPES = {
    "name": ((str,), "a text"),
    "mode": ((str,), f"one of {', '.join(MODES)}"),
    "direction_deg": ((int, float), "a number of degrees"),
    "posture": ((str,), f"one of {', '.join(POSTURES)}"),
    "duration_s": ((int, float), "a number of seconds"),
    "dt_s": ((int, float), "a number of seconds"),
    "record_dt_s": ((int, float), "a number of seconds"),
    "a_min": ((int, float, type(None)), "a number in [0, 1)"),
    "support_s": ((int, float, type(None)), "a number of seconds"),
    "pulse_file": ((str, type(None)), "a file path (text)"),
    "controller": ((dict,), "a table of controller settings"),
    "plant": ((dict,), "a table of plant options"),
}


def check_field_types(d: dict, bad=None) -> None:
    """Raise ``ValueError`` naming the first field of ``d`` whose value has the wrong type."""
    for name, v in d.items():
        if name not in _FIELD_TYPES:
            continue
        types, what = _FIELD_TYPES[name]
        if isinstance(v, bool) or not isinstance(v, types):
            if bad is not None:
                bad(name, v, what)
            raise InputError(f"scenario field {name!r} = {v!r}: must be {what}")


def _fmt(x: float) -> str:
    """The shortest of 6 to 12 significant digits that reads back as ``x`` to 1e-12."""
    for digits in (6, 9, 12):
        t = f"{x:.{digits}g}"
        if abs(float(t) - x) <= 1e-12 * abs(x):
            return t
    return repr(x)


def _dt_rule(dt: float, record_dt: float, controller: dict) -> str:
    """The rule dt breaks when it does not divide the recording interval, with time steps that
    keep it: dividing the recording interval and the controller's delays (the defaults unless
    the scenario sets them; a preset's own delays are checked later, with the controller)."""
    delays = {k: controller.get(k, v) for k, v in (("delay_K_s", 0.020), ("delay_ML_s", 0.010))}
    delays = {k: v for k, v in delays.items() if isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0}
    ok = []
    for k in range(1, 10001):  # record_dt / k: the time steps that divide the recording interval
        c = record_dt / k
        if c < 1e-5:
            break
        t = f"{c:.6g}"  # exact short decimals only (not 1/3 ms)
        if abs(float(t) - c) <= 1e-12 * c and c <= 2e-3 and is_multiple(record_dt, float(t)) and all(is_multiple(v, float(t)) for v in delays.values()):
            ok.append((float(t), t))
    below = [t for c, t in ok if c < dt][:1]
    above = [t for c, t in ok if c > dt][-1:]
    eg = " or ".join(above + below)
    return (f"a time step that divides the recording interval record_dt_s = {record_dt:g} s and the controller "
            "delays (" + ", ".join(f"{k} {v:g} s" for k, v in delays.items()) + "): each must be a whole "
            "multiple of dt_s" + (f" (e.g. dt_s = {eg})" if eg else ""))


def is_multiple(x: float, dt: float, rel: float = 1e-9) -> bool:
    """Is ``x`` a whole multiple of ``dt`` (within round-off)?"""
    n = round(x / dt)
    return abs(x - n * dt) <= rel * max(abs(x), dt)


def read_config_toml(path: str | Path) -> tuple[dict, dict]:
    """Read a run configuration TOML: ``[scenario]``, ``[controller]`` and ``[plant]`` tables.

    Returns (scenario_overrides, controller_overrides); a ``[plant]`` table goes into the
    scenario overrides as ``"plant"``. Validation happens when they are applied. Errors name
    the file.
    """
    path = Path(path)
    origin = f"config file {path}"
    doc = _toml.read(path, origin)
    doc.pop("provenance", None)  # a preset file (e.g. calibrate's calibrated.toml) may be used as a config
    _toml.check_tables(doc, origin, ("scenario", "controller", "plant"), file=str(path))
    scn, ctl, plant = (_toml.table(doc, t, origin, file=str(path)) for t in ("scenario", "controller", "plant"))
    try:
        check_field_types(scn)
    except ValueError as exc:
        raise _toml.error(origin, f"table: {exc}", table="scenario", file=str(path)) from None
    from neckreflex.control import ControllerConfig

    try:  # every given field's type and range, with the file's name
        ControllerConfig.from_dict(ctl)
    except ValueError as exc:
        raise _toml.error(origin, str(exc), table="controller", file=str(path)) from None
    if isinstance(scn.get("pulse_file"), str) and not Path(scn["pulse_file"]).is_absolute():
        scn = dict(scn, pulse_file=str((path.parent / scn["pulse_file"]).resolve()))  # as tuning_csv
    if plant:
        from neckreflex.model.plant import PlantOptions

        try:
            PlantOptions.from_dict(plant)
        except ValueError as exc:
            raise _toml.error(origin, str(exc), table="plant", file=str(path)) from None
        scn = {**scn, "plant": {**scn.get("plant", {}), **plant}}
    if ctl.get("tuning_csv") is not None:
        tp = Path(ctl["tuning_csv"])
        if not tp.is_absolute():
            tp = (path.parent / tp).resolve()
        from neckreflex.control.tuning import not_a_file

        problem = not_a_file(tp)
        if problem:  # never opened: a FIFO or a device would be read forever
            why = (f"file {tp} not found (relative paths are read from the config file's folder)"
                   if problem == "not found" else f"{tp} is {problem}, not a regular file; give a CSV file")
            raise _toml.error(origin, why, table="controller", key="tuning_csv", value=ctl["tuning_csv"],
                              file=str(path))
        ctl = dict(ctl, tuning_csv=str(tp))
    return dict(scn), dict(ctl)
