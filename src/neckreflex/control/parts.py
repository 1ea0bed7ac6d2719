"""The 188 muscle parts (94 per side) and their tuning groups.

The table comes from the reference study's muscle list (Ólafsdóttir, Östh & Brolin, IRCOBI
2019, Tables I and AI), shipped as ``control/data/neck_muscles.csv``. It is the single source
of the part names and their order, shared by the controller and every plant:

* part ``j`` for ``j < 94`` is a **left** part, ``j >= 94`` the **right** part mirroring it:
  ``right_index = left_index + 94``;
* within a side, parts follow the table order, each muscle's parts numbered from 1;
* a part is named ``f"{muscle}_{k}_{side}"``, e.g. ``scalenus_medius_3_R``;
* the 16 groups are the 8 tuning-table muscles per side, group index
  ``g = tuning_row + 8 * side`` with side 0 = left, 1 = right; named ``f"{group}_{side}"``;
* group index 16 (``UNCONTROLLED``, name ``"uncontrolled"``) marks a part the controller never
  recruits: its activation stays 0 in every mode (no KF weight, no MLF, no tone floor).

Any other muscle set (an OpenSim model, a user's MuJoCo model) gets its own table from
``PartTable.from_groups(names, groups)``; every table is validated when it is built.
"""

from __future__ import annotations

import csv
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from neckreflex.errors import InputError

SIDES = ("L", "R")
#: Tuning groups in the order of the tuning table rows.
GROUPS = ("SCM", "STH", "LS", "Trap", "SCap", "SCerv", "CM-C4", "CM-C6")
#: Group index of parts the controller leaves at zero activation.
UNCONTROLLED = 2 * len(GROUPS)
UNCONTROLLED_NAME = "uncontrolled"
_REQUIRED = ("muscle", "elements_per_side", "parts_per_side", "pcsa_mm2", "tuning_group")


@dataclass(frozen=True)
class MuscleEntry:
    """One muscle entry of the table (per side)."""

    muscle: str
    elements_per_side: int
    parts_per_side: int
    pcsa_mm2: float
    origin: str
    insertion: str
    tuning_group: str


def group_names() -> tuple[str, ...]:
    """The 16 group names in group-index order (``"SCM_L"`` … ``"CM-C6_R"``)."""
    return tuple(f"{g}_{s}" for s in SIDES for g in GROUPS)


def parse_group(group, muscle: str = "?") -> int:
    """Group index (0..16) of ``"SCM_L"``-style name, ``"uncontrolled"`` or an int.

    Raises ``ValueError`` naming ``muscle`` for anything else."""
    if isinstance(group, (bool, np.bool_)):
        raise InputError(f"muscle {muscle!r}: group {group!r} is not a group name")
    if isinstance(group, (int, np.integer)):
        g = int(group)
        if not 0 <= g <= UNCONTROLLED:
            raise InputError(f"muscle {muscle!r}: group index {g} outside 0..{UNCONTROLLED} "
                             f"(0-15: {group_names()[0]}..{group_names()[-1]}, {UNCONTROLLED}: uncontrolled)")
        return g
    if not isinstance(group, str):
        raise InputError(f"muscle {muscle!r}: group {group!r} is not a group name")
    text = group.strip()
    if text.lower() == UNCONTROLLED_NAME:
        return UNCONTROLLED
    names = group_names()
    if text in names:
        return names.index(text)
    raise InputError(f"muscle {muscle!r}: unknown group {group!r}; expected one of "
                     f"{', '.join(names)} or {UNCONTROLLED_NAME!r}")


def _parse_side(side, muscle: str) -> int:
    if isinstance(side, str) and side.strip().upper() in SIDES:
        return SIDES.index(side.strip().upper())
    if isinstance(side, (int, np.integer)) and not isinstance(side, bool) and int(side) in (0, 1):
        return int(side)
    raise InputError(f"muscle {muscle!r}: side {side!r} must be 'L' or 'R' (or 0 left, 1 right)")


