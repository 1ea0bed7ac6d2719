"""Compiled kernels of the batched plant step (numba), beside their numpy references.

Each kernel computes, for every row (run) of a batch, what a readable reference computes:

* :func:`hill_rows` — ``HillBank.compute`` (``model/hill.py``): the same arithmetic in the same
  order, element by element, with the C library's ``exp``/``expm1``;
* :func:`passive_rows` — ``PassiveJoints.elastic`` (``model/passive.py``), likewise;
* :func:`implicit_solve` — the implicit step of ``Plant._step_fast``: A = M + dt·Jᵀ diag(b) J +
  dt·diag(damping) (the same dense BLAS product, from MuJoCo's sparse tendon Jacobian), its
  Cholesky factor and the solve for qacc, in one call instead of eight. The factor and solve
  are written out here and sum in another order than MuJoCo's ``mju_cholFactor``/``mju_cholSolve``
  (and numba links scipy's BLAS, not numpy's), so this kernel agrees with the reference to
  round-off (a few ulp of qacc), not bit for bit.

Where numpy's ``exp``/``expm1`` are the C library's (numpy uses its own SIMD versions only with
AVX-512), the first two are bit-identical to numpy; elsewhere they differ by at most an ulp per
call. The fast path's results are held to the reference within the bound of
docs/architecture.md ("Fast paths"), tests/test_batch_engine.py.

numba is optional: without it (``available()`` false) the batch uses the numpy references.
Compiled functions are cached on disk (numba ``cache=True``), so a process compiles them once per
installation (≈ 2–5 s) and later loads them in milliseconds.
"""

from __future__ import annotations

import math

import numpy as np

from neckreflex.model.hill import FL_WIDTH, FV_A, FV_B, FV_ECC, FV_SLOPE0, PE_SHAPE, PE_STRAIN
from neckreflex.model.passive import U_CAP

try:  # pragma: no cover - exercised where numba is installed
    import numba as _numba
except Exception:  # noqa: BLE001 - any import failure: the numpy path
    _numba = None

_FL_K = -1.0 / (FL_WIDTH * FL_WIDTH)
_CONC_K = -1.0 / FV_A
_ECC_S = FV_ECC * FV_B
_PE_K = PE_SHAPE / PE_STRAIN
_PE_NORM = 1.0 / float(np.expm1(PE_SHAPE))
_ECC_SLOPE0 = _ECC_S / ((0.0 + FV_B) * (0.0 + FV_B))  # the eccentric slope at v = 0, as computed there


def available() -> bool:
    """Whether the compiled kernels can be used (numba imports)."""
    return _numba is not None


def _hill_one(a, L, V, inv_lref, inv_scale, fmax, slope_scale, d):
    """HillBank.compute for one element: (force, slope). Where one of its two f_V branches is
    inactive the reference adds exact zeros (v < 0: the eccentric part; v >= 0: the concentric
    part is 1/1); those terms are written as their exact values here instead of computed."""
    e = L * inv_lref
    e -= 1.0
    v = V * inv_scale
    fl = e * e
    fl *= _FL_K
    fl = math.exp(fl)
    fl *= a
    if v < 0.0:
        t3 = v * _CONC_K
        t3 += 1.0
        force = v + 1.0
        force /= t3
        slope = FV_SLOPE0 / (t3 * t3)
        slope += _ECC_SLOPE0
    else:
        t3 = v + FV_B
        force = 1.0 + (v * FV_ECC) / t3
        slope = FV_SLOPE0 + _ECC_S / (t3 * t3)
    slope -= FV_SLOPE0
    if v < -1.0:
        force = 0.0
        slope = 0.0
    force *= fl
    slope *= fl
    if e > 0.0:
        force += math.expm1(e * _PE_K) * _PE_NORM
    force += v * d
    slope += d
    return force * fmax, slope * slope_scale


def _hill_rows(a, L, V, inv_lref, inv_scale, fmax, slope_scale, damping, F, b):
    """HillRows.compute: every row, every element."""
    B, n = L.shape
    for r in range(B):
        d = damping[r]
        for j in range(n):
            F[r, j], b[r, j] = _hill_one(a[r, j], L[r, j], V[r, j], inv_lref[r, j], inv_scale[r, j], fmax[r, j],
                                         slope_scale[r, j], d)


