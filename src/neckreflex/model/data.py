"""Runtime loader for the packaged head-neck model data (``neckreflex/model/data/*.csv``).

The data are derived from the HYOID model (MIT; see ``data/LICENSE-HYOID.txt``) by
``tools/regenerate_model_data.py``; this module reads ONLY the packaged files (via
:mod:`importlib.resources`), never the HYOID source.

Frames and units: every vector is in the HYOID/OpenSim frame of the body it belongs to,
X anterior, Y superior, Z right; SI units (m, kg, kg m^2, N, N m/rad, N m s/rad, rad). At the
neutral pose all body frames are parallel (HYOID's offsets carry no rotation).

API::

    from neckreflex.model.data import load_model_data
    md = load_model_data()              # cached; load_model_data(folder) reads another copy
    md.body_names                       # ('torso', 'C7', ..., 'C1', 'skull'), parents first
    b = md.bodies["C4"]                 # Body: parent, mass, com (3,), inertia (3,3) about com
    j = md.joints["C4_C5"]              # Joint: parent 'C5', child 'C4'
    j.parent_pos, j.child_pos           # joint centre in the parent frame / in the child frame
                                        # (the child body's origin sits at parent_pos - child_pos
                                        #  in the parent frame at neutral)
    j.axes                              # (3,3) unit axes in order (fe, lb, ar) = (Z, X, Y)
    j.q0, j.k, j.c, j.rom_neg, j.rom_pos   # (3,) each, order (fe, lb, ar); signs: +fe =
                                        # extension, +lb = right bending, +ar = left rotation
    md.sites["head_cg"].body, .pos      # named points (head_cg, T1_centre, C7_spinous,
                                        # sternal_notch, hyoid, C1_centre..C7_centre, landmarks)
    p = md.parts[j]                     # MusclePart, j in the order of control.parts (188)
    p.elements                          # tuple of PathElement in series, caudal first:
                                        # 1 for most parts; sternohyoid/sternothyroid: sternum ->
                                        # hyoid (C4), hyoid -> mandible; omohyoid: scapula ->
                                        # intermediate tendon (both torso: constant length),
                                        # -> hyoid (C4), hyoid -> mandible. Consecutive elements
                                        # share their meeting point; all share the activation.
    e.bodies, e.points                  # tuple[str] and (n,3) path points, caudal end first
    p.fmax_N, p.pcsa_m2, p.path_kept    # F_max (HYOID's forces, SPEC 2.2), PCSA share; HYOID path unchanged?
    p.fmax_pcsa_N, p.fmax_source        # the reference study's PCSA share x 0.5 MPa; where fmax_N came from
    md.part_index("scalenus_medius_3_R")
    md.meshes                           # MeshRef: HYOID mesh file and its pose in its body
    md.body_origin_neutral()            # dict body -> (3,) origin in the torso frame, neutral
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

__all__ = [
    "Body",
    "Joint",
    "Site",
    "PathElement",
    "MusclePart",
    "MeshRef",
    "ModelData",
    "load_model_data",
    "read_table",
]

AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


@dataclass(frozen=True)
class Body:
    name: str
    parent: str  # 'world' for the torso
    mass: float
    com: np.ndarray  # (3,)
    inertia: np.ndarray  # (3,3) about the com, body axes
    meshes: tuple[str, ...]
    source: str


@dataclass(frozen=True)
class Joint:
    name: str
    parent: str
    child: str
    parent_pos: np.ndarray  # (3,) joint centre in the parent frame
    child_pos: np.ndarray  # (3,) joint centre in the child frame
    parent_euler: np.ndarray  # (3,) offset-frame orientation, body-fixed XYZ (all zero in HYOID)
    child_euler: np.ndarray
    axis_order: str  # 'ZXY': fe about Z, lb about X, ar about Y
    q0: np.ndarray  # (3,) neutral angles (fe, lb, ar), rad
    k: np.ndarray  # (3,) N m/rad
    c: np.ndarray  # (3,) N m s/rad
    rom_neg: np.ndarray  # (3,) rad (negative)
    rom_pos: np.ndarray  # (3,) rad
    source: str

    @property
    def axes(self) -> np.ndarray:
        """(3,3): rows are the unit rotation axes (fe, lb, ar), applied in this order."""
        return np.array([AXES[a] for a in self.axis_order])


@dataclass(frozen=True)
class Site:
    name: str
    body: str
    pos: np.ndarray
    source: str


@dataclass(frozen=True)
class PathElement:
    bodies: tuple[str, ...]
    points: np.ndarray  # (n,3), each in its body's frame


@dataclass(frozen=True)
class MusclePart:
    name: str
    muscle: str
    side: str
    k: int
    pcsa_m2: float
    fmax_N: float  # default F_max (SPEC 2.2 revised: HYOID's max_isometric_force, see fmax_source)
    hyoid_source: str
    path_kept: bool
    method: str
    elements: tuple[PathElement, ...]
    fmax_pcsa_N: float = float("nan")  # the reference study's rule, PCSA share x 0.5 MPa
    fmax_source: str = ""

    @property
    def n_elements(self) -> int:
        return len(self.elements)


@dataclass(frozen=True)
class MeshRef:
    body: str
    file: str
    pos: np.ndarray
    quat: np.ndarray  # (w, x, y, z), mesh frame -> body frame


@dataclass(frozen=True)
class ModelData:
    bodies: dict[str, Body]
    joints: dict[str, Joint]
    sites: dict[str, Site]
    parts: tuple[MusclePart, ...]
    meshes: tuple[MeshRef, ...]

    @property
    def body_names(self) -> tuple[str, ...]:
        return tuple(self.bodies)

    @property
    def part_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parts)

    def part_index(self, name: str) -> int:
        for i, p in enumerate(self.parts):
            if p.name == name:
                return i
        raise KeyError(f"unknown muscle part {name!r}")

    def joint_of_child(self, body: str) -> Joint:
        for j in self.joints.values():
            if j.child == body:
                return j
        raise KeyError(body)

    def body_origin_neutral(self) -> dict[str, np.ndarray]:
        """Body-frame origins in the torso frame at the neutral pose (q0 taken as zero:
        |q0| < 1e-6 rad in the shipped data)."""
        out = {"torso": np.zeros(3)}
        for j in self.joints.values():
            out[j.child] = out[j.parent] + j.parent_pos - j.child_pos
        return out

    def to_torso_neutral(self, body: str, pos: np.ndarray) -> np.ndarray:
        """A point given in ``body``'s frame, in the torso frame at neutral."""
        return self.body_origin_neutral()[body] + np.asarray(pos, float)


