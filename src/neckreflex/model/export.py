"""The neck as a standalone MuJoCo model (MJCF), for use in stock MuJoCo with no Python.

Built from the same ``MjSpec`` the package plant compiles (``model/builder.py``): bodies,
inertias, hinge axes and anchors, sites and the 188-part tendon paths are the builder's, so a
later change to geometry or damping flows into the export. What the package does in Python each
step (Hill muscles, nonlinear passive joints) is replaced by MuJoCo-native elements:

* **Joints**: linear spring ``stiffness`` = HYOID bushing k and ``damping`` = the plant's joint
  damping c (N m/rad, N m s/rad; ``PlantOptions.joint_damping``: the intervertebral damping of
  docs/model.md §5a, or HYOID's 0.1·k when that is switched off), rest angle 0. The package's stiffening toward the range of
  motion (``model/passive.py``) is **not** exported: beyond ≈ half the ROM the exported neck is
  softer.
* **Muscles**: one MuJoCo ``muscle`` actuator per element (200: the hyoid parts are chains of
  series elements, named ``<part>#e1``, ``#e2``, …; the others are named ``<part>``) on its spatial
  tendon, ``force`` = the part's F_max, explicit ``lengthrange`` = [0.75, 1.05]·L_ref with L_ref
  the element length at neutral, so MuJoCo's optimal length L0 = L_ref and tendon slack 0 (the
  line element has no tendon, as in the package) and nothing is computed at compile time
  (computing length ranges for 200 muscles costs ≈ 26 s). Curve parameters: ``vmax`` = 10 L0/s
  (the package's v_max), ``fvmax`` = 1.5 (the package's eccentric plateau), ``lmin``/``lmax`` =
  0.5/1.5 (symmetric like the package's Gaussian f_L), ``fpmax`` chosen so that MuJoCo's passive
  curve equals the package's f_PE at MuJoCo's knee λ = (1 + lmax)/2 = 1.25 (f_PE(1.25) =
  0.1334; MuJoCo FP(knee) = fpmax/2, so fpmax = 0.267). The package's parallel damping (``PlantOptions.muscle_damping_coefficient``
  d, F_max per unit normalised velocity, docs/model.md §5a) becomes the tendon's linear ``damping`` F_max·d/(v_max·L_ref).
* **Activation**: ``dyntype="muscle"`` with ``timeconst`` = (T_na,act, T_na,deact) =
  (0.010, 0.040) s, i.e. stage 2 of the controller's activation dynamics. Drive it with
  ``ReflexController(..., output="excitation")`` (ctrl = the part's excitation, the same value
  for each element of a part). MuJoCo scales the time constants with the activation
  (τ_act·(0.5 + 1.5a), τ_deact/(0.5 + 1.5a)); the controller does not.
* **World**: gravity (0, 0, −9.81) (z up, upright), torso fixed, contacts off, ``implicitfast``
  at the plant's dt. The head-support weld ``head_support`` is kept, inactive.

Differences are measured in docs/model.md ("Standalone MJCF export").
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from neckreflex.model.builder import build_model
from neckreflex.model.hill import FV_ECC, PE_SHAPE, PE_STRAIN, HillParams

#: First line of every file this module writes (used to refuse overwriting foreign files).
MARKER = "written by neckreflex export"
#: MuJoCo muscle operating range (L0 units) used to place L0 = L_ref with zero tendon slack.
RANGE = (0.75, 1.05)
LMIN, LMAX = 0.5, 1.5
#: Stage-2 time constants of the controller (ControllerConfig defaults T_na_act/T_na_deact).
TIMECONST = (0.010, 0.040)


def _fpmax(lmax: float = LMAX) -> float:
    knee = 0.5 * (1.0 + lmax)
    fpe = np.expm1(PE_SHAPE * (knee - 1.0) / PE_STRAIN) / np.expm1(PE_SHAPE)
    return float(2.0 * fpe)  # MuJoCo: FP(knee) = fpmax / 2 (checked with mju_muscleBias)


def export_spec(dt: float = 5e-4, hill: HillParams | None = None, gravity=(0.0, 0.0, -9.81),
                options=None):
    """(MjSpec, info) of the standalone neck: the builder's spec with native elements.

    ``options`` (``PlantOptions``, default the package plant's) gives the joint and muscle
    damping and the F_max scale, exactly as the package plant uses them; an explicit ``hill``
    overrides the muscle damping.
    """
    from neckreflex.model.plant import PlantOptions

    options = PlantOptions() if options is None else options
    hill = HillParams(damping=options.muscle_damping_effective) if hill is None else hill
    model, info = build_model(dt=dt)
    data = mujoco.MjData(model)
    data.qpos[:] = info.q0
    mujoco.mj_forward(model, data)
    l_ref = data.ten_length.copy()
    spec = info.spec
    spec.modelname = "neckreflex_neck"
    spec.option.gravity = list(map(float, gravity))
    spec.compiler.LRopt.mode = mujoco.mjtLRMode.mjLRMODE_NONE
    # joints: linear springs and the physical damping of the plant
    jid = {n: i for i, n in enumerate(info.joint_names)}
    joint_damping = options.joint_damping(info.damping)
    for j in spec.joints:
        if j.name in jid:
            i = jid[j.name]
            j.stiffness = [float(info.k_lin[i]), 0.0, 0.0]
            j.damping = [float(joint_damping[i]), 0.0, 0.0]
            j.springref = 0.0
    fpmax = _fpmax()
    tendons = {t.name: t for t in spec.tendons}
    for e, act in enumerate(spec.actuators):
        name = info.elem_names[e]
        if act.name != name:
            raise RuntimeError(f"actuator order differs from the builder's ({act.name} vs {name})")
        fmax = float(info.elem_fmax[e]) * options.fmax_scale
        act.set_to_muscle(timeconst=list(TIMECONST), tausmooth=0.0, range=list(RANGE),
                          force=fmax, scale=1.0, lmin=LMIN, lmax=LMAX, vmax=float(hill.v_max),
                          fpmax=fpmax, fvmax=1.0 + FV_ECC)
        act.lengthrange = [RANGE[0] * l_ref[e], RANGE[1] * l_ref[e]]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = [0.0, 1.0]
        tendons[name].damping = [fmax * hill.damping / (hill.v_max * l_ref[e]), 0.0, 0.0]
    return spec, info


def mjcf_text(dt: float = 5e-4, hill: HillParams | None = None, options=None) -> str:
    spec, _ = export_spec(dt, hill, options=options)
    spec.compile()  # validates; explicit length ranges: milliseconds
    xml = spec.to_xml()
    import neckreflex

    head = (f"<!-- {MARKER} {neckreflex.__version__} (MuJoCo {mujoco.__version__}); "
            f"HYOID-derived head-neck, MIT licence (see neckreflex model/data/LICENSE-HYOID.txt); "
            f"differences from the package plant: docs/model.md -->\n")
    return head + xml


def written_by_us(path: Path) -> bool:
    try:
        with Path(path).open("r", errors="replace") as fh:
            return MARKER in fh.readline()
    except OSError:
        return False


def write_mjcf(path, *, dt: float = 5e-4, overwrite: bool = True, options=None) -> Path:
    """Write the standalone MJCF to ``path``. An existing file is replaced only when this tool
    wrote it (its first line carries ``MARKER``); anything else raises ``ValueError``."""
    path = Path(path)
    if path.suffix.lower() != ".xml":
        raise ValueError(f"{path}: the MJCF file name must end in .xml")
    if path.is_symlink():  # never written through, never replaced by a file: as --out and --json
        raise ValueError(f"{path}: is a symbolic link; give the real file's path")
    if path.exists():
        if path.is_dir():
            raise ValueError(f"{path} is a folder")
        if not path.is_file():  # a FIFO would block the marker check forever, a device is no file
            raise ValueError(f"{path}: exists and is not a regular file (a FIFO, device or socket); give a file name")
        if not written_by_us(path):
            raise ValueError(f"{path} exists and was not written by neckreflex export; "
                             f"refusing to overwrite it (choose another name or remove it)")
        if not overwrite:
            raise ValueError(f"{path} exists")
    text = mjcf_text(dt, options=options)  # options: PlantOptions (default: the package plant's)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    tmp.replace(path)
    return path


def element_parts(model) -> tuple[list[str], np.ndarray]:
    """Part names and, per actuator of an exported (possibly attached, prefixed) model, the
    index of its part: drives 188 part values onto the actuators, ``ctrl = u[idx]``."""
    from neckreflex.control import default_parts

    names = default_parts().names
    pos = {n: i for i, n in enumerate(names)}
    idx = []
    for a in range(model.nu):
        nm = model.actuator(a).name.split("#")[0]
        key = next((n for n in (nm, *(nm[k:] for k in range(len(nm)))) if n in pos), None)
        if key is None:
            raise ValueError(f"actuator {model.actuator(a).name!r} is not a neck muscle element")
        idx.append(pos[key])
    return list(names), np.array(idx, dtype=int)


# ---------------------------------------------------------------------------------------------
# Measurements of an exported model in MuJoCo alone (docs/model.md, tests).
def _world_to_j211(model, data, p):
    from neckreflex.model.builder import WORLD_TO_J211

    return WORLD_TO_J211 @ (p - data.site("T1_centre").xpos)


def isometric_strength(model, prefix: str = "") -> dict:
    """Isometric strength (N m at C7–T1, anatomical) of an exported model at neutral, with the
    package's method (``model/strength.py``: spine and skull locked, moment at the midpoint of
    the C7 spinous tip and the sternal notch, agonists at a = 1) but the muscle tensions
    computed by MuJoCo's native muscle from the model file (``actuator_force`` at act = 1)."""
    from neckreflex.model.strength import EXERTIONS, unit_moments_from_paths

    data = mujoco.MjData(model)
    data.act[:] = 1.0
    data.ctrl[:] = 1.0
    mujoco.mj_forward(model, data)
    tension = -data.actuator_force.copy()
    torso = model.body(prefix + "torso").id
    P = 0.5 * (_world_to_j211(model, data, data.site(prefix + "C7_spinous").xpos)
               + _world_to_j211(model, data, data.site(prefix + "sternal_notch").xpos))
    _, part_of = element_parts(model)
    n_parts = int(part_of.max()) + 1
    paths = [[] for _ in range(n_parts)]
    flags = [[] for _ in range(n_parts)]
    tens = np.zeros(n_parts)
    for a in range(model.nu):
        t = model.actuator_trnid[a, 0]
        adr, num = model.tendon_adr[t], model.tendon_num[t]
        sids = model.wrap_objid[adr:adr + num]
        pts = np.array([_world_to_j211(model, data, data.site_xpos[s]) for s in sids])
        j = part_of[a]
        paths[j].append(pts)
        flags[j].append([bool(model.site_bodyid[s] == torso) for s in sids])
        tens[j] = max(tens[j], tension[a])  # series elements carry the same tension
    M = unit_moments_from_paths(paths, flags, P) * tens[:, None]
    out = {}
    for ex, (axis, sign) in {**EXERTIONS, "axial_rotation_right": (2, +1)}.items():
        ag = sign * M[:, axis] > 0
        out[ex] = float(sign * M[ag, axis].sum())
    return out