def _passive_row(r, q, q_rest, k, on_min, on, inv_th, amp, moment, dmdq):
    """PassiveJoints.elastic for row r; returns whether the row is on the linear core."""
    n = q.shape[1]
    lin = True
    for j in range(n):
        d = q[r, j] - q_rest[r, j]
        moment[r, j] = -(k[r, j] * d)
        if not abs(d) < on_min[r, j]:
            lin = False
    if lin:
        for j in range(n):
            dmdq[r, j] = -k[r, j]
        return True
    for j in range(n):
        d = q[r, j] - q_rest[r, j]
        # side 0: negative deflection (−d), side 1: positive (+d); E continued linearly past U_CAP
        X0 = (-d - on[r, 0, j]) * inv_th[r, 0, j]
        X1 = (d - on[r, 1, j]) * inv_th[r, 1, j]
        X0 = X0 if X0 > 0.0 else 0.0
        X1 = X1 if X1 > 0.0 else 0.0
        C0 = X0 if X0 < U_CAP else U_CAP
        C1 = X1 if X1 < U_CAP else U_CAP
        T0 = math.exp(C0) - 1.0
        T1 = math.exp(C1) - 1.0
        dE0 = amp[r, 0, j] * T0
        dE1 = amp[r, 1, j] * T1
        T0 = (T0 - C0) * amp[r, 0, j] + (X0 - C0) * dE0
        T1 = (T1 - C1) * amp[r, 1, j] + (X1 - C1) * dE1
        moment[r, j] = moment[r, j] - T1 + T0
        dmdq[r, j] = -((dE0 * inv_th[r, 0, j] + dE1 * inv_th[r, 1, j]) + k[r, j])
    return False


def _passive_rows(q, q_rest, k, on_min, on, inv_th, amp, moment, dmdq, linear):
    """PassiveRows.elastic: every row."""
    for r in range(q.shape[0]):
        linear[r] = _passive_row(r, q, q_rest, k, on_min, on, inv_th, amp, moment, dmdq)


def _implicit_solve(ten_J, rownnz, rowadr, colind, b, dt, M, dof_damping, qfrc_smooth, qfrc_constraint,
                    qacc, A, J, Jb):
    """qacc = (M + dt·Jᵀ diag(b) J + dt·diag(dof_damping))⁻¹ (qfrc_smooth + qfrc_constraint).

    J, Jb: (ntendon, nv) work arrays (the dense Jacobian and dt·b·J), A: (nv, nv) work."""
    nv = M.shape[0]
    J[:] = 0.0
    Jb[:] = 0.0
    for t in range(rownnz.shape[0]):
        adr = rowadr[t]
        bt = b[t] * dt
        for p in range(rownnz[t]):
            c = colind[adr + p]
            v = ten_J[adr + p]
            J[t, c] = v
            Jb[t, c] = v * bt
    D = np.dot(J.T, Jb)  # BLAS, as Plant._step_fast
    for i in range(nv):  # lower triangle of M + D (+ the damping on the diagonal)
        for j in range(i + 1):
            A[i, j] = M[i, j] + D[i, j]
        A[i, i] += dof_damping[i] * dt
    for j in range(nv):  # Cholesky A = L Lᵀ, L in the lower triangle (as mju_cholFactor, mindiag 0)
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        if s < 0.0:
            s = 0.0
        djj = math.sqrt(s)
        A[j, j] = djj
        for i in range(j + 1, nv):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / djj
    for i in range(nv):  # L y = f, f = qfrc_smooth + qfrc_constraint
        s = qfrc_smooth[i] + qfrc_constraint[i]
        for k in range(i):
            s -= A[i, k] * qacc[k]
        qacc[i] = s / A[i, i]
    for i in range(nv - 1, -1, -1):  # Lᵀ x = y
        s = qacc[i]
        for k in range(i + 1, nv):
            s -= A[k, i] * qacc[k]
        qacc[i] = s / A[i, i]


