"""Vectorised Hill-type line-element muscle law (SPEC §2.2).

    F = F_max · [a · f_L(λ) · f_V(v) + f_PE(λ)] + F_max · d · v

with λ = L / L_ref (L_ref: the element's length in the initial, neutral posture) and the
normalised lengthening velocity v = L̇ / (v_max · L_ref) (v > 0 lengthening, eccentric).

Curves (the LS-DYNA *MAT_MUSCLE curves of the open VIVA+ neck, Östh et al. 2017):

* f_L(λ) = exp(−((λ − 1)/0.25)²)                                   (active force–length)
* f_V(v) = 0                            for v < −1   (shortening faster than v_max: no active force)
*        = (1 + v)/(1 − v/0.25)         for −1 ≤ v < 0                (concentric, Hill hyperbola)
*        = 1 + 0.5 · v/(v + 0.1)        for v ≥ 0                    (eccentric, asymptote 1.5)
* f_PE(λ) = (exp(6 ε/0.375) − 1)/(exp(6) − 1) for ε = λ − 1 > 0, else 0  (f_PE(1.375) = 1)

Continuity at v = 0: both branches give f_V = 1 and the same slope, df_V/dv = 5 (concentric:
d/dv (1+v)/(1−4v) = 5/(1−4v)² → 5; eccentric: 0.05/(v+0.1)² → 5), so f_V is C¹ there; only the
curvature jumps (−40 vs −100). At v = −1 f_V = 0 from the concentric branch, so f_V is
continuous (C⁰) at −1; its slope jumps from 0.2 to 0.

v_max = 10 L_ref/s by default: Zajac (1989, Crit Rev Biomed Eng 17:359) uses 10 optimal fibre
lengths per second for mammalian muscle, and Winters & Stark (1988, J Biomech 21:1027) give
values of that order for neck muscles; the VIVA+/THUMS neck muscles of the reference use the same
order. Here it is applied to the whole element length (the line element has no separate
tendon), so it is, if anything, a slightly fast choice — a stiffer force–velocity damping would
follow from a smaller v_max.

The parallel damping d is linear and acts in both directions (a damper, not a contractile
force): a force of d·F_max at L̇ = v_max·L_ref. ``HillParams`` defaults to 0.01; the plant sets
it from ``PlantOptions.muscle_damping_coefficient`` (0.055, the middle of the 0.01–0.1 range of
OpenSim's muscle models; docs/model.md §5a).

The analytic slope ∂F/∂L̇ is returned with the force: the plant feeds it to MuJoCo's implicit
integrator through an affine actuator (force = F0 + (∂F/∂L̇)·L̇).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Force–length width, f_L = exp(-((λ-1)/W)^2).
FL_WIDTH = 0.25
#: Concentric curvature constant: f_V = (1+v)/(1 - v/A) for v < 0.
FV_A = 0.25
#: Eccentric plateau (f_V → 1 + FV_ECC) and its shape constant.
FV_ECC = 0.5
FV_B = 0.1
#: Slope of f_V at v = 0 (both branches): (1 + 1/A) = FV_ECC / FV_B = 5.
FV_SLOPE0 = 1.0 + 1.0 / FV_A
#: Passive strain at which f_PE = 1, and its exponential shape factor.
PE_STRAIN = 0.375
PE_SHAPE = 6.0

#: Default maximum shortening velocity, reference lengths per second (Zajac 1989).
V_MAX_DEFAULT = 10.0
#: Default parallel damping, fraction of F_max per unit normalised velocity.
DAMPING_DEFAULT = 0.01


@dataclass(frozen=True)
class HillParams:
    v_max: float = V_MAX_DEFAULT  # L_ref per second
    damping: float = DAMPING_DEFAULT  # F_max per unit normalised velocity


def f_length(lam):
    """Active force–length curve f_L(λ)."""
    lam = np.asarray(lam, dtype=float)
    return np.exp(-(((lam - 1.0) / FL_WIDTH) ** 2))


def f_velocity(v):
    """Force–velocity curve f_V(v), v normalised (v > 0 lengthening)."""
    v = np.asarray(v, dtype=float)
    vm = np.clip(v, -1.0, 0.0)
    vp = np.maximum(v, 0.0)
    conc = (1.0 + vm) / (1.0 - vm / FV_A)
    ecc = 1.0 + FV_ECC * vp / (vp + FV_B)
    return np.where(v < -1.0, 0.0, conc + ecc - 1.0)


def df_velocity(v):
    """Derivative df_V/dv (analytic); 0 for v < −1."""
    v = np.asarray(v, dtype=float)
    vm = np.clip(v, -1.0, 0.0)
    vp = np.maximum(v, 0.0)
    dconc = (1.0 + 1.0 / FV_A) / (1.0 - vm / FV_A) ** 2
    decc = FV_ECC * FV_B / (vp + FV_B) ** 2
    return np.where(v < -1.0, 0.0, dconc + decc - FV_SLOPE0)


def f_passive(lam):
    """Passive force–length curve f_PE(λ) (zero in compression)."""
    eps = np.maximum(np.asarray(lam, dtype=float) - 1.0, 0.0)
    return np.expm1(PE_SHAPE * eps / PE_STRAIN) / np.expm1(PE_SHAPE)


def hill_force(a, length, velocity, l_ref, f_max, params: HillParams = HillParams()):
    """Element force (N, tensile +) and its slope ∂F/∂L̇ (N s/m). Plain, allocating version."""
    a = np.asarray(a, dtype=float)
    l_ref = np.asarray(l_ref, dtype=float)
    f_max = np.asarray(f_max, dtype=float)
    scale = params.v_max * l_ref
    lam = np.asarray(length, dtype=float) / l_ref
    v = np.asarray(velocity, dtype=float) / scale
    fl = f_length(lam)
    force = f_max * (a * fl * f_velocity(v) + f_passive(lam) + params.damping * v)
    slope = f_max * (a * fl * df_velocity(v) + params.damping) / scale
    return force, slope


class HillBank:
    """Hill law for a fixed set of elements with preallocated buffers (no allocation per call).

    ``compute(a, L, Ldot)`` fills and returns ``(force, slope)`` (views of internal buffers:
    copy them if you keep them across calls).
    """

    def __init__(self, l_ref, f_max, params: HillParams = HillParams()):
        self.l_ref = np.array(l_ref, dtype=float)
        self.f_max = np.array(f_max, dtype=float)
        if self.l_ref.shape != self.f_max.shape or self.l_ref.ndim != 1:
            raise ValueError("l_ref and f_max must be 1-D of equal length")
        if np.any(self.l_ref <= 0):
            raise ValueError("l_ref must be > 0")
        self.params = params
        n = self.l_ref.size
        self.n = n
        self._inv_lref = 1.0 / self.l_ref
        self._inv_scale = 1.0 / (params.v_max * self.l_ref)
        self._slope_scale = self.f_max * self._inv_scale
        self._pe_k = PE_SHAPE / PE_STRAIN
        self._pe_norm = 1.0 / np.expm1(PE_SHAPE)
        self.force = np.zeros(n)
        self.slope = np.zeros(n)
        self._lam = np.zeros(n)
        self._v = np.zeros(n)
        self._t1 = np.zeros(n)
        self._t2 = np.zeros(n)
        self._t3 = np.zeros(n)
        self._fl = np.zeros(n)
        self._mask = np.zeros(n, dtype=bool)

    def compute(self, a, length, velocity):
        e, v, t1, t2, t3, fl = self._lam, self._v, self._t1, self._t2, self._t3, self._fl
        force, slope = self.force, self.slope
        np.multiply(length, self._inv_lref, out=e)
        e -= 1.0  # strain λ − 1
        np.multiply(velocity, self._inv_scale, out=v)
        # a·f_L = a·exp(−(e/w)²)
        np.multiply(e, e, out=fl)
        fl *= -1.0 / (FL_WIDTH * FL_WIDTH)
        np.exp(fl, out=fl)
        fl *= a
        # f_V and its slope; t1 = vm = min(v, 0), t2 = vp = max(v, 0)
        np.minimum(v, 0.0, out=t1)
        np.maximum(v, 0.0, out=t2)
        fast_concentric = t1.min() < -1.0  # rare: only then the f_V = 0 branch is needed
        # t3 = 1 − vm/A; concentric part (1 + vm)/t3, slope (1 + 1/A)/t3²
        np.multiply(t1, -1.0 / FV_A, out=t3)
        t3 += 1.0
        np.add(t1, 1.0, out=force)
        force /= t3
        np.square(t3, out=t3)
        np.divide(FV_SLOPE0, t3, out=slope)
        # eccentric part: E·vp/(vp + B), slope E·B/(vp + B)²
        np.add(t2, FV_B, out=t3)
        t2 *= FV_ECC
        t2 /= t3
        force += t2  # conc + ecc − 1
        np.square(t3, out=t3)
        np.divide(FV_ECC * FV_B, t3, out=t3)
        slope += t3
        slope -= FV_SLOPE0
        if fast_concentric:  # v < −1: f_V = 0 (and so is its slope)
            np.less(v, -1.0, out=self._mask)
            np.copyto(force, 0.0, where=self._mask)
            np.copyto(slope, 0.0, where=self._mask)
        # active: a f_L f_V ; slope: a f_L f_V'
        force *= fl
        slope *= fl
        # passive f_PE
        np.maximum(e, 0.0, out=t1)
        t1 *= self._pe_k
        np.expm1(t1, out=t1)
        t1 *= self._pe_norm
        force += t1
        # parallel damping
        d = self.params.damping
        if d:
            np.multiply(v, d, out=t1)
            force += t1
            slope += d
        force *= self.f_max
        slope *= self._slope_scale
        return force, slope