def passive_head_drop(model, direction_deg: float, duration_s: float = 0.4,
                      prefix: str = "") -> dict:
    """Head drop with all muscles off (ctrl = act = 0) in the exported model: 1 g along
    ``direction_deg`` (J211 transverse plane, SPEC §1), torso fixed, from neutral at rest.
    Returns the peak head-CG displacement along the load (x′) and its time."""
    from neckreflex.model.builder import WORLD_TO_J211

    m = model
    d = mujoco.MjData(m)
    phi = np.radians(direction_deg)
    g_j211 = 9.81 * np.array([np.cos(phi), np.sin(phi), 0.0])
    saved = m.opt.gravity.copy()
    m.opt.gravity[:] = WORLD_TO_J211 @ g_j211
    try:
        mujoco.mj_forward(m, d)
        sid = m.site(prefix + "head_cg").id
        h0 = _world_to_j211(m, d, d.site_xpos[sid])
        u = g_j211 / 9.81
        best, t_best = -np.inf, 0.0
        for _ in range(int(round(duration_s / m.opt.timestep))):
            mujoco.mj_step(m, d)
            x = float(u @ (_world_to_j211(m, d, d.site_xpos[sid]) - h0))
            if x > best:
                best, t_best = x, float(d.time)
        if not np.all(np.isfinite(d.qpos)):
            raise RuntimeError("exported model diverged")
    finally:
        m.opt.gravity[:] = saved
    return {"peak_xprime_mm": best * 1e3, "peak_time_ms": t_best * 1e3}
