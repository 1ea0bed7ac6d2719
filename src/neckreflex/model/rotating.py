"""The torso drive of a turning T1: the inertial forces of T1's rotating frame, applied in MuJoCo.

The simulation's world is T1's own frame: the torso stays fixed in MuJoCo and every output is
read there (SAE J211 torso frame). When T1 moves, Newton's laws hold in that frame once the
inertial ("fictitious") forces of its motion are added to every moving body — exactly, for a
rigid torso whose motion is prescribed (kinematically driven; the neck cannot push the torso
back). For a body of mass m, centre of mass c (from the T1 origin O), velocity v and angular
velocity ω_r relative to T1, inertia I about its centre of mass, with T1's angular velocity ω
and angular acceleration α and the acceleration a_O of its origin:

* force at the centre of mass: −m·a_O (uniform: it goes into MuJoCo's gravity with the
  turned gravity, ``TorsoPulse.frame_table``) and, applied here,
  −m·(α × c + ω × (ω × c) + 2 ω × v)   (Euler, centrifugal, Coriolis);
* torque: −I·α − Ω × (I·Ω) + I·(ω_r × ω) + ω_r × (I·ω_r), Ω = ω + ω_r (the body's absolute
  angular velocity; MuJoCo already integrates I·ω̇_r + ω_r × (I·ω_r), so the rest is added).

Derivation: docs/model.md "Torso drive". The wrench goes into ``xfrc_applied`` (force at the
body's centre of mass, world frame), which MuJoCo maps to joint torques in
``mj_fwdAcceleration``; it is computed from the state at the start of each step (the velocity
terms explicitly: |2ω·dt| ≲ 0.02 at 20 rad/s and dt = 0.5 ms). A test checks the formula
against a torso that MuJoCo really turns (a base on a heavy ball joint)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


_P1, _P2 = np.array([1, 2, 0]), np.array([2, 0, 1])


def _cross(a, b):
    """Row-wise cross product of (k, 3) arrays (fewer numpy calls than np.cross)."""
    return a[:, _P1] * b[:, _P2] - a[:, _P2] * b[:, _P1]


def frame_wrench(mass, inertia, ximat, xipos, cvel, com_root, origin, omega, alpha):
    """The inertial wrench (k, 6) [force, torque] on k bodies, world frame (module doc).

    mass (k,), inertia (k, 3) principal moments, ximat (k, 9) their principal axes, xipos (k, 3)
    centres of mass, cvel (k, 6) MuJoCo's com-based velocities [rot, lin] (lin: the velocity of
    the point ``com_root``, the subtree centre of mass of the bodies' root), origin (3,) the T1
    origin, omega and alpha (3,) T1's angular velocity and acceleration; all in one frame."""
    k = mass.shape[0]
    W = np.broadcast_to(np.asarray(omega, dtype=float), (k, 3))
    Al = np.broadcast_to(np.asarray(alpha, dtype=float), (k, 3))
    wr = cvel[:, 0:3]
    c = xipos - origin
    # two crosses at once where they share an operand: ω × [c, v], then ω × (ω × c)
    v = cvel[:, 3:6] + _cross(wr, xipos - com_root)
    wc = _cross(W, c)
    acc = _cross(Al, c) + _cross(W, wc + 2.0 * v)  # α×c + ω×(ω×c) + 2ω×v
    R = ximat.reshape(k, 3, 3)
    I = (R * inertia[:, None, :]) @ R.transpose(0, 2, 1)  # R diag(I) Rᵀ, world frame
    Om = wr + W
    X = np.stack((Al, Om, _cross(wr, W), wr), axis=2)  # (k, 3, 4): the vectors I multiplies
    IX = I @ X
    out = np.empty((k, 6))
    np.multiply(acc, -mass[:, None], out=out[:, 0:3])
    out[:, 3:6] = -IX[:, :, 0] - _cross(Om, IX[:, :, 1]) + IX[:, :, 2] + _cross(wr, IX[:, :, 3])
    return out


class FrameArrays(NamedTuple):
    """What :meth:`FrameForces.apply` reads and writes, as views of one MuJoCo model/data pair
    (made once: MuJoCo never moves its buffers): the compiled twin
    (``kernels.frame_wrench_row``) takes it. Bodies are MuJoCo body ids."""

    bodies: np.ndarray  # (k,) the bodies with mass
    mass: np.ndarray  # (k,)
    inertia: np.ndarray  # (k, 3) principal moments
    ximat: np.ndarray  # (nbody, 9) MjData.ximat
    xipos: np.ndarray  # (nbody, 3) MjData.xipos
    cvel: np.ndarray  # (nbody, 6) MjData.cvel
    com_root: np.ndarray  # (3,) MjData.subtree_com of the bodies' root
    origin: np.ndarray  # (3,) the T1 origin, world
    xfrc: np.ndarray  # (nbody, 6) MjData.xfrc_applied (written)


class FrameForces:
    """Applies :func:`frame_wrench` to one MuJoCo model/data pair's moving bodies (views made once).

    ``apply(omega, alpha)`` (world frame, rad/s and rad/s²) writes ``xfrc_applied`` of every body
    with mass from the current kinematics and velocities (after ``mj_step1``); ``clear()`` zeroes
    it. The torso (massless here, fixed) and the world get nothing. :attr:`arrays`: what it
    reads and writes (:class:`FrameArrays`)."""

    def __init__(self, model, data, origin_world):
        self.m, self.d = model, data
        bodies = np.flatnonzero(np.asarray(model.body_mass) > 0.0)
        roots = np.unique(np.asarray(model.body_rootid)[bodies])
        if roots.size != 1:
            raise ValueError("FrameForces expects the moving bodies under one root body")
        self.bodies = bodies
        self.root = int(roots[0])
        self.mass = np.asarray(model.body_mass)[bodies].copy()
        self.inertia = np.asarray(model.body_inertia)[bodies].copy()
        self.origin = np.asarray(origin_world, dtype=float).copy()
        self._xipos, self._ximat, self._cvel = data.xipos, data.ximat, data.cvel
        self._com = data.subtree_com
        self._xfrc = data.xfrc_applied
        #: the arrays apply reads and writes (:class:`FrameArrays`), for the compiled twin
        self.arrays = FrameArrays(bodies=self.bodies, mass=self.mass, inertia=self.inertia, ximat=self._ximat,
                                  xipos=self._xipos, cvel=self._cvel, com_root=self._com[self.root],
                                  origin=self.origin, xfrc=self._xfrc)

    def wrench(self, omega, alpha) -> np.ndarray:
        b = self.bodies
        return frame_wrench(self.mass, self.inertia, self._ximat[b], self._xipos[b], self._cvel[b],
                            self._com[self.root], self.origin, omega, alpha)

    def apply(self, omega, alpha) -> None:
        self._xfrc[self.bodies] = self.wrench(omega, alpha)

    def clear(self) -> None:
        self._xfrc[:] = 0.0


__all__ = ["frame_wrench", "FrameForces", "FrameArrays"]