def _per_muscle(values, names: tuple[str, ...], what: str) -> list:
    """A sequence aligned with ``names`` or a mapping name -> value; every name must be present."""
    if isinstance(values, Mapping):
        missing = [m for m in names if m not in values]
        if missing:
            raise InputError(f"{what}: no entry for muscle(s) {missing[:5]}"
                             + (f" and {len(missing) - 5} more" if len(missing) > 5 else ""))
        extra = [k for k in values if k not in set(names)]
        if extra:
            raise InputError(f"{what}: entries for unknown muscle(s) {extra[:5]}")
        return [values[m] for m in names]
    if isinstance(values, (str, bytes)) or not isinstance(values, (Sequence, np.ndarray)):
        raise InputError(f"{what}: expected a sequence with one entry per muscle or a mapping "
                         f"muscle -> value, got {type(values).__name__}")
    values = list(values)
    if len(values) != len(names):
        raise InputError(f"{what}: {len(values)} entries for {len(names)} muscles")
    return values


@dataclass(frozen=True)
class PartTable:
    """Names, sides, muscles and groups of all parts, in the canonical order.

    Validated on construction (``ValueError`` naming the part): equal lengths, unique names,
    side 0 (left) or 1 (right) — or -1 (unspecified) for an uncontrolled part —, group index
    in 0..16 whose side (``g // 8``) matches the part's side, mirror indices in range.
    Build one for your own muscles with ``PartTable.from_groups``.
    """

    muscles: tuple[MuscleEntry, ...]
    names: tuple[str, ...]
    muscle_of_part: tuple[str, ...]
    side: np.ndarray  # (n,) int: 0 left, 1 right (-1: unspecified, uncontrolled parts only)
    group_index: np.ndarray  # (n,) int in [0, 16]; 16 = uncontrolled
    pcsa_m2: np.ndarray  # (n,) PCSA share of each part, m^2 (NaN: not given)
    mirror_index: np.ndarray  # (n,) index of the mirrored part (-1: none)

    def __post_init__(self):
        names = tuple(self.names)
        n = len(names)
        if n == 0:
            raise InputError("part table: no parts")
        dup = sorted({x for x in names if names.count(x) > 1}) if len(set(names)) != n else []
        if dup:
            raise InputError(f"part table: duplicate part name(s) {dup[:5]}")
        for field_name in ("muscle_of_part", "side", "group_index", "pcsa_m2", "mirror_index"):
            if len(getattr(self, field_name)) != n:
                raise InputError(f"part table: {field_name} has {len(getattr(self, field_name))} "
                                 f"entries for {n} parts")
        for field_name in ("side", "group_index", "mirror_index"):
            a = np.asarray(getattr(self, field_name))
            if a.dtype.kind not in "iu":
                raise InputError(f"part table: {field_name} must be integers, got dtype {a.dtype}")
        gi = np.asarray(self.group_index)
        side = np.asarray(self.side)
        for j in range(n):
            g, s = int(gi[j]), int(side[j])
            if not 0 <= g <= UNCONTROLLED:
                raise InputError(f"part {names[j]!r}: group index {g} outside 0..{UNCONTROLLED} "
                                 f"(0-7 left groups, 8-15 right groups, {UNCONTROLLED} uncontrolled)")
            if g == UNCONTROLLED:
                if s not in (-1, 0, 1):
                    raise InputError(f"part {names[j]!r}: side {s} must be 0 (left), 1 (right) or -1")
            elif s not in (0, 1):
                raise InputError(f"part {names[j]!r}: side {s} must be 0 (left) or 1 (right)")
            elif g // len(GROUPS) != s:
                raise InputError(f"part {names[j]!r}: group {group_names()[g]} is a "
                                 f"{'right' if g // len(GROUPS) else 'left'} group but the part "
                                 f"is on the {'right' if s else 'left'} side")
        mi = np.asarray(self.mirror_index)
        if np.any((mi < -1) | (mi >= n)):
            j = int(np.flatnonzero((mi < -1) | (mi >= n))[0])
            raise InputError(f"part {names[j]!r}: mirror index {int(mi[j])} outside -1..{n - 1}")

    @classmethod
    def from_groups(cls, names, groups, *, sides=None, pcsa_m2=None, muscles=None,
                    warn_empty: bool = True, _stacklevel: int = 2) -> "PartTable":
        """A validated table for any muscle set, one part per name.

        Parameters
        ----------
        names: the part (muscle) names, in the order the plant reports lengths and takes
            activations.
        groups: per name, ``"SCM_L"``-style group name (``group_names()``), ``"uncontrolled"``
            or an index 0..16 — as a sequence aligned with ``names`` or a mapping name -> group.
        sides: optional ``'L'``/``'R'`` per name (sequence or mapping); when given, each muscle's
            side must match its group's side (``ValueError`` naming the muscle otherwise).
            Without it the side is the group's side (unspecified, -1, for uncontrolled parts).
        pcsa_m2: optional PCSA per part, m² (not used by the controller).
        muscles: optional muscle name per part (default: the part name).

        Warns (``UserWarning``) for each of the 16 groups that no part belongs to.
        """
        names = tuple(str(x) for x in names)
        if not names:
            raise InputError("names: empty muscle list")
        gvals = _per_muscle(groups, names, "groups")
        gi = np.array([parse_group(g, m) for g, m in zip(gvals, names)], dtype=int)
        if sides is None:
            side = np.where(gi == UNCONTROLLED, -1, gi // len(GROUPS))
        else:
            svals = _per_muscle(sides, names, "sides")
            side = np.array([_parse_side(s, m) for s, m in zip(svals, names)], dtype=int)
            for j, m in enumerate(names):
                g = int(gi[j])
                if g != UNCONTROLLED and g // len(GROUPS) != side[j]:
                    raise InputError(
                        f"muscle {m!r}: side {SIDES[side[j]]} does not match group "
                        f"{group_names()[g]} (a {'right' if g // len(GROUPS) else 'left'} group)")
        pc = np.full(len(names), np.nan) if pcsa_m2 is None else np.array(
            _per_muscle(pcsa_m2, names, "pcsa_m2"), dtype=float)
        mus = names if muscles is None else tuple(str(x) for x in _per_muscle(muscles, names, "muscles"))
        table = cls(muscles=(), names=names, muscle_of_part=mus, side=side, group_index=gi,
                    pcsa_m2=pc, mirror_index=np.full(len(names), -1, dtype=int))
        if warn_empty:
            empty = table.empty_groups()
            if empty:
                warnings.warn(f"part table: no muscle in group(s) {', '.join(empty)}; their "
                              f"tuning weights recruit nothing", UserWarning, stacklevel=_stacklevel)
        return table

    @classmethod
    def from_csv(cls, path, **kw) -> "PartTable":
        """``from_groups`` from a CSV with columns ``muscle,group`` (and optional ``side``);
        lines starting with ``#`` are comments."""
        text = Path(path).read_text()
        lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
        rows = list(csv.DictReader(lines))
        if not rows or "muscle" not in rows[0] or "group" not in rows[0]:
            raise InputError(f"{path}: expected columns 'muscle,group' (optional 'side')")
        names = [r["muscle"].strip() for r in rows]
        groups = [r["group"].strip() for r in rows]
        sides = [r["side"].strip() for r in rows] if "side" in rows[0] else None
        kw.setdefault("_stacklevel", 3)
        return cls.from_groups(names, groups, sides=sides, **kw)

    def empty_groups(self) -> tuple[str, ...]:
        """Names of the 16 groups that no part belongs to."""
        used = set(int(g) for g in self.group_index)
        return tuple(n for g, n in enumerate(group_names()) if g not in used)

    @property
    def controlled(self) -> np.ndarray:
        """(n,) bool: False for parts in the uncontrolled group."""
        return np.asarray(self.group_index) != UNCONTROLLED

    @property
    def n_parts(self) -> int:
        return len(self.names)

    @property
    def n_per_side(self) -> int:
        return len(self.names) // 2

    @property
    def group_names(self) -> tuple[str, ...]:
        return group_names()

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"unknown muscle part {name!r}") from None

    def parts_of_muscle(self, muscle: str, side: str) -> np.ndarray:
        """Indices of the parts of ``muscle`` on ``side`` ('L' or 'R')."""
        if side not in SIDES:
            raise InputError(f"side must be 'L' or 'R', got {side!r}")
        s = SIDES.index(side)
        idx = [j for j, m in enumerate(self.muscle_of_part) if m == muscle and self.side[j] == s]
        if not idx:
            raise KeyError(f"unknown muscle {muscle!r}")
        return np.array(idx, dtype=int)


