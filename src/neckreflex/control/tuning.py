"""EMG spatial tuning tables: w_i(alpha) for the 16 tuning groups.

A tuning table gives, for each of the 8 left tuning muscles (``parts.GROUPS``), the EMG level
(fraction of MVC) at the 8 perturbation directions 0, ±45, ±90, ±135, 180 deg (SPEC §1: the
perturbation direction alpha = phi_load + 180 deg, 0 deg anterior, +90 deg right).

* **Weights**: ``w_i(alpha) = pattern_i(alpha) / normaliser`` with the normaliser defaulting to
  0.886, the largest value of the reference table (semispinalis capitis), so that the most
  recruited group reaches w = 1.
* **Interpolation**: piecewise linear in alpha between the tabulated directions, periodic over
  360 deg (180 and -180 are the same direction).
* **Mirroring**: the table holds left muscles; the right group uses ``w_R(alpha) = w_L(-alpha)``.
  Because the 8 directions are symmetric about 0, mirroring the interpolant is exact.
* **Group order**: 8 left groups in ``GROUPS`` order, then the 8 right ones (group index
  ``g = row + 8*side``, as in ``parts``).

The shipped default table (``control/data/tuning_patterns_left.csv``) is **reconstructed, not
measured** (von Mises shapes fitted to what Ólafsdóttir et al., Spine 2015 published); it carries
``reconstructed = True`` and an ``origin`` string saying so. Users may load their own table.
"""

from __future__ import annotations

import csv
import math
from importlib import resources
from pathlib import Path

import numpy as np

from neckreflex._numba import jitable
from neckreflex.control.parts import GROUPS, UNCONTROLLED, PartTable, default_parts

#: The tabulated perturbation directions, in the order the shipped CSV lists them.
DIRECTIONS_DEG = (0, 45, 90, 135, 180, -135, -90, -45)
#: The reference table's maximum (semispinalis capitis, 180 deg / -135 deg).
DEFAULT_NORMALISER = 0.886
DEFAULT_ORIGIN = (
    "RECONSTRUCTED, not measured: von Mises shapes built on the published preferred directions "
    "and relative levels (Olafsdottir et al., Spine 2015); see control/data/"
    "tuning_pattern_parameters.csv"
)

# Interpolation grid: -180, -135, ..., 180 (9 nodes; the first and last are the same direction).
_GRID = np.arange(-180.0, 180.0 + 1e-9, 45.0)


@jitable
def wrap_deg(angle_deg: float) -> float:
    """Wrap an angle in degrees to (-180, 180] (the reference's, and compiled in the batched
    controller: ``neckreflex._numba.jitable``)."""
    y = math.fmod(angle_deg + 180.0, 360.0)
    if y < 0.0:
        y += 360.0
    y -= 180.0
    return 180.0 if y == -180.0 else y


@jitable
def locate_deg(alpha_deg: float) -> tuple[int, float]:
    """The tuning lookup: interval index on the 45° grid from −180° and the fraction within it
    (periodic; :meth:`TuningTable.locate`, and compiled in the batched controller)."""
    p = math.fmod(alpha_deg + 180.0, 360.0)
    if p < 0.0:
        p += 360.0
    p /= 45.0
    i = int(p)
    if i > 7:
        i = 7
    return i, p - i


def _parse_direction(text: str, source: str) -> int:
    try:
        v = float(text)
    except ValueError:
        raise ValueError(
            f"{source}: header column {text!r} is not a direction in degrees "
            f"(expected the 8 directions {list(DIRECTIONS_DEG)})"
        ) from None
    if not math.isfinite(v) or v != round(v):
        raise ValueError(f"{source}: header column {text!r} is not one of {list(DIRECTIONS_DEG)}")
    d = int(round(wrap_deg(v)))
    if d not in DIRECTIONS_DEG or abs(v) > 180:
        raise ValueError(f"{source}: header column {text!r} is not one of {list(DIRECTIONS_DEG)}")
    return d