def read_table(text: str) -> list[dict[str, str]]:
    """Rows of a packaged CSV: leading lines starting with '#' are skipped."""
    lines = [ln for ln in text.splitlines() if not ln.startswith("#")]
    return list(csv.DictReader(lines))


def _vec(r: dict[str, str], *keys: str) -> np.ndarray:
    return np.array([float(r[k]) for k in keys], dtype=float)


def _read(folder, name: str) -> list[dict[str, str]]:
    if folder is None:
        text = resources.files("neckreflex.model").joinpath("data", name).read_text()
    else:
        text = (Path(folder) / name).read_text()
    return read_table(text)


_CACHE: ModelData | None = None


def load_model_data(folder: str | Path | None = None) -> ModelData:
    """Load the packaged model data (cached), or the copy in ``folder``."""
    global _CACHE
    if folder is None and _CACHE is not None:
        return _CACHE
    bodies = {}
    for r in _read(folder, "bodies.csv"):
        ixx, iyy, izz, ixy, ixz, iyz = _vec(r, "ixx", "iyy", "izz", "ixy", "ixz", "iyz")
        bodies[r["body"]] = Body(
            name=r["body"], parent=r["parent"], mass=float(r["mass_kg"]),
            com=_vec(r, "com_x", "com_y", "com_z"),
            inertia=np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]),
            meshes=tuple(m for m in r["mesh"].split(";") if m), source=r["source"])
    joints = {}
    for r in _read(folder, "joints.csv"):
        ax = ("fe", "lb", "ar")
        joints[r["joint"]] = Joint(
            name=r["joint"], parent=r["parent"], child=r["child"],
            parent_pos=_vec(r, "parent_x", "parent_y", "parent_z"),
            child_pos=_vec(r, "child_x", "child_y", "child_z"),
            parent_euler=_vec(r, "parent_rx", "parent_ry", "parent_rz"),
            child_euler=_vec(r, "child_rx", "child_ry", "child_rz"),
            axis_order=r["axis_order"],
            q0=_vec(r, *(f"q0_{a}" for a in ax)),
            k=_vec(r, *(f"k_{a}_Nm_per_rad" for a in ax)),
            c=_vec(r, *(f"c_{a}_Nms_per_rad" for a in ax)),
            rom_neg=_vec(r, *(f"rom_neg_{a}_rad" for a in ax)),
            rom_pos=_vec(r, *(f"rom_pos_{a}_rad" for a in ax)),
            source=r["source"])
    sites = {r["site"]: Site(r["site"], r["body"], _vec(r, "x", "y", "z"), r["source"])
             for r in _read(folder, "sites.csv")}
    meshes = tuple(MeshRef(r["body"], r["mesh"], _vec(r, "x", "y", "z"),
                           _vec(r, "qw", "qx", "qy", "qz")) for r in _read(folder, "meshes.csv"))
    pts: dict[str, dict[int, list[tuple[int, str, np.ndarray]]]] = {}
    for r in _read(folder, "muscle_paths.csv"):
        pts.setdefault(r["part"], {}).setdefault(int(r["element"]), []).append(
            (int(r["point"]), r["body"], _vec(r, "x", "y", "z")))
    parts = []
    for r in _read(folder, "muscle_parts.csv"):
        els = []
        by_el = pts.get(r["part"], {})
        for e in sorted(by_el):
            rows = sorted(by_el[e], key=lambda t: t[0])
            if [t[0] for t in rows] != list(range(len(rows))):
                raise ValueError(f"{r['part']} element {e}: point indices not 0..n-1")
            els.append(PathElement(tuple(t[1] for t in rows), np.array([t[2] for t in rows])))
        if len(els) != int(r["n_elements"]):
            raise ValueError(f"{r['part']}: {len(els)} elements, n_elements {r['n_elements']}")
        parts.append(MusclePart(
            name=r["part"], muscle=r["muscle"], side=r["side"], k=int(r["k"]),
            pcsa_m2=float(r["pcsa_m2"]), fmax_N=float(r["fmax_N"]),
            hyoid_source=r["hyoid_source"], path_kept=r["path_kept"] == "true",
            method=r["method"], elements=tuple(els),
            fmax_pcsa_N=float(r["fmax_pcsa_N"]), fmax_source=r["fmax_source"]))
    md = ModelData(bodies, joints, sites, tuple(parts), meshes)
    if folder is None:
        _CACHE = md
    return md