# --- batch kernels on the plants' own MuJoCo arrays ---------------------------------------------
# PlantBatch keeps, per row, the addresses of the MjData/MjModel arrays it reads and writes (an
# int64 table, ADDR_*). MuJoCo allocates those buffers once per MjData/MjModel and never moves
# them; the batch holds the plant objects (and so the buffers) while the row is attached. One
# call then serves every row, instead of a numpy call per row and array.

ADDR_TEN_LENGTH, ADDR_TEN_VELOCITY, ADDR_QPOS, ADDR_CTRL, ADDR_QFRC_APPLIED, ADDR_DOF_DAMPING, ADDR_TEN_J, \
    ADDR_QFRC_SMOOTH, ADDR_QFRC_CONSTRAINT, ADDR_QACC, ADDR_SITE_XPOS, ADDR_WARNING, ADDR_XMAT, ADDR_XANCHOR = range(14)
N_ADDR = 14


def _f64(addr, n):  # the n float64 at addr (replaced by a compiled view when numba is there)
    import ctypes

    return np.ctypeslib.as_array((ctypes.c_double * n).from_address(int(addr)))


def _i32_at(addr):
    import ctypes

    return ctypes.c_int32.from_address(int(addr)).value


def _forces_rows(rows, adr, a_part, elem_part, L, V, Q, inv_lref, inv_scale, fmax, slope_scale, damping,
                 q_rest, k, on_min, on, inv_th, amp, moment, dmdq, linear, was_linear, c_phys, ddamp, dt, b):
    """Muscle forces and passive moments of ``rows`` (Plant._step_fast's first half): ctrl = −F,
    qfrc_applied = M_passive, and dof_damping = c + K_t·dt where the tangent stiffness changed."""
    ne, nv = L.shape[1], Q.shape[1]
    for r in rows:
        ctrl = _f64(adr[r, ADDR_CTRL], ne)
        d = damping[r]
        for j in range(ne):
            f, sl = _hill_one(a_part[r, elem_part[j]], L[r, j], V[r, j], inv_lref[r, j], inv_scale[r, j],
                              fmax[r, j], slope_scale[r, j], d)
            ctrl[j] = -f
            b[r, j] = sl
        lin = _passive_row(r, Q, q_rest, k, on_min, on, inv_th, amp, moment, dmdq)
        qfrc = _f64(adr[r, ADDR_QFRC_APPLIED], nv)
        for j in range(nv):
            qfrc[j] = moment[r, j]
        if not (lin and was_linear[r]):  # tangent stiffness changed: the implicit damping follows
            damp = _f64(adr[r, ADDR_DOF_DAMPING], nv)
            for j in range(nv):
                x = dmdq[r, j] * -dt
                x += c_phys[r, j]
                damp[j] = x
                ddamp[r, j] = x
        linear[r] = lin
        was_linear[r] = lin


def _solve_rows(rows, adr, rownnz, rowadr, colind, b, dt, M, ddamp, A, J, Jb):
    """The implicit step of ``rows`` (Plant._step_fast's second half): qacc (see implicit_solve)."""
    nv, nnz = M.shape[1], rowadr[-1] + rownnz[-1]
    for r in rows:
        _implicit_solve(_f64(adr[r, ADDR_TEN_J], nnz), rownnz, rowadr, colind, b[r], dt, M[r], ddamp[r],
                        _f64(adr[r, ADDR_QFRC_SMOOTH], nv), _f64(adr[r, ADDR_QFRC_CONSTRAINT], nv),
                        _f64(adr[r, ADDR_QACC], nv), A[r], J, Jb)


