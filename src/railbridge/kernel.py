"""The batched time-stepping kernel (numba): one time-varying operator serves every profile.

The kernel solves the same equations as :func:`railbridge.system.integrate_numpy`,
organised for speed. All profiles (and the perfect-rail reference) are integrated
together: every state array has the profile as its last, contiguous axis. The equation
numbers below are those of ``docs/model.md``.

A (sub-)step has two parts. The **operator** does not depend on the rail profile: where
the axles are, the mode shapes there, the condensed matrix ``S^`` and its LU factors are
built once per step (``build_operator``). The **profile stages** then apply it to every
profile:

=====================  =========  ==========================================================
stage                  equations  arrays (symbol in docs/model.md)
=====================  =========  ==========================================================
*operator, once per step*
``axle_geometry``      (M5)       ``on``: axle on the bridge at the step's midpoint; rail cell
                                  and weights; ``phi``, ``dphi``, ``ddphi`` at the axle
``diagonal_operator``  (M10)      ``s_bb`` = M_b + Gamma C_b + Beta K_b (diagonal)
``add_axle_operator``  (M8a-e)    one axle's terms of ``s_bb``, ``s_bv``, ``s_vb``
``condense_operator``  (M12)      ``x`` = X = D^-1 S_vb;  ``s_bb`` -= S_bv X
``factorize``          (M13)      LU of S^ with partial pivoting (``lower``, ``pivot``)
*profile stages*
``predict_modes``      (M9-M10)   ``q_pred`` = q~, ``dq_pred`` = q'~; ``b_b`` = -C_b q'~ - K_b q~
``predict_vehicle``    (M9-M10)   ``y_pred`` = y0~, ``dy_pred`` = y0'~;
                                  ``b_v`` = -C00 y0'~ - K00 y0~
``wheel_input``        (M5)       ``yw`` = phi . q~ + r, ``dyw`` = phi . q'~ + v phi' . q~ + v r'
``add_axle_rows``      (M8e, M8g) one axle's terms of ``b_v``
``add_axle_force``     (M4)       the axle force R at the predicted state into ``b_b``
``condense_rhs``       (M12)      ``g`` = D^-1 b_v;  ``b_b`` -= S_bv g
``solve_modes``        (M13)      S^ q'' = b^ with the factors of ``factorize``
``correct_vehicle``    (M13, M11) y0'' = g - X q''; y0 = y0~ + dt^2/4 y0'', y0' = y0'~ + dt/2 y0''
``correct_modes``      (M11)      q = q~ + beta q'', q' = q'~ + gamma q''
``update_peaks``       (M15-M16,  running max |w| and |w''| over the points, searched only for
                       M20)       columns whose bound B exceeds their running peak, refined
                                  between samples by a parabola (``parabola_peak``)
``update_superposed_   (M24,      the same for output columns that are superpositions of the
peaks``                M15-M20)   integrated ones (profiles multiples of another): ``peak_bounds``
                                  forms B from the integrated q, q'' directly; ``column`` forms
                                  only the columns searched or refined
*per run*
``free_vibration_...`` (M17)      after the last axle: stop once no later peak is possible
                                  (on the output columns' q, q' from ``superpose``)
``substep``            (M19)      the operator and the profile stages for one (sub-)step; a
                                  step containing support crossings is split there
                                  (``modes_for_step``, ``vehicles_for_step`` set that
                                  sub-step's ``Coefficients``)
``record``             --         modal history (optional)
=====================  =========  ==========================================================

The exact-modal coefficients ``pred`` (P0, P1), ``beta``, ``gamma`` (M14) of the regular
step come from :func:`railbridge.system.bridge_coefficients` (scipy's ``expm``); those of
a sub-step from ``modes_for_step`` (a small ``expm`` here), which the NumPy path, using
scipy for every sub-step, checks to 1e-9.

Vehicle blocks ``D_j = M00 + dt/2 C00 + dt^2/4 K00`` are constant, so their inverses
are computed once per step length. A vehicle whose last axle has left the bridge can no longer act on
it and is dropped; a vehicle still on the approach is not integrated either: its
stationary state there is known in closed form (:func:`railbridge.system.initial_state`)
and it enters the integration at the step before its first axle reaches the bridge.

Reference counts: a compiled call counts a reference to every array of its named tuples
on entry and exit (about 9 ns each here) unless numba prunes the pairs, which it does in
plain stages but not in one with an early ``return`` (measured on the LLVM IR). Per step
and axle, such a stage cost more than the arithmetic of a few dozen profiles; so the
stages called per axle or per vehicle have no early return, and the profile-independent
work is done in a few calls per step (``build_operator``) rather than per axle
(``benchmarks/bench_kernel.py`` prints the fixed cost of a step).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from .errors import NumericalError
from .system import (
    CoupledSystem,
    InitialState,
    PeakResult,
    WheelInput,
    bridge_coefficients,
    divergence_limit,
    empty_peaks,
    support_crossings,
)
from .system import parabola_peak as _parabola_peak  # plain Python, compiled below

__all__ = ["integrate"]


class Modes(NamedTuple):
    """The bridge modes (eqs. M1-M2)."""

    span: float  # L [m]
    m: float  # modal mass mu L / 2 [kg]
    c: np.ndarray  # (N,) modal damping 2 zeta m omega_n [N s/m]
    k: np.ndarray  # (N,) modal stiffness m omega_n^2 [N/m]
    kappa: np.ndarray  # (N,) wavenumbers n pi / L [1/m]


class Coefficients(NamedTuple):
    """The coefficients of one step length (eqs. M9, M11, M12, M14)."""

    pred: np.ndarray  # (N, 2, 3) predictor rows P0, P1 acting on (q, q', q'')_n
    beta: np.ndarray  # (N,) q_{n+1} = q~ + beta q''_{n+1}
    gamma: np.ndarray  # (N,) q'_{n+1} = q'~ + gamma q''_{n+1}
    d_inv: np.ndarray  # (V, n, n) D^-1, D = M00 + dt/2 C00 + dt^2/4 K00 [1/kg]


class Vehicles(NamedTuple):
    """Internal DOFs of the vehicles (eq. M3), padded to the largest vehicle."""

    n_int: np.ndarray  # (V,) internal DOFs of each vehicle
    offset: np.ndarray  # (V,) first row of each vehicle in the internal state
    axle_lo: np.ndarray  # (V,) first axle of each vehicle
    axle_hi: np.ndarray  # (V,) one past its last axle
    start: np.ndarray  # (V,) last step on the approach (closed-form state up to it)
    m00: np.ndarray  # (V, n, n) M00 [kg]
    c00: np.ndarray  # (V, n, n) C00 [N s/m]
    k00: np.ndarray  # (V, n, n) K00 [N/m]


class Axles(NamedTuple):
    """Wheel terms of every axle (eq. M4)."""

    x0: np.ndarray  # (A,) position at t = 0 [m]
    mw: np.ndarray  # (A,) wheel mass [kg]
    kww: np.ndarray  # (A,) wheel-wheel stiffness [N/m]
    cww: np.ndarray  # (A,) wheel-wheel damping [N s/m]
    load: np.ndarray  # (A,) static axle load S [N]
    k0w: np.ndarray  # (A, n) column of K0w for this axle (= row of Kw0) [N/m]
    c0w: np.ndarray  # (A, n) column of C0w [N s/m]


class Rail(NamedTuple):
    """The irregularity on a uniform grid (``data[d, g, p] = d^d r / dx^d``)."""

    x_start: float  # [m]
    h: float  # grid spacing [m]
    data: np.ndarray  # (3, G, P)


class State(NamedTuple):
    """Modal coordinates and internal vehicle DOFs, each (rows, P)."""

    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    y: np.ndarray
    dy: np.ndarray
    ddy: np.ndarray


class Peaks(NamedTuple):
    """Running peaks per profile and the evaluation points (eqs. M15-M16, M20)."""

    shapes: np.ndarray  # (K, N) phi_n(x_k), points symmetric about midspan
    half: np.ndarray  # (max(N, 6), (K + 1) // 2) phi_n(x_k) of the first half, point by point
    sums: np.ndarray  # (2, (K + 1) // 2) scratch: the symmetric and antisymmetric sums
    phi_max: np.ndarray  # (N,) max_k |phi_n(x_k)| (the bound's coefficients)
    w: np.ndarray  # (P,) largest sample of |w| [m]
    a: np.ndarray  # (P,) largest sample of |w''| [m/s^2]
    w_point: np.ndarray  # (P,) index of the point of that sample
    a_point: np.ndarray
    w_time: np.ndarray  # (P,) time of that sample [s]
    a_time: np.ndarray
    w_peak: np.ndarray  # (P,) the peak refined between the samples (M20) [m]
    a_peak: np.ndarray  # [m/s^2]
    w_before: np.ndarray  # (P,) |w| at the peak's point one sample earlier, and its time
    a_before: np.ndarray
    w_t_before: np.ndarray
    a_t_before: np.ndarray
    w_pending: np.ndarray  # (P,) the sample after the peak is still to come
    a_pending: np.ndarray
    q_last: np.ndarray  # (N, P_int) integrated modal state of the previous sample
    ddq_last: np.ndarray
    t_last: np.ndarray  # (1,) its time [s]
    column: np.ndarray  # (N, 1) scratch: the modal values of one superposed output column


class Operator(NamedTuple):
    """The profile-independent part of one (sub-)step."""

    on: np.ndarray  # (A,) the axle acts on the bridge during the step
    cell: np.ndarray  # (A,) its rail grid cell ...
    w1: np.ndarray  # (A,) ... and the linear weight of the cell's far end (1 - w1 the near)
    phi: np.ndarray  # (A, N) mode shapes at the axle (set for every axle, used if on)
    dphi: np.ndarray  # (A, N)
    ddphi: np.ndarray  # (A, N)
    s_bb: np.ndarray  # (N, N) condensed operator S^, then its LU factors (U part)
    lower: np.ndarray  # (N, N) the elimination multipliers (L part)
    pivot: np.ndarray  # (N,) the row exchanged with each row
    s_bv: np.ndarray  # (V, N, n)
    s_vb: np.ndarray  # (V, n, N)
    x: np.ndarray  # (V, n, N) D^-1 S_vb
    touches: np.ndarray  # (V,) vehicle has an axle on the bridge this step


class Work(NamedTuple):
    """Per-profile scratch arrays of one step."""

    q_pred: np.ndarray  # (N, P) q~
    dq_pred: np.ndarray  # (N, P) q'~
    b_b: np.ndarray  # (N, P) modal right-hand side, then q''
    y_pred: np.ndarray  # (n_int, P) y~
    dy_pred: np.ndarray  # (n_int, P) y'~
    b_v: np.ndarray  # (n_int, P) vehicle right-hand side
    g: np.ndarray  # (n_int, P) D^-1 b_v
    yw: np.ndarray  # (P,) wheel displacement predictor
    dyw: np.ndarray  # (P,) wheel velocity predictor
    e: np.ndarray  # (P,) axle force predictor
    bound: np.ndarray  # (2, P_out) peak bounds (deflection, acceleration) of the output columns


class Mix(NamedTuple):
    """The output columns as superpositions of the integrated ones (eq. M24).

    Output column j is ``c_0 + s_j (c_b - c_0)`` of the integrated columns c (``c_0`` the
    perfect rail, ``b = base[j]``, ``s = scale[j]``); ``s = 1`` copies ``c_b``. The peaks
    are tracked from the integrated columns (``update_superposed_peaks``); the output
    columns' ``q`` and ``dq`` serve the free-vibration test (M17), and are the state's own
    arrays when every output column is integrated (``active`` False).
    """

    active: bool
    base: np.ndarray  # (P_out,) integrated column of each output column
    scale: np.ndarray  # (P_out,) its factor s
    runs: np.ndarray  # (R, 3) stretches (j0, j1, b0) of consecutive columns, one factor
    q: np.ndarray  # (N, P_out)
    dq: np.ndarray


_jit = numba.njit(cache=True, nogil=True)
# Stages are called only from compiled code: without the CPython wrapper (which
# unboxes every field of every named tuple) each one compiles several times faster.
# (numba's type hints do not list these documented options of the jit decorators.)
_stage = numba.njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)  # type: ignore[call-overload]


# --- the operator -------------------------------------------------------------------------


@_stage
def axle_geometry(
    lo: int, hi: int, t: float, h: float, v: float, md: Modes, rl: Rail, ax: Axles, op: Operator
) -> None:
    """Where the axles ``lo <= i < hi`` are at the end of the (sub-)step ``t - h -> t``:
    their rail cells, the mode shapes there, and whether each acts on the bridge (is on it
    at the step's midpoint)."""
    for i in range(lo, hi):
        xi = ax.x0[i] + v * t
        x_mid = xi - 0.5 * v * h
        op.on[i] = (x_mid >= 0.0) & (x_mid <= md.span)
        s = (xi - rl.x_start) / rl.h
        gi = min(max(int(math.floor(s)), 0), rl.data.shape[1] - 2)
        w1 = s - gi
        op.cell[i] = gi
        op.w1[i] = w1
        for n in range(md.kappa.shape[0]):
            kn = md.kappa[n]
            sn = math.sin(kn * xi)
            op.phi[i, n] = sn
            op.dphi[i, n] = kn * math.cos(kn * xi)
            op.ddphi[i, n] = -kn * kn * sn


@_stage
def diagonal_operator(md: Modes, cf: Coefficients, op: Operator) -> None:
    """The bare modes' part of ``S = M + Gamma C + Beta K`` (eq. M10)."""
    N = md.kappa.shape[0]
    for n in range(N):
        for m in range(N):
            op.s_bb[n, m] = 0.0
        op.s_bb[n, n] = md.m + cf.gamma[n] * md.c[n] + cf.beta[n] * md.k[n]


@_stage
def add_axle_operator(
    i: int, j: int, v: float, dt: float, md: Modes, cf: Coefficients, vh: Vehicles, ax: Axles, op: Operator
) -> None:
    """Profile-independent blocks of S = M + gamma C + beta K of one axle on the bridge
    (M8a-M8e); the vehicle DOFs use Newmark (gamma = dt/2, beta = dt^2/4)."""
    nj = vh.n_int[j]
    N = md.kappa.shape[0]
    mw, kww, cww = ax.mw[i], ax.kww[i], ax.cww[i]
    vv = v * v
    for n in range(N):
        for m in range(N):
            op.s_bb[n, m] += op.phi[i, n] * (
                mw * op.phi[i, m]
                + cf.gamma[m] * (2.0 * v * mw * op.dphi[i, m] + cww * op.phi[i, m])
                + cf.beta[m] * (mw * vv * op.ddphi[i, m] + cww * v * op.dphi[i, m] + kww * op.phi[i, m])
            )
    for a in range(nj):
        ca, ka = ax.c0w[i, a], ax.k0w[i, a]
        c = 0.5 * dt * ca + 0.25 * dt * dt * ka
        if c != 0.0:
            for n in range(N):
                op.s_bv[j, n, a] += op.phi[i, n] * c
        for n in range(N):
            op.s_vb[j, a, n] += cf.gamma[n] * ca * op.phi[i, n] + cf.beta[n] * (
                ka * op.phi[i, n] + ca * v * op.dphi[i, n]
            )


@_stage
def condense_operator(j: int, cf: Coefficients, vh: Vehicles, op: Operator) -> None:
    """Schur complement of one vehicle's operator onto the modes (eq. M12)."""
    nj = vh.n_int[j]
    N = op.s_bb.shape[0]
    for a in range(nj):
        for n in range(N):
            acc = 0.0
            for c in range(nj):
                acc += cf.d_inv[j, a, c] * op.s_vb[j, c, n]
            op.x[j, a, n] = acc
    for n in range(N):
        for m in range(N):
            acc = 0.0
            for a in range(nj):
                acc += op.s_bv[j, n, a] * op.x[j, a, m]
            op.s_bb[n, m] -= acc


@_stage
def factorize(op: Operator) -> None:
    """LU factors of ``S^`` with partial pivoting (eq. M13), once for all profiles."""
    a = op.s_bb
    N = a.shape[0]
    for c in range(N):
        best = c
        for r in range(c + 1, N):
            if abs(a[r, c]) > abs(a[best, c]):
                best = r
        op.pivot[c] = best
        if best != c:
            for m in range(N):
                a[c, m], a[best, m] = a[best, m], a[c, m]
        for r in range(c + 1, N):
            f = a[r, c] / a[c, c]
            op.lower[r, c] = f
            for m in range(c, N):
                a[r, m] -= f * a[c, m]


@_stage
def build_operator(
    t: float,
    h: float,
    v: float,
    first: int,
    last: int,
    md: Modes,
    cf: Coefficients,
    vh: Vehicles,
    ax: Axles,
    rl: Rail,
    op: Operator,
) -> None:
    """The profile-independent part of the (sub-)step ``t - h -> t``."""
    diagonal_operator(md, cf, op)
    if last > first:
        axle_geometry(vh.axle_lo[first], vh.axle_hi[last - 1], t, h, v, md, rl, ax, op)
    for j in range(first, last):
        op.touches[j] = False
        for n in range(op.s_bv.shape[1]):
            for a in range(op.s_bv.shape[2]):
                op.s_bv[j, n, a] = 0.0
                op.s_vb[j, a, n] = 0.0
        for i in range(vh.axle_lo[j], vh.axle_hi[j]):
            if op.on[i]:
                op.touches[j] = True
                add_axle_operator(i, j, v, h, md, cf, vh, ax, op)
    for j in range(first, last):
        if op.touches[j]:
            condense_operator(j, cf, vh, op)
    factorize(op)


# --- the profile stages -------------------------------------------------------------------


@_stage
def predict_modes(md: Modes, cf: Coefficients, st: State, wk: Work) -> None:
    """Bridge predictors and right-hand side (eqs. M9-M10)."""
    P = wk.b_b.shape[1]
    for n in range(st.q.shape[0]):
        p00, p01, p02 = cf.pred[n, 0, 0], cf.pred[n, 0, 1], cf.pred[n, 0, 2]
        p10, p11, p12 = cf.pred[n, 1, 0], cf.pred[n, 1, 1], cf.pred[n, 1, 2]
        cn, kn = md.c[n], md.k[n]
        for p in range(P):
            qt = p00 * st.q[n, p] + p01 * st.dq[n, p] + p02 * st.ddq[n, p]
            dqt = p10 * st.q[n, p] + p11 * st.dq[n, p] + p12 * st.ddq[n, p]
            wk.q_pred[n, p] = qt
            wk.dq_pred[n, p] = dqt
            wk.b_b[n, p] = -cn * dqt - kn * qt


@_stage
def predict_vehicle(j: int, dt: float, vh: Vehicles, st: State, wk: Work) -> None:
    """Newmark predictors of one vehicle and ``b_v = -C00 y'~ - K00 y~`` (eqs. M9-M10)."""
    P = wk.b_b.shape[1]
    nj, o = vh.n_int[j], vh.offset[j]
    half, quarter = 0.5 * dt, 0.25 * dt * dt
    for a in range(nj):
        for p in range(P):
            wk.y_pred[o + a, p] = st.y[o + a, p] + dt * st.dy[o + a, p] + quarter * st.ddy[o + a, p]
            wk.dy_pred[o + a, p] = st.dy[o + a, p] + half * st.ddy[o + a, p]
    for a in range(nj):
        for p in range(P):
            wk.b_v[o + a, p] = 0.0
        for c in range(nj):
            kc, cc = vh.k00[j, a, c], vh.c00[j, a, c]
            if kc != 0.0 or cc != 0.0:
                for p in range(P):
                    wk.b_v[o + a, p] -= cc * wk.dy_pred[o + c, p] + kc * wk.y_pred[o + c, p]


@_stage
def wheel_input(i: int, v: float, op: Operator, rl: Rail, wk: Work) -> None:
    """Wheel predictors ``yw~``, ``yw'~`` of axle i (eq. M5)."""
    P = wk.b_b.shape[1]
    gi, w1 = op.cell[i], op.w1[i]
    w0 = 1.0 - w1
    d = rl.data
    for p in range(P):
        wk.yw[p] = w0 * d[0, gi, p] + w1 * d[0, gi + 1, p]
        wk.dyw[p] = v * (w0 * d[1, gi, p] + w1 * d[1, gi + 1, p])
    if op.on[i]:
        for n in range(op.phi.shape[1]):
            ph, vdph = op.phi[i, n], v * op.dphi[i, n]
            for p in range(P):
                wk.yw[p] += ph * wk.q_pred[n, p]
                wk.dyw[p] += ph * wk.dq_pred[n, p] + vdph * wk.q_pred[n, p]


@_stage
def add_axle_rows(i: int, j: int, vh: Vehicles, ax: Axles, wk: Work) -> None:
    """Vehicle rows of one axle: ``f_v - K_vb q~ - C_vb q'~`` through the wheel (M8g, M8e)."""
    P = wk.b_b.shape[1]
    nj, o = vh.n_int[j], vh.offset[j]
    for a in range(nj):
        kc, cc = ax.k0w[i, a], ax.c0w[i, a]
        if kc != 0.0 or cc != 0.0:
            for p in range(P):
                wk.b_v[o + a, p] -= kc * wk.yw[p] + cc * wk.dyw[p]


@_stage
def add_axle_force(
    i: int, j: int, v: float, vh: Vehicles, ax: Axles, op: Operator, rl: Rail, wk: Work
) -> None:
    """The force R of an axle on the bridge (M4) at the predicted state, without the q''
    terms, into the modal right-hand side."""
    P = wk.b_b.shape[1]
    nj, o = vh.n_int[j], vh.offset[j]
    gi, w1 = op.cell[i], op.w1[i]
    w0 = 1.0 - w1
    mw, kww, cww = ax.mw[i], ax.kww[i], ax.cww[i]
    N = op.phi.shape[1]
    vv = v * v
    load = ax.load[i]
    for p in range(P):
        wk.e[p] = (
            load
            - kww * wk.yw[p]
            - cww * wk.dyw[p]
            - mw * vv * (w0 * rl.data[2, gi, p] + w1 * rl.data[2, gi + 1, p])
        )
    if mw != 0.0:
        for n in range(N):
            c1 = 2.0 * v * mw * op.dphi[i, n]
            c2 = mw * vv * op.ddphi[i, n]
            for p in range(P):
                wk.e[p] -= c1 * wk.dq_pred[n, p] + c2 * wk.q_pred[n, p]
    for a in range(nj):
        kc, cc = ax.k0w[i, a], ax.c0w[i, a]
        if kc != 0.0 or cc != 0.0:
            for p in range(P):
                wk.e[p] -= kc * wk.y_pred[o + a, p] + cc * wk.dy_pred[o + a, p]
    for n in range(N):
        ph = op.phi[i, n]
        for p in range(P):
            wk.b_b[n, p] += ph * wk.e[p]


@_stage
def condense_rhs(j: int, cf: Coefficients, vh: Vehicles, op: Operator, wk: Work) -> None:
    """Schur complement of one vehicle's right-hand side onto the modes (eq. M12)."""
    P = wk.b_b.shape[1]
    nj, o = vh.n_int[j], vh.offset[j]
    for a in range(nj):
        for p in range(P):
            wk.g[o + a, p] = 0.0
        for c in range(nj):
            d = cf.d_inv[j, a, c]
            for p in range(P):
                wk.g[o + a, p] += d * wk.b_v[o + c, p]
    if op.touches[j]:
        for n in range(op.s_bv.shape[1]):
            for a in range(nj):
                c = op.s_bv[j, n, a]
                if c != 0.0:
                    for p in range(P):
                        wk.b_b[n, p] -= c * wk.g[o + a, p]


@_stage
def solve_modes(op: Operator, wk: Work, ddq: np.ndarray) -> None:
    """``S^ q'' = b^`` with the factors of ``factorize`` (eq. M13); overwrites ``b_b``."""
    P = wk.b_b.shape[1]
    a, b = op.s_bb, wk.b_b
    N = a.shape[0]
    for c in range(N):
        best = op.pivot[c]
        if best != c:
            for p in range(P):
                b[c, p], b[best, p] = b[best, p], b[c, p]
        for r in range(c + 1, N):
            f = op.lower[r, c]
            for p in range(P):
                b[r, p] -= f * b[c, p]
    for c in range(N - 1, -1, -1):
        for m in range(c + 1, N):
            f = a[c, m]
            for p in range(P):
                b[c, p] -= f * ddq[m, p]
        inv = 1.0 / a[c, c]
        for p in range(P):
            ddq[c, p] = b[c, p] * inv


@_stage
def correct_vehicle(j: int, dt: float, vh: Vehicles, op: Operator, st: State, wk: Work) -> None:
    """``y0'' = g - X q''`` (eq. M13) and the Newmark correctors (eq. M11)."""
    P = wk.b_b.shape[1]
    nj, o = vh.n_int[j], vh.offset[j]
    N = st.ddq.shape[0]
    half, quarter = 0.5 * dt, 0.25 * dt * dt
    for a in range(nj):
        for p in range(P):
            st.ddy[o + a, p] = wk.g[o + a, p]
        if op.touches[j]:
            for n in range(N):
                xv = op.x[j, a, n]
                for p in range(P):
                    st.ddy[o + a, p] -= xv * st.ddq[n, p]
        for p in range(P):
            st.y[o + a, p] = wk.y_pred[o + a, p] + quarter * st.ddy[o + a, p]
            st.dy[o + a, p] = wk.dy_pred[o + a, p] + half * st.ddy[o + a, p]


@_stage
def correct_modes(cf: Coefficients, st: State, wk: Work) -> None:
    """``q = q~ + beta q''``, ``q' = q'~ + gamma q''`` (eq. M11)."""
    P = wk.b_b.shape[1]
    for n in range(st.q.shape[0]):
        bn, gn = cf.beta[n], cf.gamma[n]
        for p in range(P):
            st.q[n, p] = wk.q_pred[n, p] + bn * st.ddq[n, p]
            st.dq[n, p] = wk.dq_pred[n, p] + gn * st.ddq[n, p]


# --- peaks --------------------------------------------------------------------------------


@_stage
def superpose(runs: np.ndarray, scale: np.ndarray, x: np.ndarray, out: np.ndarray) -> None:
    """The output columns ``out[:, j] = x_0 + s_j (x_b - x_0)`` of the modal state ``x``
    (eq. M24); ``s_j = 1`` copies ``x_b`` exactly. ``runs`` lists the stretches
    ``(j0, j1, b0)`` of output columns ``j0 <= j < j1`` with ``b = b0 + j - j0`` and one
    factor, so that the loops run over contiguous columns."""
    for r in range(runs.shape[0]):
        j0, j1, b0 = runs[r, 0], runs[r, 1], runs[r, 2]
        s = scale[j0]
        off = b0 - j0
        for n in range(x.shape[0]):
            if s == 1.0:
                for j in range(j0, j1):
                    out[n, j] = x[n, j + off]
            else:
                x0 = x[n, 0]
                for j in range(j0, j1):
                    out[n, j] = x0 + s * (x[n, j + off] - x0)


@_stage
def column(x: np.ndarray, base: np.ndarray, scale: np.ndarray, p: int, scratch: np.ndarray) -> None:
    """Output column p of the modal array ``x`` (eq. M24) into ``scratch[:, 0]``, as
    :func:`superpose` forms it (to the same bits)."""
    b = base[p]
    s = scale[p]
    for n in range(x.shape[0]):
        if s == 1.0:
            scratch[n, 0] = x[n, b]
        else:
            x0 = x[n, 0]
            scratch[n, 0] = x0 + s * (x[n, b] - x0)


@_stage
def pair_sums(half: np.ndarray, sums: np.ndarray, q: np.ndarray, p: int) -> float:
    """``max_k |sum_n phi_n(x_k) q_n|`` for column p of ``q`` over the points (M15),
    leaving the symmetric and antisymmetric sums of each mirror pair in ``sums``.

    The points are symmetric about midspan and odd (even) modes are symmetric
    (antisymmetric), so a mirror pair holds ``S + A`` and ``S - A``: the pair's
    maximum is ``|S| + |A|``, on the side where S and A have the same sign. ``half`` is
    padded with zero rows to six modes at least: the pairs are then one loop over the
    points that vectorises, each sum over the modes in order; more modes take a loop
    per mode.
    """
    # No branch around the loops, and ``sums[0, k]`` rather than a row view: either made
    # numba count references to the arrays on every call (atomic, about 9 ns each here),
    # and this runs for every column searched.
    N = q.shape[0]
    H = half.shape[1]
    # Modes beyond N (up to the sixth) are zero rows of ``half``: read row N - 1 there, times 0.
    q0 = q[0, p]
    q1 = q[min(1, N - 1), p] * (N > 1)
    q2 = q[min(2, N - 1), p] * (N > 2)
    q3 = q[min(3, N - 1), p] * (N > 3)
    q4 = q[min(4, N - 1), p] * (N > 4)
    q5 = q[min(5, N - 1), p] * (N > 5)
    for k in range(H):
        sums[0, k] = half[0, k] * q0 + half[2, k] * q2 + half[4, k] * q4
        sums[1, k] = half[1, k] * q1 + half[3, k] * q3 + half[5, k] * q5
    for n in range(6, N):
        qn = q[n, p]
        for k in range(H):
            sums[n % 2, k] += half[n, k] * qn
    # Four running maxima: one chain waits on each max in turn (the compiler does not
    # vectorise a max reduction without fast-math); the maximum does not depend on the order.
    b0 = b1 = b2 = b3 = 0.0
    k = 0
    while k + 4 <= H:
        b0 = max(b0, abs(sums[0, k]) + abs(sums[1, k]))
        b1 = max(b1, abs(sums[0, k + 1]) + abs(sums[1, k + 1]))
        b2 = max(b2, abs(sums[0, k + 2]) + abs(sums[1, k + 2]))
        b3 = max(b3, abs(sums[0, k + 3]) + abs(sums[1, k + 3]))
        k += 4
    while k < H:
        b0 = max(b0, abs(sums[0, k]) + abs(sums[1, k]))
        k += 1
    return max(max(b0, b1), max(b2, b3))


@_stage
def best_point(sums: np.ndarray, K: int) -> int:
    """The point of the largest pair in ``sums`` (the first, if tied): of the pair, the
    one where S and A have the same sign."""
    best, at = -1.0, 0
    for k in range(sums.shape[1]):
        v = abs(sums[0, k]) + abs(sums[1, k])
        if v > best:
            best = v
            at = k
    return at if sums[0, at] * sums[1, at] >= 0.0 else K - 1 - at


parabola_peak = _jit(_parabola_peak)


@_stage
def value_at(shapes: np.ndarray, q: np.ndarray, k: int, p: int) -> float:
    """``|sum_n phi_n(x_k) q_n|`` at point k for column p of ``q``."""
    acc = 0.0
    for n in range(shapes.shape[1]):
        acc += shapes[k, n] * q[n, p]
    return abs(acc)


@_stage
def peak_bounds(
    phi_max: np.ndarray,
    runs: np.ndarray,
    scale: np.ndarray,
    q: np.ndarray,
    ddq: np.ndarray,
    bound: np.ndarray,
) -> None:
    """The bound B (eq. M16) of |w| and |w''| for every output column, formed from the
    integrated columns ``q``, ``q''`` through the superposition (M24) without storing
    the output columns: each stretch of ``runs`` is one loop over contiguous columns."""
    N = q.shape[0]
    bw, ba = bound[0], bound[1]
    for p in range(bw.shape[0]):
        bw[p] = 0.0
        ba[p] = 0.0
    for r in range(runs.shape[0]):
        j0, j1, b0 = runs[r, 0], runs[r, 1], runs[r, 2]
        s = scale[j0]
        off = b0 - j0
        for n in range(N):
            # The factor covers rounding: the bound must never fall below a computed peak.
            c = phi_max[n] * (1.0 + 1e-12)
            if s == 1.0:
                for j in range(j0, j1):
                    bw[j] += c * abs(q[n, j + off])
                    ba[j] += c * abs(ddq[n, j + off])
            else:
                x0 = q[n, 0]
                a0 = ddq[n, 0]
                for j in range(j0, j1):
                    bw[j] += c * abs(x0 + s * (q[n, j + off] - x0))
                    ba[j] += c * abs(a0 + s * (ddq[n, j + off] - a0))


@_stage
def update_peaks(
    t: float, refine: bool, pk: Peaks, q: np.ndarray, ddq: np.ndarray, bound: np.ndarray
) -> None:
    """Running peaks of |w| and |w''| over the points (eqs. M15, M16, M20).

    The bound ``B = sum_n |q_n| max_k |phi_n(x_k)|`` (eq. M16) is cheap and never below
    the true maximum over the points, so the points are only searched for the
    profiles whose bound exceeds their largest sample. The peak is then refined between
    the samples by the parabola through the largest sample and its two neighbours in time
    at the same point (M20), unless the largest sample is at a support crossing
    (``not refine``), where the acceleration has a corner.
    """
    N, P = q.shape
    # Arrays passed to a call are read out of ``pk`` once: a field read inside the loops
    # counted a reference to it at every call (atomic, about 9 ns each here).
    shapes, half, sums, q_last, ddq_last = pk.shapes, pk.half, pk.sums, pk.q_last, pk.ddq_last
    K = shapes.shape[0]
    for p in range(P):  # the sample after the largest one has come: refine
        if pk.w_pending[p]:
            pk.w_peak[p] = parabola_peak(
                pk.w_t_before[p],
                pk.w_before[p],
                pk.w_time[p],
                pk.w[p],
                t,
                value_at(shapes, q, pk.w_point[p], p),
            )
        pk.w_pending[p] = False
        if pk.a_pending[p]:
            pk.a_peak[p] = parabola_peak(
                pk.a_t_before[p],
                pk.a_before[p],
                pk.a_time[p],
                pk.a[p],
                t,
                value_at(shapes, ddq, pk.a_point[p], p),
            )
        pk.a_pending[p] = False
    bw, ba = bound[0], bound[1]
    for p in range(P):
        bw[p] = 0.0
        ba[p] = 0.0
    for n in range(N):
        # The factor covers rounding: the bound must never fall below a computed peak.
        c = pk.phi_max[n] * (1.0 + 1e-12)
        for p in range(P):
            bw[p] += c * abs(q[n, p])
            ba[p] += c * abs(ddq[n, p])
    # Deflection and acceleration are written out rather than shared through a helper:
    # a call per quantity here (or nested per-quantity tuples) made the kernel 20-28 %
    # slower in benchmarks/bench_kernel.py.
    for p in range(P):
        if bw[p] > pk.w[p]:
            val = pair_sums(half, sums, q, p)
            if val > pk.w[p]:
                at = best_point(sums, K)
                pk.w[p] = pk.w_peak[p] = val
                pk.w_point[p] = at
                pk.w_time[p] = t
                pk.w_before[p] = value_at(shapes, q_last, at, p)
                pk.w_t_before[p] = pk.t_last[0]
                pk.w_pending[p] = refine
        if ba[p] > pk.a[p]:
            val = pair_sums(half, sums, ddq, p)
            if val > pk.a[p]:
                at = best_point(sums, K)
                pk.a[p] = pk.a_peak[p] = val
                pk.a_point[p] = at
                pk.a_time[p] = t
                pk.a_before[p] = value_at(shapes, ddq_last, at, p)
                pk.a_t_before[p] = pk.t_last[0]
                pk.a_pending[p] = refine
    for n in range(N):
        for p in range(P):
            q_last[n, p] = q[n, p]
            ddq_last[n, p] = ddq[n, p]


@_stage
def update_superposed_peaks(
    t: float,
    refine: bool,
    pk: Peaks,
    runs: np.ndarray,
    base: np.ndarray,
    scale: np.ndarray,
    q: np.ndarray,
    ddq: np.ndarray,
    bound: np.ndarray,
) -> None:
    """Running peaks of |w| and |w''| over the points (eqs. M15, M16, M20) of every output
    column, from the integrated columns ``q``, ``q''`` (eq. M24).

    The bound ``B = sum_n |q_n| max_k |phi_n(x_k)|`` (eq. M16) is cheap and never below
    the true maximum over the points, so the points are only searched for the
    columns whose bound exceeds their largest sample; only those columns are formed
    (``column``). The peak is then refined between the samples by the parabola through
    the largest sample and its two neighbours in time at the same point (M20), unless
    the largest sample is at a support crossing (``not refine``), where the acceleration
    has a corner.
    """
    N = q.shape[0]
    P = bound.shape[1]
    # Read out of ``pk`` once (see update_peaks).
    shapes, half, sums, q_last, ddq_last, col = pk.shapes, pk.half, pk.sums, pk.q_last, pk.ddq_last, pk.column
    K = shapes.shape[0]
    for p in range(P):  # the sample after the largest one has come: refine
        if pk.w_pending[p]:
            column(q, base, scale, p, col)
            now = value_at(shapes, col, pk.w_point[p], 0)
            pk.w_peak[p] = parabola_peak(pk.w_t_before[p], pk.w_before[p], pk.w_time[p], pk.w[p], t, now)
        pk.w_pending[p] = False
        if pk.a_pending[p]:
            column(ddq, base, scale, p, col)
            now = value_at(shapes, col, pk.a_point[p], 0)
            pk.a_peak[p] = parabola_peak(pk.a_t_before[p], pk.a_before[p], pk.a_time[p], pk.a[p], t, now)
        pk.a_pending[p] = False
    peak_bounds(pk.phi_max, runs, scale, q, ddq, bound)
    bw, ba = bound[0], bound[1]
    # Deflection and acceleration are written out rather than shared through a helper:
    # a call per quantity here (or nested per-quantity tuples) made the kernel 20-28 %
    # slower in benchmarks/bench_kernel.py.
    for p in range(P):
        if bw[p] > pk.w[p]:
            column(q, base, scale, p, col)
            val = pair_sums(half, sums, col, 0)
            if val > pk.w[p]:
                at = best_point(sums, K)
                pk.w[p] = pk.w_peak[p] = val
                pk.w_point[p] = at
                pk.w_time[p] = t
                column(q_last, base, scale, p, col)
                pk.w_before[p] = value_at(shapes, col, at, 0)
                pk.w_t_before[p] = pk.t_last[0]
                pk.w_pending[p] = refine
        if ba[p] > pk.a[p]:
            column(ddq, base, scale, p, col)
            val = pair_sums(half, sums, col, 0)
            if val > pk.a[p]:
                at = best_point(sums, K)
                pk.a[p] = pk.a_peak[p] = val
                pk.a_point[p] = at
                pk.a_time[p] = t
                column(ddq_last, base, scale, p, col)
                pk.a_before[p] = value_at(shapes, col, at, 0)
                pk.a_t_before[p] = pk.t_last[0]
                pk.a_pending[p] = refine
    # The previous sample is kept of the integrated columns only: fewer than the output
    # columns when they are superposed.
    for n in range(N):
        for p in range(q.shape[1]):
            q_last[n, p] = q[n, p]
            ddq_last[n, p] = ddq[n, p]


@_stage
def free_vibration_below_peaks(md: Modes, q: np.ndarray, dq: np.ndarray, pk: Peaks, zeta: float) -> bool:
    """True when no future free vibration can exceed any profile's running peaks (eq. M17).

    With no axle on the bridge each mode vibrates freely and its energy
    ``(q'^2 + omega^2 q^2) / 2`` cannot grow (exactly, and for both integrators), so
    ``|q| <= A = sqrt(q^2 + (q' / omega)^2)`` and ``|q''| <= (1 + 2 zeta) omega^2 A`` from now on.
    """
    N, P = q.shape
    for p in range(P):
        if pk.w_pending[p] or pk.a_pending[p]:
            return False
        bw = 0.0
        ba = 0.0
        for n in range(N):
            w2 = md.k[n] / md.m
            amp = math.sqrt(q[n, p] ** 2 + dq[n, p] ** 2 / w2)
            bw += pk.phi_max[n] * amp
            ba += pk.phi_max[n] * (1.0 + 2.0 * zeta) * w2 * amp
        if bw * (1.0 + 1e-12) > pk.w[p] or ba * (1.0 + 1e-12) > pk.a[p]:
            return False
    return True


# --- the coefficients of a sub-step -------------------------------------------------------


@_stage
def matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Product of two small square matrices (plain loops: nothing for numba to bind)."""
    n = a.shape[0]
    out = np.zeros((n, n))
    for i in range(n):
        for k in range(n):
            aik = a[i, k]
            if aik != 0.0:
                for j in range(n):
                    out[i, j] += aik * b[k, j]
    return out


@_stage
def inverse(a: np.ndarray) -> np.ndarray:
    """Inverse of a small matrix by Gauss-Jordan elimination with partial pivoting."""
    n = a.shape[0]
    m = a.copy()
    inv = np.zeros((n, n))
    for i in range(n):
        inv[i, i] = 1.0
    for c in range(n):
        best = c
        for r in range(c + 1, n):
            if abs(m[r, c]) > abs(m[best, c]):
                best = r
        if best != c:
            for j in range(n):
                m[c, j], m[best, j] = m[best, j], m[c, j]
                inv[c, j], inv[best, j] = inv[best, j], inv[c, j]
        d = 1.0 / m[c, c]
        for j in range(n):
            m[c, j] *= d
            inv[c, j] *= d
        for r in range(n):
            if r != c:
                f = m[r, c]
                if f != 0.0:
                    for j in range(n):
                        m[r, j] -= f * m[c, j]
                        inv[r, j] -= f * inv[c, j]
    return inv


@_stage
def expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential of a small matrix: scaling and squaring of an 18-term Taylor sum
    (truncation below 1e-20 once the scaled norm is at most 1/2)."""
    n = a.shape[0]
    norm = 0.0
    for i in range(n):
        row = 0.0
        for j in range(n):
            row += abs(a[i, j])
        norm = max(norm, row)
    squarings = max(0, int(math.ceil(math.log2(norm / 0.5)))) if norm > 0.5 else 0
    x = a / 2.0**squarings
    result = np.zeros((n, n))
    term = np.zeros((n, n))
    for i in range(n):
        result[i, i] = 1.0
        term[i, i] = 1.0
    for k in range(1, 19):
        term = matmul(term, x) / k
        result += term
    for _ in range(squarings):
        result = matmul(result, result)
    return result


@_stage
def modes_for_step(md: Modes, cf: Coefficients, h: float, exact: bool) -> None:
    """Set the modal coefficients of (M9), (M11), (M14) in ``cf`` for a step of h [s]."""
    N = md.kappa.shape[0]
    pred, beta, gamma = cf.pred, cf.beta, cf.gamma
    pred[:] = 0.0
    for n in range(N):
        if not exact:
            pred[n, 0, 0], pred[n, 0, 1], pred[n, 0, 2] = 1.0, h, 0.25 * h * h
            pred[n, 1, 1], pred[n, 1, 2] = 1.0, 0.5 * h
            beta[n], gamma[n] = 0.25 * h * h, 0.5 * h
            continue
        m, c, k = md.m, md.c[n], md.k[n]
        aug = np.zeros((4, 4))  # the augmented system [q, q', F, F'] times h
        aug[0, 1] = h
        aug[1, 0], aug[1, 1], aug[1, 2] = -k / m * h, -c / m * h, h / m
        aug[2, 3] = h
        ph = expm(aug)
        g1 = ph[:2, 3] / h  # response to F_{n+1}
        g0 = ph[:2, 2] - g1  # response to F_n
        # H = (I - g1 [k, c])^-1, a 2 x 2 inverse
        a11, a12 = 1.0 - g1[0] * k, -g1[0] * c
        a21, a22 = -g1[1] * k, 1.0 - g1[1] * c
        det = a11 * a22 - a12 * a21
        hm = np.empty((2, 2))
        hm[0, 0], hm[0, 1], hm[1, 0], hm[1, 1] = a22 / det, -a12 / det, -a21 / det, a11 / det
        for r in range(2):
            pred[n, r, 0] = hm[r, 0] * (ph[0, 0] + g0[0] * k) + hm[r, 1] * (ph[1, 0] + g0[1] * k)
            pred[n, r, 1] = hm[r, 0] * (ph[0, 1] + g0[0] * c) + hm[r, 1] * (ph[1, 1] + g0[1] * c)
            pred[n, r, 2] = (hm[r, 0] * g0[0] + hm[r, 1] * g0[1]) * m
        beta[n] = (hm[0, 0] * g1[0] + hm[0, 1] * g1[1]) * m
        gamma[n] = (hm[1, 0] * g1[0] + hm[1, 1] * g1[1]) * m


@_stage
def vehicles_for_step(vh: Vehicles, cf: Coefficients, first: int, last: int, h: float) -> None:
    """Set ``D^-1`` of the integrated vehicles in ``cf`` for a step of h [s] (M12)."""
    for j in range(first, last):
        n = vh.n_int[j]
        if n:
            d = np.empty((n, n))
            for a in range(n):
                for c in range(n):
                    d[a, c] = vh.m00[j, a, c] + 0.5 * h * vh.c00[j, a, c] + 0.25 * h * h * vh.k00[j, a, c]
            d_inv = inverse(d)
            for a in range(n):
                for c in range(n):
                    cf.d_inv[j, a, c] = d_inv[a, c]


@_stage
def copy_coefficients(src: Coefficients, dst: Coefficients) -> None:
    dst.pred[:] = src.pred
    dst.beta[:] = src.beta
    dst.gamma[:] = src.gamma
    dst.d_inv[:] = src.d_inv


# --- one step and the run -----------------------------------------------------------------


@_stage
def substep(
    t: float,
    h: float,
    crossing: bool,
    v: float,
    first: int,
    last: int,
    md: Modes,
    cf: Coefficients,
    vh: Vehicles,
    ax: Axles,
    rl: Rail,
    st: State,
    pk: Peaks,
    op: Operator,
    wk: Work,
    mx: Mix,
) -> None:
    """One (sub-)step ``t - h -> t``: the operator, then the profile stages."""
    build_operator(t, h, v, first, last, md, cf, vh, ax, rl, op)
    # A sample at a crossing holds the value just before it; the bridge's acceleration is
    # continuous there (every coupling term carries phi(xi) = 0) but has a corner, so a
    # peak at that sample is not refined, while one next to it is (its branch is smooth).
    refine = not crossing
    predict_modes(md, cf, st, wk)
    for j in range(first, last):
        predict_vehicle(j, h, vh, st, wk)
    for j in range(first, last):
        for i in range(vh.axle_lo[j], vh.axle_hi[j]):
            wheel_input(i, v, op, rl, wk)
            add_axle_rows(i, j, vh, ax, wk)
            if op.on[i]:
                add_axle_force(i, j, v, vh, ax, op, rl, wk)
    for j in range(first, last):
        condense_rhs(j, cf, vh, op, wk)
    solve_modes(op, wk, st.ddq)
    for j in range(first, last):
        correct_vehicle(j, h, vh, op, st, wk)
    correct_modes(cf, st, wk)
    if mx.active:
        update_superposed_peaks(t, refine, pk, mx.runs, mx.base, mx.scale, st.q, st.ddq, wk.bound)
    else:
        update_peaks(t, refine, pk, st.q, st.ddq, wk.bound)
    pk.t_last[0] = t


@_stage
def record(r: int, st: State, hist: np.ndarray) -> None:
    N, P = st.q.shape
    for n in range(N):
        for p in range(P):
            hist[r, 0, n, p] = st.q[n, p]
            hist[r, 1, n, p] = st.dq[n, p]
            hist[r, 2, n, p] = st.ddq[n, p]


@_stage
def finite_and_bounded(q: np.ndarray, limit: float) -> bool:
    for n in range(q.shape[0]):
        for p in range(q.shape[1]):
            if not (abs(q[n, p]) <= limit):
                return False
    return True


@_jit
def run(
    v: float,
    dt: float,
    n_steps: int,
    zeta: float,
    exact: bool,
    events: np.ndarray,
    md: Modes,
    regular: Coefficients,
    cf: Coefficients,
    vh: Vehicles,
    ax: Axles,
    rl: Rail,
    st: State,
    pk: Peaks,
    op: Operator,
    wk: Work,
    mx: Mix,
    hist: np.ndarray,
    rec_every: int,
    limit: float,
) -> tuple[int, int]:
    """Integrate up to ``n_steps`` steps of ``dt`` [s].

    ``cf`` holds the coefficients of the (sub-)step being taken: those of the regular
    step (a copy of ``regular``), or, for a step that contains support crossings
    (``events`` [s], sorted), those of each sub-step ending at them (M19).
    Returns ``(bad, done)``: ``bad`` is 0, or the first
    step whose state is non-finite or beyond ``limit`` (a diverged integration);
    ``done`` the steps integrated. Without a recorded history the run ends early once
    every axle has left the bridge and the free vibration can no longer raise any peak
    (M17).
    """
    V = vh.n_int.shape[0]
    first = 0  # first vehicle still able to act on the bridge
    last = 0  # one past the last vehicle being integrated
    ev = 0
    tol = 1e-9 * dt
    copy_coefficients(regular, cf)
    cf_regular = True
    if rec_every > 0:
        record(0, st, hist)
    for step in range(1, n_steps + 1):
        t0 = (step - 1) * dt
        t1 = step * dt
        while last < V and vh.start[last] < step:
            last += 1
        while ev < events.shape[0] and events[ev] <= t0 + tol:
            ev += 1
        # One call site for ``substep``: the step's sub-steps end at the crossings
        # inside it and then at t1.
        ta = t0
        while ta < t1:
            if ev < events.shape[0] and events[ev] < t1 - tol:
                tb = events[ev]
                ev += 1
                crossing = True
            else:
                tb = t1
                crossing = ev < events.shape[0] and abs(events[ev] - t1) <= tol
            is_regular = ta == t0 and tb == t1
            h = dt if is_regular else tb - ta
            while first < V and ax.x0[vh.axle_hi[first] - 1] + v * ta > md.span:
                first += 1
            if not is_regular:
                modes_for_step(md, cf, h, exact)
                vehicles_for_step(vh, cf, first, last, h)
                cf_regular = False
            elif not cf_regular:
                copy_coefficients(regular, cf)
                cf_regular = True
            substep(tb, h, crossing, v, first, last, md, cf, vh, ax, rl, st, pk, op, wk, mx)
            ta = tb
        if (step % 64 == 0 or step == n_steps) and not finite_and_bounded(st.q, limit):
            return step, step
        if rec_every > 0 and step % rec_every == 0:
            record(step // rec_every, st, hist)
        if rec_every == 0 and first == V and step % 16 == 0:
            if not finite_and_bounded(st.q, limit):
                return step, step
            if mx.active:
                superpose(mx.runs, mx.scale, st.q, mx.q)
                superpose(mx.runs, mx.scale, st.dq, mx.dq)
            if free_vibration_below_peaks(md, mx.q, mx.dq, pk, zeta):
                return 0, step
    return 0, n_steps


# --- setting up -------------------------------------------------------------------------


def _initial_state(sys: CoupledSystem, state0: InitialState) -> State:
    """The kernel's state arrays, copied from ``state0`` (bridge modes, then vehicle DOFs)."""
    N, NI = sys.n_modes, sys.n_internal
    u, vel, acc = (np.ascontiguousarray(a, dtype=float) for a in state0[:3])
    P = u.shape[1]
    return State(
        u[:N].copy(),
        vel[:N].copy(),
        acc[:N].copy(),
        u[N:].copy() if NI else np.zeros((0, P)),
        vel[N:].copy() if NI else np.zeros((0, P)),
        acc[N:].copy() if NI else np.zeros((0, P)),
    )


def _vehicles(sys: CoupledSystem, start: np.ndarray) -> Vehicles:
    return Vehicles(
        sys.n_int, sys.dof_off, sys.ax_lo, sys.ax_hi, np.asarray(start, np.int64), sys.m00, sys.c00, sys.k00
    )


def _bridge_modes(sys: CoupledSystem) -> Modes:
    """Modal mass, damping and stiffness (eq. M2)."""
    mb = sys.modal_mass
    return Modes(
        float(sys.span),
        float(mb),
        2.0 * sys.zeta * mb * sys.omega,
        mb * sys.omega**2,
        np.arange(1, sys.n_modes + 1) * math.pi / sys.span,
    )


def _regular_coefficients(sys: CoupledSystem) -> Coefficients:
    """The coefficients of the regular step: the modes' (M9, M11, M14) and the vehicle
    blocks' ``D_j^-1`` (M12), inverted once."""
    pred, beta, gamma = bridge_coefficients(sys)
    dt = sys.dt
    d_inv = np.zeros_like(sys.m00)
    for j in range(sys.n_int.size):
        n = int(sys.n_int[j])
        if n:
            d = sys.m00[j, :n, :n] + dt / 2 * sys.c00[j, :n, :n] + dt * dt / 4 * sys.k00[j, :n, :n]
            d_inv[j, :n, :n] = np.linalg.inv(d)
    return Coefficients(pred, beta, gamma, d_inv)


def _peak_buffers(shapes: np.ndarray, out: dict[str, np.ndarray], mx: Mix, st: State) -> Peaks:
    """The peak tracking state of the output columns; its result arrays are those of
    ``out``, filled in place."""
    P = mx.q.shape[1]
    first = shapes[: (shapes.shape[0] + 1) // 2].T
    # padded to six modes for the vectorised search (zero rows add nothing)
    half = np.zeros((max(6, first.shape[0]), first.shape[1]))
    half[: first.shape[0]] = first
    return Peaks(
        shapes,
        half,
        np.zeros((2, half.shape[1])),
        np.abs(shapes).max(axis=0),
        np.zeros(P),
        np.zeros(P),
        out["deflection_point"],
        out["acceleration_point"],
        out["deflection_time"],
        out["acceleration_time"],
        out["peak_deflection"],
        out["peak_acceleration"],
        np.zeros(P),
        np.zeros(P),
        np.zeros(P),
        np.zeros(P),
        np.zeros(P, np.bool_),
        np.zeros(P, np.bool_),
        st.q.copy(),
        st.ddq.copy(),
        np.zeros(1),
        np.zeros((shapes.shape[1], 1)),
    )


def _operator_arrays(sys: CoupledSystem) -> Operator:
    N, A = sys.n_modes, sys.x0.size
    V, nmax = sys.m00.shape[0], sys.m00.shape[1]
    return Operator(
        np.zeros(A, np.bool_),
        np.zeros(A, np.int64),
        np.zeros(A),
        np.zeros((A, N)),
        np.zeros((A, N)),
        np.zeros((A, N)),
        np.zeros((N, N)),
        np.zeros((N, N)),
        np.zeros(N, np.int64),
        np.zeros((V, N, nmax)),
        np.zeros((V, nmax, N)),
        np.zeros((V, nmax, N)),
        np.zeros(V, np.bool_),
    )


def _work_arrays(sys: CoupledSystem, P: int, p_out: int) -> Work:
    """Scratch arrays for one step, allocated once."""
    N, NI = sys.n_modes, sys.n_internal
    return Work(
        np.empty((N, P)),
        np.empty((N, P)),
        np.empty((N, P)),
        np.empty((NI, P)),
        np.empty((NI, P)),
        np.empty((NI, P)),
        np.empty((NI, P)),
        np.empty(P),
        np.empty(P),
        np.empty(P),
        np.empty((2, p_out)),
    )


def _superposed(x: np.ndarray, base: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Output columns (last axis) of ``x`` as :func:`superpose` forms them in the run (M24),
    to the same bits: the start state, and a recorded history afterwards."""
    x0, xb = x[..., :1], x[..., base]
    return np.ascontiguousarray(np.where(scale == 1.0, xb, x0 + scale * (xb - x0)))


def _mix(st: State, superposition: tuple[np.ndarray, np.ndarray] | None) -> Mix:
    """The output columns (eq. M24): the integrated ones themselves, or superpositions."""
    if superposition is None:
        P = st.q.shape[1]
        return Mix(False, np.arange(P), np.ones(P), np.zeros((0, 3), np.int64), st.q, st.dq)
    base = np.ascontiguousarray(superposition[0], np.int64)
    scale = np.ascontiguousarray(superposition[1], float)
    if base.ndim != 1 or base.shape != scale.shape or base.size == 0:
        raise ValueError("superposition: base and scale must be two 1-D arrays of the same length")
    if base.min() < 0 or base.max() >= st.q.shape[1] or not np.all(np.isfinite(scale)):
        raise ValueError("superposition: base must index the integrated columns, scale be finite")
    arrays = [_superposed(x, base, scale) for x in st[:2]]
    # a new stretch wherever the base does not advance by one or the factor changes
    cut = np.flatnonzero((np.diff(base) != 1) | (np.diff(scale) != 0.0)) + 1
    j0 = np.concatenate([[0], cut])
    j1 = np.concatenate([cut, [base.size]])
    runs = np.stack([j0, j1, base[j0]], axis=1).astype(np.int64)
    return Mix(True, base, scale, runs, *arrays)


def integrate(
    sys: CoupledSystem,
    excitation: WheelInput,
    state0: InitialState,
    points: np.ndarray,
    record: bool = False,
    superposition: tuple[np.ndarray, np.ndarray] | None = None,
) -> PeakResult:
    """Integrate all profiles of one speed with the compiled kernel.

    Parameters
    ----------
    sys : CoupledSystem
    excitation : WheelInput
        Wheel input grid, P columns.
    state0 : (u, v, a, start)
        Initial state, each (n_dof, P), and the vehicles' start steps, from
        :func:`railbridge.system.initial_state`.
    points : ndarray
        Evaluation points for the peaks [m], symmetric about midspan.
    record : bool
        Also return the modal history ``history[step, (q, q', q''), mode, profile]``.
    superposition : (base, scale), optional
        Output columns as superpositions of the integrated ones (eq. M24): output column
        j is ``c_0 + scale[j] (c_base[j] - c_0)``, column 0 being the perfect rail. The
        model is linear in the rail, so this is the response to ``scale[j]`` times the
        profile of column ``base[j]``. Default: the integrated columns themselves.

    Returns
    -------
    PeakResult
        Peak deflection [m] and acceleration [m/s^2] per output column, the index of the point
        and the time [s] where each occurred, the steps integrated (fewer than
        ``sys.n_steps`` when the free vibration ended early) and, if recorded, the history.
    """
    N, P = sys.n_modes, excitation.n_profiles
    points = np.asarray(points, float)
    if not np.allclose(points + points[::-1], sys.span, rtol=0, atol=1e-9 * sys.span):
        raise ValueError("kernel evaluation points must be symmetric about midspan")
    dt = sys.dt
    st = _initial_state(sys, state0)
    regular = _regular_coefficients(sys)
    mx = _mix(st, superposition)
    out = empty_peaks(mx.q.shape[1])
    pk = _peak_buffers(np.ascontiguousarray(sys.mode_shapes(points)), out, mx, st)
    hist = np.zeros((sys.n_steps + 1, 3, N, P)) if record else np.zeros((1, 3, N, P))
    bad, done = run(
        float(sys.speed),
        float(dt),
        int(sys.n_steps),
        float(sys.zeta),
        sys.integrator == "exact-modal",
        support_crossings(sys),
        _bridge_modes(sys),
        regular,
        Coefficients(*(np.zeros_like(a) for a in regular)),
        _vehicles(sys, state0[3]),
        Axles(sys.x0, sys.mw, sys.kww, sys.cww, sys.static_loads, sys.k0w, sys.c0w),
        Rail(float(excitation.x_start), float(excitation.h), excitation.data),
        st,
        pk,
        _operator_arrays(sys),
        _work_arrays(sys, P, mx.q.shape[1]),
        mx,
        hist,
        1 if record else 0,
        divergence_limit(sys),
    )
    if bad:
        raise NumericalError(
            f"integration diverged or became non-finite at t = {bad * dt:.4g} s "
            f"(L = {sys.span:g} m, v = {sys.speed:g} m/s, dt = {dt:.3g} s)"
        )
    if record and mx.active:
        hist = _superposed(hist, mx.base, mx.scale)
    return PeakResult(**out, steps=done, history=hist if record else None)