def read_muscle_table(path: str | Path | None = None) -> tuple[MuscleEntry, ...]:
    """Read a muscle table CSV (default: the shipped reference table)."""
    if path is None:
        text = resources.files("neckreflex.control").joinpath("data/neck_muscles.csv").read_text()
        source = "neck_muscles.csv (shipped)"
    else:
        text = Path(path).read_text()
        source = str(path)
    rows = list(csv.DictReader(text.splitlines()))
    if not rows:
        raise InputError(f"{source}: no rows")
    missing = [c for c in _REQUIRED if c not in rows[0]]
    if missing:
        raise InputError(f"{source}: missing columns {missing}")
    out = []
    for i, r in enumerate(rows, start=2):
        try:
            e = MuscleEntry(
                muscle=r["muscle"].strip(),
                elements_per_side=int(r["elements_per_side"]),
                parts_per_side=int(r["parts_per_side"]),
                pcsa_mm2=float(r["pcsa_mm2"]),
                origin=r.get("origin", "").strip(),
                insertion=r.get("insertion", "").strip(),
                tuning_group=r["tuning_group"].strip(),
            )
        except (TypeError, ValueError) as exc:
            raise InputError(f"{source} line {i}: {exc}") from None
        if e.parts_per_side < 1 or e.elements_per_side < e.parts_per_side:
            raise InputError(f"{source} line {i}: bad part/element counts for {e.muscle}")
        if not e.pcsa_mm2 > 0:
            raise InputError(f"{source} line {i}: pcsa_mm2 must be > 0, got {e.pcsa_mm2}")
        if e.tuning_group not in GROUPS:
            raise InputError(
                f"{source} line {i}: tuning_group {e.tuning_group!r} not one of {GROUPS}"
            )
        out.append(e)
    return tuple(out)


def build_part_table(muscles: tuple[MuscleEntry, ...]) -> PartTable:
    names, muscle_of, side, group, pcsa = [], [], [], [], []
    for s, sname in enumerate(SIDES):
        for e in muscles:
            for k in range(1, e.parts_per_side + 1):
                names.append(f"{e.muscle}_{k}_{sname}")
                muscle_of.append(e.muscle)
                side.append(s)
                group.append(GROUPS.index(e.tuning_group) + len(GROUPS) * s)
                pcsa.append(e.pcsa_mm2 * 1e-6 / e.parts_per_side)
    n = len(names)
    half = n // 2
    mirror = np.concatenate([np.arange(half, n), np.arange(0, half)])
    return PartTable(
        muscles=muscles,
        names=tuple(names),
        muscle_of_part=tuple(muscle_of),
        side=np.array(side, dtype=int),
        group_index=np.array(group, dtype=int),
        pcsa_m2=np.array(pcsa, dtype=float),
        mirror_index=mirror,
    )


_DEFAULT: PartTable | None = None


def default_parts() -> PartTable:
    """The reference study's 188 parts (cached)."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = build_part_table(read_muscle_table())
    return _DEFAULT
