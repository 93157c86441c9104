"""The batched Newmark kernel (numba): one time-varying operator serves every profile.

Same equations as :func:`railbridge.system.integrate_numpy`, organised for speed:

* All profiles (and the perfect-rail reference) are integrated together; every
  array has the profile as its last, contiguous axis, so each operation is a
  scalar coefficient times a vector over profiles and vectorises.
* The vehicle blocks of ``S = M + dt/2 C + dt^2/4 K`` are constant, so their
  inverses ``D_j^-1`` are computed once; per step the system is condensed onto
  the N bridge modes (Schur complement ``S_bb - sum_j S_bj D_j^-1 S_jb``),
  factorised once and applied to all profiles.
* A vehicle whose last axle has left the bridge can no longer act on it and is
  dropped from the integration; a vehicle still on the approach is not
  integrated either: its stationary state there is known in closed form
  (:func:`railbridge.system.initial_state`) and it enters the integration at
  the step before its first axle reaches the bridge.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .errors import NumericalError
from .system import (
    CoupledSystem,
    WheelInput,
    bridge_coefficients,
    divergence_limit,
    empty_peaks,
)

__all__ = ["integrate"]


@numba.njit(cache=True, nogil=True)
def _argmax_point(shapes, q, p):
    best = -1.0
    at = 0
    for k in range(shapes.shape[0]):
        acc = 0.0
        for n in range(shapes.shape[1]):
            acc += shapes[k, n] * q[n, p]
        if abs(acc) > best:
            best = abs(acc)
            at = k
    return at


@numba.njit(cache=True, nogil=True)
def _kernel(span, v, dt, n_steps, mb, omega, zeta, pm, bet, gam,
            n_int, dof_off, ax_lo, ax_hi, start, c00, k00, dinv,
            x0, mw, kww, cww, sload, k0w, c0w,
            gx0, gh, gdata, shapes,
            ub, vb, ab, uv, vv, av,
            pk_w, pk_a, pt_w, pt_a, st_w, st_a, hist, rec_every, limit):
    N = omega.size
    P = ub.shape[1]
    V = n_int.size
    NI = uv.shape[0]
    npts = shapes.shape[0]
    G = gdata.shape[1]
    nmax = dinv.shape[1]
    dt2 = 0.5 * dt
    dt4 = 0.25 * dt * dt
    cb = np.empty(N)
    kb = np.empty(N)
    for n in range(N):
        cb[n] = 2.0 * zeta * mb * omega[n]
        kb[n] = mb * omega[n] * omega[n]
    utb = np.empty((N, P))
    vtb = np.empty((N, P))
    utv = np.empty((NI, P))
    vtv = np.empty((NI, P))
    bb = np.empty((N, P))
    bv = np.empty((NI, P))
    g = np.empty((NI, P))
    yd = np.empty(P)
    yv = np.empty(P)
    e = np.empty(P)
    sbb = np.empty((N, N))
    sbv = np.zeros((V, N, nmax))
    svb = np.zeros((V, nmax, N))
    xm = np.zeros((V, nmax, N))
    on_veh = np.zeros(V, np.bool_)
    phi = np.empty(N)
    dphi = np.empty(N)
    ddphi = np.empty(N)
    kmode = np.empty(N)
    for n in range(N):
        kmode[n] = (n + 1) * math.pi / span
    piv = np.empty(N, np.int64)
    nhalf = (npts + 1) // 2
    mxw = np.empty(P)
    mxa = np.empty(P)
    sw = np.empty(P)
    aw_ = np.empty(P)
    sa = np.empty(P)
    aa_ = np.empty(P)
    first = 0  # first vehicle still able to act on the bridge
    last = 0  # one past the last vehicle that has left the approach
    if rec_every > 0:
        for n in range(N):
            for p in range(P):
                hist[0, 0, n, p] = ub[n, p]
                hist[0, 1, n, p] = vb[n, p]
                hist[0, 2, n, p] = ab[n, p]

    for step in range(1, n_steps + 1):
        t = step * dt
        while first < V and x0[ax_hi[first] - 1] + v * t > span:
            first += 1
        while last < V and start[last] < step:
            last += 1
        # predictors
        for n in range(N):
            for p in range(P):
                utb[n, p] = pm[n, 0, 0] * ub[n, p] + pm[n, 0, 1] * vb[n, p] + pm[n, 0, 2] * ab[n, p]
                vtb[n, p] = pm[n, 1, 0] * ub[n, p] + pm[n, 1, 1] * vb[n, p] + pm[n, 1, 2] * ab[n, p]
                bb[n, p] = -cb[n] * vtb[n, p] - kb[n] * utb[n, p]
        for n in range(N):
            for m in range(N):
                sbb[n, m] = 0.0
            sbb[n, n] = mb + gam[n] * cb[n] + bet[n] * kb[n]
        for j in range(first, last):
            nj = n_int[j]
            o = dof_off[j]
            for a in range(nj):
                for p in range(P):
                    utv[o + a, p] = uv[o + a, p] + dt * vv[o + a, p] + dt4 * av[o + a, p]
                    vtv[o + a, p] = vv[o + a, p] + dt2 * av[o + a, p]
            for a in range(nj):
                for p in range(P):
                    bv[o + a, p] = 0.0
                for c in range(nj):
                    kc = k00[j, a, c]
                    cc = c00[j, a, c]
                    if kc != 0.0 or cc != 0.0:
                        for p in range(P):
                            bv[o + a, p] -= cc * vtv[o + c, p] + kc * utv[o + c, p]
            on_veh[j] = False
            for a in range(nj):
                for n in range(N):
                    sbv[j, n, a] = 0.0
                    svb[j, a, n] = 0.0
        # axles
        for j in range(first, last):
            nj = n_int[j]
            o = dof_off[j]
            for i in range(ax_lo[j], ax_hi[j]):
                xi = x0[i] + v * t
                s = (xi - gx0) / gh
                gi = int(math.floor(s))
                if gi < 0:
                    gi = 0
                elif gi > G - 2:
                    gi = G - 2
                w1 = s - gi
                w0 = 1.0 - w1
                on = xi >= 0.0 and xi <= span
                for p in range(P):
                    yd[p] = w0 * gdata[0, gi, p] + w1 * gdata[0, gi + 1, p]
                    yv[p] = v * (w0 * gdata[1, gi, p] + w1 * gdata[1, gi + 1, p])
                if on:
                    for n in range(N):
                        sn = math.sin(kmode[n] * xi)
                        phi[n] = sn
                        dphi[n] = kmode[n] * math.cos(kmode[n] * xi)
                        ddphi[n] = -kmode[n] * kmode[n] * sn
                    for n in range(N):
                        for p in range(P):
                            yd[p] += phi[n] * utb[n, p]
                            yv[p] += phi[n] * vtb[n, p] + v * dphi[n] * utb[n, p]
                # vehicle rows
                for a in range(nj):
                    kc = k0w[i, a]
                    cc = c0w[i, a]
                    if kc != 0.0 or cc != 0.0:
                        for p in range(P):
                            bv[o + a, p] -= kc * yd[p] + cc * yv[p]
                if not on:
                    continue
                on_veh[j] = True
                m_i = mw[i]
                for p in range(P):
                    e[p] = (sload[i] - kww[i] * yd[p] - cww[i] * yv[p]
                            - m_i * v * v * (w0 * gdata[2, gi, p] + w1 * gdata[2, gi + 1, p]))
                if m_i != 0.0:
                    for n in range(N):
                        c1 = 2.0 * v * m_i * dphi[n]
                        c2 = m_i * v * v * ddphi[n]
                        for p in range(P):
                            e[p] -= c1 * vtb[n, p] + c2 * utb[n, p]
                for a in range(nj):
                    kc = k0w[i, a]
                    cc = c0w[i, a]
                    if kc != 0.0 or cc != 0.0:
                        for p in range(P):
                            e[p] -= kc * utv[o + a, p] + cc * vtv[o + a, p]
                for n in range(N):
                    for p in range(P):
                        bb[n, p] += phi[n] * e[p]
                # profile-independent operator blocks
                for n in range(N):
                    for m in range(N):
                        sbb[n, m] += phi[n] * (
                            m_i * phi[m]
                            + gam[m] * (2.0 * v * m_i * dphi[m] + cww[i] * phi[m])
                            + bet[m] * (m_i * v * v * ddphi[m] + cww[i] * v * dphi[m]
                                        + kww[i] * phi[m]))
                for a in range(nj):
                    cf = dt2 * c0w[i, a] + dt4 * k0w[i, a]
                    if cf != 0.0:
                        for n in range(N):
                            sbv[j, n, a] += phi[n] * cf
                    ca = c0w[i, a]
                    ka = k0w[i, a]
                    for n in range(N):
                        svb[j, a, n] += (gam[n] * ca * phi[n]
                                         + bet[n] * (ka * phi[n] + ca * v * dphi[n]))
        # condense the vehicles onto the bridge modes
        for j in range(first, last):
            nj = n_int[j]
            o = dof_off[j]
            for a in range(nj):
                for p in range(P):
                    g[o + a, p] = 0.0
                for c in range(nj):
                    d = dinv[j, a, c]
                    for p in range(P):
                        g[o + a, p] += d * bv[o + c, p]
            if not on_veh[j]:
                continue
            for a in range(nj):
                for n in range(N):
                    acc = 0.0
                    for c in range(nj):
                        acc += dinv[j, a, c] * svb[j, c, n]
                    xm[j, a, n] = acc
            for n in range(N):
                for m in range(N):
                    acc = 0.0
                    for a in range(nj):
                        acc += sbv[j, n, a] * xm[j, a, m]
                    sbb[n, m] -= acc
                for a in range(nj):
                    cf = sbv[j, n, a]
                    if cf != 0.0:
                        for p in range(P):
                            bb[n, p] -= cf * g[o + a, p]
        # LU with partial pivoting of the N x N condensed matrix, applied to all profiles
        for n in range(N):
            piv[n] = n
        for c in range(N):
            best = c
            for r in range(c + 1, N):
                if abs(sbb[r, c]) > abs(sbb[best, c]):
                    best = r
            if best != c:
                for m in range(N):
                    tmpv = sbb[c, m]
                    sbb[c, m] = sbb[best, m]
                    sbb[best, m] = tmpv
                for p in range(P):
                    tmpv = bb[c, p]
                    bb[c, p] = bb[best, p]
                    bb[best, p] = tmpv
            for r in range(c + 1, N):
                f = sbb[r, c] / sbb[c, c]
                for m in range(c, N):
                    sbb[r, m] -= f * sbb[c, m]
                for p in range(P):
                    bb[r, p] -= f * bb[c, p]
        for c in range(N - 1, -1, -1):
            for m in range(c + 1, N):
                f = sbb[c, m]
                for p in range(P):
                    bb[c, p] -= f * ab[m, p]
            inv = 1.0 / sbb[c, c]
            for p in range(P):
                ab[c, p] = bb[c, p] * inv
        # vehicle accelerations and correctors
        for j in range(first, last):
            nj = n_int[j]
            o = dof_off[j]
            for a in range(nj):
                for p in range(P):
                    av[o + a, p] = g[o + a, p]
                if on_veh[j]:
                    for n in range(N):
                        xv = xm[j, a, n]
                        for p in range(P):
                            av[o + a, p] -= xv * ab[n, p]
                for p in range(P):
                    uv[o + a, p] = utv[o + a, p] + dt4 * av[o + a, p]
                    vv[o + a, p] = vtv[o + a, p] + dt2 * av[o + a, p]
        for n in range(N):
            for p in range(P):
                ub[n, p] = utb[n, p] + bet[n] * ab[n, p]
                vb[n, p] = vtb[n, p] + gam[n] * ab[n, p]
        # Peaks over the evaluation points. The points are symmetric about midspan
        # and odd (even) modes are symmetric (antisymmetric), so for a mirror pair
        # w = S + A and S - A: max(|w|) over the pair is |S| + |A|.
        for p in range(P):
            mxw[p] = 0.0
            mxa[p] = 0.0
        for k in range(nhalf):
            for p in range(P):
                sw[p] = 0.0
                aw_[p] = 0.0
                sa[p] = 0.0
                aa_[p] = 0.0
            for n in range(0, N, 2):
                sh = shapes[k, n]
                for p in range(P):
                    sw[p] += sh * ub[n, p]
                    sa[p] += sh * ab[n, p]
            for n in range(1, N, 2):
                sh = shapes[k, n]
                for p in range(P):
                    aw_[p] += sh * ub[n, p]
                    aa_[p] += sh * ab[n, p]
            for p in range(P):
                mxw[p] = max(mxw[p], abs(sw[p]) + abs(aw_[p]))
                mxa[p] = max(mxa[p], abs(sa[p]) + abs(aa_[p]))
        for p in range(P):
            if mxw[p] > pk_w[p]:
                pk_w[p] = mxw[p]
                st_w[p] = step
                pt_w[p] = _argmax_point(shapes, ub, p)
            if mxa[p] > pk_a[p]:
                pk_a[p] = mxa[p]
                st_a[p] = step
                pt_a[p] = _argmax_point(shapes, ab, p)
        # Guard: stop at the first non-finite or absurd modal displacement.
        if step % 64 == 0 or step == n_steps:
            for n in range(N):
                for p in range(P):
                    x = ub[n, p]
                    if not (abs(x) <= limit):
                        return step
        if rec_every > 0 and step % rec_every == 0:
            r = step // rec_every
            for n in range(N):
                for p in range(P):
                    hist[r, 0, n, p] = ub[n, p]
                    hist[r, 1, n, p] = vb[n, p]
                    hist[r, 2, n, p] = ab[n, p]

    return 0


def integrate(sys: CoupledSystem, excitation: WheelInput, state0: tuple[np.ndarray, ...],
              points: np.ndarray, record: bool = False) -> dict[str, np.ndarray]:
    """Integrate all profiles of one speed with the compiled kernel.

    Parameters
    ----------
    sys : CoupledSystem
    excitation : WheelInput
        Wheel input grid, P columns.
    state0 : (u, v, a)
        Initial state, each (n_dof, P), from :func:`railbridge.system.initial_state`.
    points : ndarray
        Evaluation points for the peaks [m].
    record : bool
        Also return the modal history ``history[step, (q, q', q''), mode, profile]``.

    Returns
    -------
    dict
        ``peak_deflection`` [m] and ``peak_acceleration`` [m/s^2] per profile, the
        index of the point and of the step where each occurred, and ``history``.
    """
    N, P = sys.n_modes, excitation.n_profiles
    u, vel, acc = (np.ascontiguousarray(a, dtype=float) for a in state0[:3])
    start = np.asarray(state0[3], np.int64)
    ub, vb, ab = u[:N].copy(), vel[:N].copy(), acc[:N].copy()
    uv, vv, av = u[N:].copy(), vel[N:].copy(), acc[N:].copy()
    if uv.shape[0] == 0:
        uv = vv = av = np.zeros((0, P))
    dinv = np.zeros_like(sys.m00)
    dt = sys.dt
    for j in range(sys.n_int.size):
        n = int(sys.n_int[j])
        if n:
            s = sys.m00[j, :n, :n] + dt / 2 * sys.c00[j, :n, :n] + dt * dt / 4 * sys.k00[j, :n, :n]
            dinv[j, :n, :n] = np.linalg.inv(s)
    points = np.asarray(points, float)
    if not np.allclose(points + points[::-1], sys.span, rtol=0, atol=1e-9 * sys.span):
        raise ValueError("kernel evaluation points must be symmetric about midspan")
    shapes = np.ascontiguousarray(sys.mode_shapes(points))
    out = empty_peaks(P)
    hist = np.zeros((sys.n_steps + 1, 3, N, P)) if record else np.zeros((1, 3, N, P))
    pm, bet, gam = bridge_coefficients(sys)
    bad = _kernel(sys.span, sys.speed, dt, sys.n_steps, sys.modal_mass, sys.omega, sys.zeta,
            pm, bet, gam, sys.n_int, sys.dof_off, sys.ax_lo, sys.ax_hi, start, sys.c00, sys.k00, dinv,
            sys.x0, sys.mw, sys.kww, sys.cww, sys.static_loads, sys.k0w, sys.c0w,
            excitation.x_start, excitation.h, excitation.data, shapes,
            ub, vb, ab, uv, vv, av,
            out["peak_deflection"], out["peak_acceleration"], out["deflection_point"],
            out["acceleration_point"], out["deflection_step"], out["acceleration_step"],
            hist, 1 if record else 0, divergence_limit(sys))
    if bad:
        raise NumericalError(
            f"integration diverged or became non-finite at t = {bad * dt:.4g} s "
            f"(L = {sys.span:g} m, v = {sys.speed:g} m/s, dt = {dt:.3g} s)")
    if record:
        out["history"] = hist
    return out