def _sense_rows(rows, adr, sum_idx, sids, W, L, V, Q, S, L_parts, V_parts, H, state, bids, jids, XM, XA):
    """After mj_step1: gather each row's tendon lengths/velocities, qpos and the two sensor sites;
    part sums ((e1 + e2) + e3, as Plant._sum_parts), the head–neck vector (J211), and the
    checks of Plant.step: state[r] = 0 fine, 1 non-finite qpos, 2 MuJoCo's bad-state warnings;
    and the recorded bodies' xmat rows and joint anchors (Plant.body_frames_raw)."""
    ne, nv = L.shape[1] - 1, Q.shape[1]
    nsite_needed = max(sids[0], sids[1]) + 1
    for r in rows:
        tl = _f64(adr[r, ADDR_TEN_LENGTH], ne)
        tv = _f64(adr[r, ADDR_TEN_VELOCITY], ne)
        for j in range(ne):
            L[r, j] = tl[j]
            V[r, j] = tv[j]
        qp = _f64(adr[r, ADDR_QPOS], nv)
        tot = 0.0
        for j in range(nv):
            Q[r, j] = qp[j]
            tot += qp[j]
        sx = _f64(adr[r, ADDR_SITE_XPOS], 3 * nsite_needed)
        for c in range(2):
            for x in range(3):
                S[r, c, x] = sx[3 * sids[c] + x]
        for p in range(sum_idx.shape[0]):
            sl = L[r, sum_idx[p, 0]] + L[r, sum_idx[p, 1]]
            sv = V[r, sum_idx[p, 0]] + V[r, sum_idx[p, 1]]
            for m in range(2, sum_idx.shape[1]):
                sl += L[r, sum_idx[p, m]]
                sv += V[r, sum_idx[p, m]]
            L_parts[r, p] = sl
            V_parts[r, p] = sv
        for i in range(3):
            h = 0.0
            for x in range(3):
                h += (S[r, 0, x] - S[r, 1, x]) * W[i, x]
            H[r, i] = h
        if bids.shape[0]:
            xm = _f64(adr[r, ADDR_XMAT], 9 * (bids.max() + 1))
            for p in range(bids.shape[0]):
                for c in range(9):
                    XM[r, p, c] = xm[9 * bids[p] + c]
        if jids.shape[0]:
            xa = _f64(adr[r, ADDR_XANCHOR], 3 * (jids.max() + 1))
            for p in range(jids.shape[0]):
                for c in range(3):
                    XA[r, p, c] = xa[3 * jids[p] + c]
        st = 0
        if not math.isfinite(tot):
            st = 1
        else:
            w = adr[r, ADDR_WARNING]
            if _i32_at(w) != 0 or _i32_at(w + 8) != 0 or _i32_at(w + 16) != 0:
                st = 2
        state[r] = st


if _numba is not None:  # pragma: no branch
    from numba import types as _nt
    from numba.extending import intrinsic as _intrinsic

    def _pointer_intrinsic(target):
        @_intrinsic
        def ptr(typingctx, addr):  # an int64 address as a typed pointer (compiled code only)
            if not isinstance(addr, _nt.Integer):
                return None
            sig = _nt.CPointer(target)(addr)

            def codegen(context, builder, signature, args):
                return builder.inttoptr(args[0], context.get_value_type(_nt.CPointer(target)))

            return sig, codegen

        return ptr

    _ptr_f64 = _pointer_intrinsic(_nt.float64)
    _ptr_i32 = _pointer_intrinsic(_nt.int32)

    _jit = _numba.njit(cache=True, nogil=True, boundscheck=False)

    @_jit
    def _f64(addr, n):  # noqa: F811 - the compiled view of the n float64 at addr
        return _numba.carray(_ptr_f64(addr), n)

    @_jit
    def _i32_at(addr):  # noqa: F811
        return _numba.carray(_ptr_i32(addr), 1)[0]

    _hill_one = _jit(_hill_one)
    _passive_row = _jit(_passive_row)
    _implicit_solve = _jit(_implicit_solve)
    hill_rows = _jit(_hill_rows)
    passive_rows = _jit(_passive_rows)
    implicit_solve = _implicit_solve
    forces_rows = _jit(_forces_rows)
    solve_rows = _jit(_solve_rows)
    sense_rows = _jit(_sense_rows)
else:  # the same functions, interpreted (slow; only for tests of the code itself)
    hill_rows, passive_rows, implicit_solve = _hill_rows, _passive_rows, _implicit_solve
    forces_rows, solve_rows, sense_rows = _forces_rows, _solve_rows, _sense_rows


__all__ = ["available", "hill_rows", "passive_rows", "implicit_solve", "forces_rows", "solve_rows", "sense_rows"]