def not_a_file(path: str | Path) -> str | None:
    """None for a regular file (or a link to one); else what the path is, in words ("not found",
    "a folder", "a FIFO (named pipe)", "a character device", ...): checked before reading, so a
    FIFO or a device is never opened."""
    import stat

    p = Path(path)
    try:
        mode = p.stat().st_mode
    except FileNotFoundError:
        return "a broken symbolic link" if p.is_symlink() else "not found"
    except OSError as exc:
        return f"not readable ({exc.strerror or exc})"
    for test, what in ((stat.S_ISREG, None), (stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return what
    return "not a regular file"


def read_tuning_csv(text: str, source: str) -> np.ndarray:
    """Parse a tuning CSV; return an (8 groups, 9 grid nodes) array of patterns (MVC fractions).

    The grid nodes are -180, -135, ..., 180 deg (node 0 == node 8). Any malformed content raises
    ``ValueError`` naming ``source``, the line/column and the problem.
    """
    reader = csv.reader(text.splitlines())
    numbered = [(reader.line_num, r) for r in reader if any(c.strip() for c in r)]  # blank lines skipped
    rows = [r for _, r in numbered]
    if not rows:
        raise ValueError(f"{source}: empty tuning table (expected header 'muscle,0,45,...')")
    header = [c.strip() for c in rows[0]]
    if header[0].lower() != "muscle":
        raise ValueError(f"{source} line 1: first header column must be 'muscle', got {header[0]!r}")
    dirs = [_parse_direction(c, source) for c in header[1:]]
    dup = sorted({d for d in dirs if dirs.count(d) > 1})
    if dup:
        raise ValueError(f"{source} line 1: duplicate direction column(s) {dup}")
    missing = [d for d in DIRECTIONS_DEG if d not in dirs]
    if missing:
        raise ValueError(f"{source} line 1: missing direction column(s) {missing}")
    out = np.full((len(GROUPS), 9), np.nan)
    seen: dict[str, int] = {}
    for lineno, r in numbered[1:]:  # line numbers of the file, blank lines counted
        cells = [c.strip() for c in r]
        if len(cells) != len(header):
            raise ValueError(
                f"{source} line {lineno}: {len(cells)} columns, the header has {len(header)}"
            )
        g = cells[0]
        if g not in GROUPS:
            raise ValueError(f"{source} line {lineno}: unknown muscle group {g!r}, expected one of {GROUPS}")
        if g in seen:
            raise ValueError(f"{source} line {lineno}: duplicate muscle group {g!r} (first on line {seen[g]})")
        seen[g] = lineno
        gi = GROUPS.index(g)
        for col, (d, c) in enumerate(zip(dirs, cells[1:]), start=2):
            where = f"{source} line {lineno} ({g}), column {col} (direction {d} deg)"
            try:
                v = float(c)
            except ValueError:
                raise ValueError(f"{where}: value {c!r} is not numeric") from None
            if math.isnan(v):
                raise ValueError(f"{where}: value is NaN")
            if not math.isfinite(v):
                raise ValueError(f"{where}: value {c!r} is not finite")
            if v < 0.0:
                raise ValueError(f"{where}: value {v} is negative (fractions of MVC must be in [0, 1])")
            if v > 1.0:
                raise ValueError(f"{where}: value {v} exceeds 1 (fractions of MVC must be in [0, 1])")
            k = int(round((d + 180) / 45))  # -180 never appears: 180 -> node 8
            out[gi, k] = v
    missing_g = [g for g in GROUPS if g not in seen]
    if missing_g:
        raise ValueError(f"{source}: missing muscle group row(s) {missing_g}")
    if not np.any(out[:, 1:] > 0.0):
        raise ValueError(f"{source}: every value is 0: no muscle would ever be recruited, not even the "
                         "resting tone (a_min x w); give the EMG levels (fractions of MVC)")
    out[:, 0] = out[:, 8]
    return out


#: the largest tuning weight w = pattern / tuning_normaliser must lie in this range: the reference
#: maps the table maximum to w = 1 (0.886 / 0.886); outside it the weights are absurd (every
#: excitation saturated, or none above zero)
WEIGHT_RANGE = (1e-3, 1e3)


class TuningTable:
    """Spatial tuning weights w_i(alpha) of the 16 groups (8 left, then 8 right).

    Parameters
    ----------
    patterns_left:
        (8, 9) EMG levels (MVC fractions) of the left groups (``GROUPS`` order) at the grid
        -180, -135, ..., 180 deg (first and last columns equal). Usually built by ``load``.
    normaliser:
        divisor turning patterns into weights (default 0.886, the reference maximum).
    origin, reconstructed:
        provenance label; the shipped table says RECONSTRUCTED.
    """

    def __init__(
        self,
        patterns_left: np.ndarray,
        normaliser: float = DEFAULT_NORMALISER,
        origin: str = "user",
        reconstructed: bool = False,
        source: str = "<array>",
    ):
        p = np.array(patterns_left, dtype=float)
        if p.shape != (len(GROUPS), 9):
            raise ValueError(f"patterns_left must have shape (8, 9), got {p.shape}")
        if not np.all(np.isfinite(p)) or np.any(p < 0) or np.any(p > 1):
            raise ValueError("patterns_left must be finite fractions of MVC in [0, 1]")
        if p[:, 0].tolist() != p[:, 8].tolist():
            raise ValueError("patterns_left columns -180 and 180 deg must be equal")
        normaliser = float(normaliser)
        if not (math.isfinite(normaliser) and normaliser > 0):
            raise ValueError(f"normaliser must be a finite number > 0, got {normaliser}")
        self.patterns_left = p
        self.normaliser = normaliser
        self.origin = origin
        self.reconstructed = bool(reconstructed)
        self.source = source
        wl = p / normaliser
        wr = wl[:, ::-1]  # w_R(g_k) = w_L(-g_k) = w_L(g_{8-k}) on the symmetric grid
        w = np.vstack([wl, wr])  # (16, 9)
        # Transposed, contiguous node values and per-interval slopes for fast interpolation.
        self._nodes = np.ascontiguousarray(w.T)  # (9, 16)
        self._slopes = np.ascontiguousarray(np.diff(w, axis=1).T)  # (8, 16)

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path | None = None, normaliser: float = DEFAULT_NORMALISER) -> "TuningTable":
        """Load a CSV table (``None``: the shipped, reconstructed default)."""
        if path is None:
            text = resources.files("neckreflex.control").joinpath("data/tuning_patterns_left.csv").read_text()
            source = "tuning_patterns_left.csv (shipped)"
            return cls(read_tuning_csv(text, source), normaliser, DEFAULT_ORIGIN, True, source)
        problem = not_a_file(path)
        if problem:  # a FIFO or /dev/zero would be read forever; a folder is no table
            raise ValueError(f"tuning table {path}: " + (problem if problem == "not found" else
                             f"{problem}, not a regular file; give a CSV file"))
        text = Path(path).read_text()
        return cls(read_tuning_csv(text, str(path)), normaliser, f"user table {path}", False, str(path))

    @classmethod
    def default(cls) -> "TuningTable":
        return cls.load(None)

    def check_weights(self) -> None:
        """Raise ``ValueError`` (naming ``tuning_normaliser``) when the largest weight is outside
        :data:`WEIGHT_RANGE`: what the command line refuses as absurd input (library use may
        build such tables on purpose, e.g. to switch the synergy off)."""
        p_max = float(self.patterns_left.max())
        w_max = p_max / self.normaliser
        if p_max > 0 and not (math.isfinite(w_max) and WEIGHT_RANGE[0] <= w_max <= WEIGHT_RANGE[1]):
            raise ValueError(
                f"tuning_normaliser = {self.normaliser:g} makes the largest tuning weight {w_max:.3g} (the "
                f"table's maximum {p_max:g} / {self.normaliser:g}); allowed: a largest weight in "
                f"[{WEIGHT_RANGE[0]:g}, {WEIGHT_RANGE[1]:g}] (the reference maps its maximum to 1)")

    # -- lookup --------------------------------------------------------------------------------
    @property
    def group_names(self) -> tuple[str, ...]:
        return tuple(f"{g}_{s}" for s in ("L", "R") for g in GROUPS)

    @property
    def label(self) -> str:
        """Short provenance label for plots and reports."""
        return "reconstructed tuning table" if self.reconstructed else f"tuning table: {self.origin}"

    def pattern_left(self, group: str, direction_deg: float) -> float:
        """Tabulated/interpolated EMG level (MVC fraction) of a left group."""
        return float(self.weights(direction_deg)[GROUPS.index(group)] * self.normaliser)

    def weights(self, alpha_deg) -> np.ndarray:
        """w(alpha) for the 16 groups: shape (16,) for a scalar, (..., 16) for an array."""
        a = np.asarray(alpha_deg, dtype=float)
        if not np.all(np.isfinite(a)):
            raise ValueError("alpha_deg must be finite")
        p = np.mod(a + 180.0, 360.0) / 45.0
        i = np.minimum(np.floor(p).astype(int), 7)
        f = (p - i)[..., None]
        return self._nodes[i] + f * self._slopes[i]

    #: ``locate(alpha_deg) -> (i, f)``: interval index on the 45° grid from −180° and the
    #: fraction within it (periodic): :func:`locate_deg` itself (no call layer in the step)
    locate = staticmethod(locate_deg)

    def weights_into(self, alpha_deg: float, out: np.ndarray) -> np.ndarray:
        """Fast scalar version of ``weights`` writing into ``out`` (16,)."""
        i, f = self.locate(alpha_deg)
        np.multiply(self._slopes[i], f, out=out)
        np.add(out, self._nodes[i], out=out)
        return out

    def part_tables(self, parts: PartTable | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(9, n) node weights and (8, n) slopes expanded to the parts via ``group_index``."""
        parts = parts or default_parts()
        gi = np.asarray(parts.group_index)
        assert self._nodes.shape[1] == UNCONTROLLED  # column 16 added here: zero weight
        nodes = np.hstack([self._nodes, np.zeros((self._nodes.shape[0], 1))])
        slopes = np.hstack([self._slopes, np.zeros((self._slopes.shape[0], 1))])
        return np.ascontiguousarray(nodes[:, gi]), np.ascontiguousarray(slopes[:, gi])

    def part_weights(self, alpha_deg, parts: PartTable | None = None) -> np.ndarray:
        """w(alpha) of every part (its group's weight): (n_parts,) or (..., n_parts)."""
        parts = parts or default_parts()
        w = self.weights(alpha_deg)
        w = np.concatenate([w, np.zeros(w.shape[:-1] + (1,))], axis=-1)  # UNCONTROLLED: 0
        return w[..., np.asarray(parts.group_index)]

    def part_weights_into(self, alpha_deg: float, nodes: np.ndarray, slopes: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Fast scalar part weights from tables returned by ``part_tables``."""
        i, f = self.locate(alpha_deg)
        np.multiply(slopes[i], f, out=out)
        np.add(out, nodes[i], out=out)
        return out

    def __repr__(self) -> str:
        return f"TuningTable(source={self.source!r}, reconstructed={self.reconstructed}, normaliser={self.normaliser})"
