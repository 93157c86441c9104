"""The coupled vehicle–bridge system: assembly, initial state, time-step rule, NumPy path.

Formulation (component mode synthesis, paper §2.4, after Biondi et al. 2005).
The unknowns are the bridge modal coordinates ``q`` (N) and the internal DOFs
``y0`` of every vehicle; the wheels are eliminated by the contact constraint
(no lift-off, wheel and rail rigid)::

    yw_i   = phi(xi_i) . q + r(xi_i)
    yw_i'  = phi . q' + v phi' . q + v r'
    yw_i'' = phi . q'' + 2 v phi' . q' + v^2 phi'' . q + v^2 r''

with ``xi_i = x0_i + v t`` the position of axle i (``phi = 0`` off the bridge,
where the track is rigid). Substituting into the vehicle equations
(:mod:`railbridge.vehicles`) and the modal bridge equations
``Mb q'' + Cb q' + Kb q = sum_i phi_i R_i`` gives the time-dependent system
``M(t) y'' + C(t) y' + K(t) y = f(t)`` whose blocks are written out in
:func:`assemble`. All terms of the constraint are kept, including the
convective ones in ``v phi'`` and ``v^2 phi''`` and the wheelset inertia.

Newmark's average acceleration rule (gamma = 1/2, beta = 1/4) is applied in
acceleration form: with ``u~ = u + dt u' + dt^2/4 u''`` and
``v~ = u' + dt/2 u''``, ``(M + dt/2 C + dt^2/4 K) a = f - C v~ - K u~`` at
``t_{n+1}``. Vehicles are coupled only through the bridge modes, so the
numba kernel (:mod:`railbridge.kernel`) condenses the constant vehicle blocks
onto the N bridge modes (a Schur complement); this module keeps the plain dense
path it is tested against.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .bridge import Bridge, sine_modes
from .irregularity import HarmonicProfiles, TabulatedProfile
from .options import DEFAULT_INTEGRATOR, INTEGRATORS
from .trains import Train
from .vehicles import natural_frequencies

__all__ = [
    "InitialState",
    "PeakResult",
    "CoupledSystem",
    "WheelInput",
    "build_system",
    "auto_time_step",
    "wheel_input",
    "initial_state",
    "activation_steps",
    "assemble",
    "integrate_numpy",
    "support_crossings",
    "axles_on",
    "STEPS_PER_PERIOD",
]

#: Default number of time steps per period of the fastest relevant vibration, per integrator.
STEPS_PER_PERIOD = {"newmark": 50, "exact-modal": 13}


@dataclass(frozen=True)
class CoupledSystem:
    """Arrays that define one bridge + train at one speed (the kernel's input)."""

    span: float
    speed: float
    dt: float
    n_steps: int
    modal_mass: float
    omega: np.ndarray  # (N,)
    zeta: float
    # vehicles
    n_int: np.ndarray  # (V,) internal DOFs per vehicle
    dof_off: np.ndarray  # (V,) offset of each vehicle's DOFs in the internal vector
    ax_lo: np.ndarray  # (V,) first axle index of each vehicle
    ax_hi: np.ndarray  # (V,) one past the last axle
    m00: np.ndarray  # (V, n, n) padded
    c00: np.ndarray
    k00: np.ndarray
    # axles
    x0: np.ndarray  # (A,) axle positions at t = 0 [m]
    mw: np.ndarray
    kww: np.ndarray
    cww: np.ndarray
    static_loads: np.ndarray
    k0w: np.ndarray  # (A, n) column of the vehicle's K0w for this axle
    c0w: np.ndarray
    integrator: str = "newmark"

    @property
    def n_modes(self) -> int:
        return self.omega.size

    @property
    def n_internal(self) -> int:
        return int(self.n_int.sum())

    @property
    def n_dof(self) -> int:
        return self.n_modes + self.n_internal

    @property
    def times(self) -> np.ndarray:
        return np.arange(self.n_steps + 1) * self.dt

    def mode_shapes(self, x: np.ndarray, derivative: int = 0) -> np.ndarray:
        """Mode shapes (or derivatives) at ``x``, zero off the bridge, shape x.shape + (N,)."""
        return sine_modes(x, self.span, self.n_modes, derivative)


@functools.lru_cache(maxsize=256)
def vehicle_frequency_max(train: Train) -> float:
    """Highest natural frequency of any vehicle of the train on a rigid rail [Hz].

    Cached: the time-step rule asks for it once per speed.
    """
    fmax = 0.0
    for v in set(train.vehicles):
        for _, f, _ in natural_frequencies(v):
            fmax = max(fmax, f)
    return fmax


#: Bridge frequencies the exact-modal step must sample ("capped", the default rule, or the
#: candidates it was chosen from: "f1", "30Hz", "f3", "fN"); see :func:`resolved_frequency`.
EXACT_MODAL_BAND = "capped"

#: The exact-modal rule (eq. M18, docs/model.md): the highest mode ``f_N`` is resolved in
#: full up to EXACT_MODAL_CAP [Hz] (13 steps per period, 2031.25 steps per second at the
#: cap); above it the resolved bridge frequency stays at the cap until
#: EXACT_MODAL_FRACTION f_N exceeds it (12 steps per period of f_N). Both were chosen on the
#: accuracy grid of benchmarks/bench_accuracy.py and confirmed on a second grid of other
#: spans, masses, damping, speeds and profiles (``--holdout``), and on both grids again with
#: 60 other profiles each (``--profiles 60 --seed``).
EXACT_MODAL_CAP = 156.25
EXACT_MODAL_FRACTION = 12.0 / 13.0


def resolved_frequency(
    bridge: Bridge,
    train: Train,
    speed: float,
    shortest_wavelength: float,
    integrator: str = "newmark",
    band: str | None = None,
) -> float:
    """The fastest vibration the time step must resolve [Hz].

    ``newmark``: the largest of the highest bridge mode ``N^2 f1``, the highest vehicle
    natural frequency (wheels fixed) and the irregularity's highest excitation frequency
    ``v / lambda_min``; Newmark's period error grows with ``(omega dt)^2`` in every mode.

    ``exact-modal``: the bare bridge modes are propagated exactly, so only the vehicles,
    the excitation and the bridge response that the coupling and the peak search must
    resolve count: ``band`` selects which bridge frequency that is (default
    :data:`EXACT_MODAL_BAND`). The default, ``"capped"``, is ``f_N`` up to
    :data:`EXACT_MODAL_CAP`, then ``max(EXACT_MODAL_CAP, EXACT_MODAL_FRACTION f_N)``:
    a stiff bridge's highest mode, far above the excitation, needs fewer steps per period
    than one inside it (measured, docs/model.md *Time step*).
    """
    f = bridge.frequencies
    f_vehicle = vehicle_frequency_max(train)
    f_rail = speed / shortest_wavelength if shortest_wavelength > 0 else 0.0
    if integrator == "newmark":
        f_bridge = float(f[-1])
    else:
        band = band or EXACT_MODAL_BAND
        f_bridge = {
            "f1": f[0],
            "30Hz": min(f[-1], max(30.0, f[0])),
            "f3": f[min(2, f.size - 1)],
            "fN": f[-1],
            "capped": min(f[-1], max(EXACT_MODAL_CAP, EXACT_MODAL_FRACTION * f[-1])),
        }[band]
    return float(max(f_bridge, f_vehicle, f_rail))


def auto_time_step(
    bridge: Bridge,
    train: Train,
    speed: float,
    shortest_wavelength: float,
    steps_per_period: int | None = None,
    integrator: str = DEFAULT_INTEGRATOR,
) -> float:
    """The automatic time step ``dt = 1 / (n f_max)`` [s].

    ``n = steps_per_period`` (default :data:`STEPS_PER_PERIOD` of the integrator) and
    ``f_max`` from :func:`resolved_frequency`.
    """
    if steps_per_period is None:
        steps_per_period = STEPS_PER_PERIOD[integrator]
    return 1.0 / (
        steps_per_period * resolved_frequency(bridge, train, speed, shortest_wavelength, integrator)
    )


def bridge_coefficients(
    sys: CoupledSystem, dt: float | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-mode update ``q = P @ (q, q', q'')_n + beta q''_{n+1}``, ``q' = ... + gamma q''``.

    Returns ``(P, beta, gamma)`` with P of shape (N, 2, 3): row 0 is the
    displacement predictor, row 1 the velocity predictor.

    ``newmark``: the average acceleration rule, ``P = [[1, dt, dt^2/4], [0, 1, dt/2]]``,
    ``beta = dt^2/4``, ``gamma = dt/2``.

    ``exact-modal``: each bare bridge mode ``m q'' + c q' + k q = F`` is
    propagated exactly for a force F varying linearly over the step (the
    Nigam-Jennings idea, here from the matrix exponential of the augmented
    system). Writing ``F = m q'' + c q' + k q`` at both ends of the step turns
    that into the same predictor-corrector form, so the coupled solve is
    unchanged. Uncoupled modes then carry no period error at any step size.

    ``dt`` [s] defaults to the system's step (a shorter one serves the sub-steps at
    the support crossings, :func:`support_crossings`).
    """
    N = sys.n_modes
    dt = sys.dt if dt is None else float(dt)
    pm = np.zeros((N, 2, 3))
    if sys.integrator == "newmark":
        pm[:, 0] = (1.0, dt, dt * dt / 4)
        pm[:, 1] = (0.0, 1.0, dt / 2)
        return pm, np.full(N, dt * dt / 4), np.full(N, dt / 2)
    import scipy.linalg

    m = sys.modal_mass
    beta, gamma = np.empty(N), np.empty(N)
    for n, w in enumerate(sys.omega):
        c, k = 2 * sys.zeta * m * w, m * w * w
        aug = np.zeros((4, 4))
        aug[0, 1] = 1.0
        aug[1, 0], aug[1, 1], aug[1, 2] = -k / m, -c / m, 1.0 / m
        aug[2, 3] = 1.0
        phi = scipy.linalg.expm(aug * dt)
        e, g_f, g_g = phi[:2, :2], phi[:2, 2], phi[:2, 3]
        g1 = g_g / dt  # response to F_{n+1}
        g0 = g_f - g1  # response to F_n
        # z_{n+1} = e z_n + g0 F_n + g1 F_{n+1},  F = m a + c v + k u at both ends
        h = np.linalg.inv(np.eye(2) - np.outer(g1, (k, c)))
        pm[n, :, 0] = h @ (e[:, 0] + g0 * k)
        pm[n, :, 1] = h @ (e[:, 1] + g0 * c)
        pm[n, :, 2] = h @ (g0 * m)
        beta[n], gamma[n] = h @ (g1 * m)
    return pm, beta, gamma


def support_crossings(sys: CoupledSystem) -> np.ndarray:
    """Times [s] at which an axle enters or leaves the bridge, sorted, within the run.

    A mode's force has a kink there (``phi_n`` starts from zero with slope ``kappa_n``);
    both integrators end a sub-step at every crossing, so that the force, linear over
    each (sub-)step, follows the kink instead of cutting it (docs/model.md, eq. M19).
    """
    t = np.concatenate([-sys.x0, sys.span - sys.x0]) / sys.speed
    t_end = sys.n_steps * sys.dt
    return np.unique(t[(t > 0.0) & (t < t_end)])


def axles_on(sys: CoupledSystem, t_end: float, h: float) -> np.ndarray:
    """Which axles act on the bridge during the (sub-)step ``(t_end - h, t_end]``.

    Decided at the step's midpoint, so that an axle crossing a support exactly at a
    step boundary (the sub-steps end there) is off on one side and on on the other.
    """
    x_mid = sys.x0 + sys.speed * (t_end - 0.5 * h)
    return (x_mid >= 0.0) & (x_mid <= sys.span)


def _shapes_on(sys: CoupledSystem, t: float, on: np.ndarray) -> tuple[np.ndarray, ...]:
    """phi, phi', phi'' of every axle at time t (A, N), zero for axles not on the bridge."""
    return axle_shapes(sys, sys.x0 + sys.speed * t, on)


def axle_shapes(sys: CoupledSystem, xi: np.ndarray, on: np.ndarray) -> tuple[np.ndarray, ...]:
    """phi, phi', phi'' (len(xi), N) at axle positions ``xi`` [m] (eq. M1), zero where
    ``on`` is False (the rigid track off the span)."""
    k = np.arange(1, sys.n_modes + 1) * math.pi / sys.span
    arg = xi[:, None] * k
    m = on[:, None].astype(float)
    return np.sin(arg) * m, k * np.cos(arg) * m, -(k**2) * np.sin(arg) * m


def divergence_limit(sys: CoupledSystem) -> float:
    """Largest credible modal displacement [m]: a tenth of the span.

    A bridge mode beyond it (or a non-finite value) means the integration has
    diverged; the integrators stop with :class:`railbridge.errors.NumericalError`.
    """
    return 0.1 * sys.span


def build_system(
    bridge: Bridge,
    train: Train,
    speed: float,
    dt: float,
    approach: float = 0.0,
    free_vibration: float = 1.0,
    integrator: str = "newmark",
) -> CoupledSystem:
    """Assemble the kernel arrays for one speed.

    The first axle starts ``approach`` metres before the bridge entry; the run
    ends ``free_vibration`` seconds after the last axle has left the bridge.
    """
    if not (speed > 0 and math.isfinite(speed)):
        raise ValueError(f"speed must be positive [m/s], got {speed!r}")
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
    mats = train.matrices()
    axles = train.axle_positions
    x0 = -(approach + (axles - axles[0]))
    t_end = (approach + (axles[-1] - axles[0]) + bridge.span) / speed + free_vibration
    n_steps = int(math.ceil(t_end / dt - 1e-9))
    nmax = max([m.n_internal for m in mats] + [1])
    V, A = len(mats), axles.size
    m00 = np.zeros((V, nmax, nmax))
    c00, k00 = np.zeros_like(m00), np.zeros_like(m00)
    k0w, c0w = np.zeros((A, nmax)), np.zeros((A, nmax))
    n_int = np.array([m.n_internal for m in mats], np.int64)
    dof_off = np.concatenate([[0], np.cumsum(n_int)[:-1]]).astype(np.int64)
    n_ax = np.array([m.n_axles for m in mats], np.int64)
    ax_lo = np.concatenate([[0], np.cumsum(n_ax)[:-1]]).astype(np.int64)
    ax_hi = ax_lo + n_ax
    for j, m in enumerate(mats):
        n = m.n_internal
        m00[j, :n, :n], c00[j, :n, :n], k00[j, :n, :n] = m.m00, m.c00, m.k00
        k0w[ax_lo[j] : ax_hi[j], :n] = m.k0w.T
        c0w[ax_lo[j] : ax_hi[j], :n] = m.c0w.T
    cat = np.concatenate
    return CoupledSystem(
        span=bridge.span,
        speed=float(speed),
        dt=float(dt),
        n_steps=n_steps,
        modal_mass=bridge.modal_mass,
        omega=bridge.angular_frequencies.astype(float),
        zeta=bridge.damping,
        n_int=n_int,
        dof_off=dof_off,
        ax_lo=ax_lo,
        ax_hi=ax_hi,
        m00=m00,
        c00=c00,
        k00=k00,
        x0=x0,
        mw=cat([m.mww for m in mats]),
        kww=cat([m.kww for m in mats]),
        cww=cat([m.cww for m in mats]),
        static_loads=cat([m.static_loads for m in mats]),
        k0w=k0w,
        c0w=c0w,
        integrator=integrator,
    )


@dataclass(frozen=True)
class WheelInput:
    """Irregularity and its x-derivatives on a uniform grid, for every profile.

    ``data[k, g, p]`` is ``d^k r / dx^k`` of profile p at ``x = x_start + g h``.
    Both the kernel and the NumPy path interpolate it linearly, so they see
    exactly the same excitation.
    """

    x_start: float
    h: float
    data: np.ndarray  # (3, G, P)

    @property
    def n_profiles(self) -> int:
        return self.data.shape[2]

    def at(self, x: np.ndarray) -> np.ndarray:
        """Interpolated (3, len(x), P) values at positions x."""
        s = (np.asarray(x, float) - self.x_start) / self.h
        g = np.clip(np.floor(s).astype(np.int64), 0, self.data.shape[1] - 2)
        w = (s - g)[None, :, None]
        return (1 - w) * self.data[:, g, :] + w * self.data[:, g + 1, :]


def wheel_input(
    profiles: HarmonicProfiles | TabulatedProfile | None,
    x_min: float,
    x_max: float,
    h: float,
    reference: bool = True,
) -> WheelInput:
    """Sample profiles on a grid covering ``[x_min, x_max]`` [m] with spacing h [m].

    With ``reference=True`` column 0 is the perfect rail (all zeros) and the
    profiles follow in columns 1..P.
    """
    n = int(math.ceil((x_max - x_min) / h)) + 2
    x = x_min + h * np.arange(n)
    parts = []
    if reference:
        parts.append(np.zeros((3, n, 1)))
    if isinstance(profiles, HarmonicProfiles) and profiles.n_profiles:
        parts.append(profiles.evaluate_grid(float(x_min), float(h), n))
    elif profiles is not None and profiles.n_profiles:
        parts.append(np.stack([profiles.evaluate(x, d) for d in range(3)]))
    data = np.ascontiguousarray(np.concatenate(parts, axis=2))
    return WheelInput(float(x_min), float(h), data)


def _vehicle_blocks(sys: CoupledSystem, j: int):
    n = int(sys.n_int[j])
    return (
        slice(sys.n_modes + sys.dof_off[j], sys.n_modes + sys.dof_off[j] + n),
        range(sys.ax_lo[j], sys.ax_hi[j]),
        n,
    )


def activation_steps(sys: CoupledSystem) -> np.ndarray:
    """For each vehicle, the last step at which all its axles are still on the approach."""
    first_axle = sys.x0[sys.ax_lo]
    steps = np.floor(-first_axle / (sys.speed * sys.dt) + 1e-9).astype(np.int64)
    return np.clip(steps, 0, sys.n_steps)


class InitialState(NamedTuple):
    """The state the integrators start from (a tuple: ``u, v, a, start = state``)."""

    u: np.ndarray  # (n_dof, P) displacements: bridge modes [m], then vehicle DOFs [m, rad]
    v: np.ndarray  # (n_dof, P) velocities
    a: np.ndarray  # (n_dof, P) accelerations
    start: np.ndarray  # (V,) last step each vehicle spends on the approach (closed form)


def initial_state(
    sys: CoupledSystem,
    profiles: HarmonicProfiles | TabulatedProfile | None,
    excitation: WheelInput,
    reference: bool = True,
    skip_approach: bool = True,
) -> InitialState:
    """Start state ``(u, v, a, start_step)``; u, v, a have shape (n_dof, P).

    The bridge is at rest at t = 0 (no axle is on it yet). For harmonic profiles
    each vehicle is in its exact **stationary** response to the profile on the
    rigid approach, from the vehicle's frequency response
    ``(K00 + i w C00 - w^2 M00)^-1`` per harmonic: the vehicles arrive at the
    bridge already excited and there is no start-up transient. Because that
    state is known in closed form at any time, a vehicle need not be integrated
    while it is on the approach: ``start_step[j]`` is the last step before its
    first axle reaches the bridge, and the vehicle's rows of u, v, a hold its
    state at that step. The integrators leave a vehicle alone up to that step.

    For a tabulated profile every vehicle starts at t = 0 in quasi-static
    equilibrium on the profile at rest (``start_step = 0``) and accelerations
    follow from the equations of motion at t = 0.

    ``skip_approach=False`` starts every vehicle at t = 0 instead (for checks).
    """
    P = excitation.n_profiles
    u = np.zeros((sys.n_dof, P))
    vel = np.zeros((sys.n_dof, P))
    acc = np.zeros((sys.n_dof, P))
    col = slice(1, None) if reference else slice(None)
    v = sys.speed
    hp = profiles if isinstance(profiles, HarmonicProfiles) and profiles.n_profiles > 0 else None
    harmonic = hp is not None
    start = activation_steps(sys) if harmonic and skip_approach else np.zeros(sys.n_int.size, np.int64)
    if hp is not None:
        _stationary_vehicles(sys, hp, start, u, vel, acc, col)
    elif profiles is not None and profiles.n_profiles > 0:
        for j in range(sys.n_int.size):
            rows, axr, n = _vehicle_blocks(sys, j)
            if n == 0:
                continue
            x_ax = sys.x0[list(axr)] + v * sys.dt * start[j]
            r = excitation.at(x_ax)[0]  # (a, P)
            u[rows, :] = -np.linalg.solve(sys.k00[j, :n, :n], sys.k0w[list(axr), :n].T @ r)
    if not harmonic:
        mm, cc, kk = assemble(sys, 0.0)
        f = force(sys, 0.0, excitation)
        acc = np.linalg.solve(mm, f - cc @ vel - kk @ u)
    return InitialState(u, vel, acc, start)


def _stationary_vehicles(
    sys: CoupledSystem,
    hp: HarmonicProfiles,
    start: np.ndarray,
    u: np.ndarray,
    vel: np.ndarray,
    acc: np.ndarray,
    col: slice,
) -> None:
    """Fill the vehicles' rows of ``u, vel, acc`` (columns ``col``) with their stationary
    response on the rigid approach at step ``start[j]`` (see :func:`initial_state`).

    Per harmonic j the response is ``e_j = H(w_j) sum_a g_a(w_j) exp(i Omega_j x_a)`` with
    ``H = (K00 + i w C00 - w^2 M00)^-1`` and ``g_a = -(k0w_a + i w c0w_a)``: the solves
    depend on the vehicle's matrices only, so they are done once per kind of vehicle and
    axle, and each vehicle then only weighs them with its own axle positions. The profiles'
    part, ``Re sum_j A_pj exp(i phi_pj) (e_j, i w e_j, -w^2 e_j)``, is one real matrix
    product for all vehicles (:attr:`HarmonicProfiles.phase_matrix`).
    """
    v = sys.speed
    w = hp.omega * v  # temporal frequencies of the harmonics
    shared = hp.amplitude.ndim == 1
    solved: dict[tuple[int, int, bytes], np.ndarray] = {}
    cols, where = [], []
    for j in range(sys.n_int.size):
        rows, axr, n = _vehicle_blocks(sys, j)
        if n == 0:
            continue
        m, c, k = sys.m00[j, :n, :n], sys.c00[j, :n, :n], sys.k00[j, :n, :n]
        k0w, c0w = sys.k0w[list(axr), :n].T, sys.c0w[list(axr), :n].T  # (n, a)
        kind = (n, len(axr), b"".join(a.tobytes() for a in (m, c, k, k0w, c0w)))
        if kind not in solved:
            dyn = k[None] + 1j * w[:, None, None] * c[None] - (w**2)[:, None, None] * m[None]
            solved[kind] = np.linalg.solve(dyn, -(k0w[None] + 1j * w[:, None, None] * c0w[None]))
        x_ax = sys.x0[list(axr)] + v * sys.dt * start[j]
        e = np.einsum("jna,ja->jn", solved[kind], np.exp(1j * np.outer(hp.omega, x_ax)))  # (J, n)
        if shared:
            e = e * hp.amplitude[:, None]
        cols += [e, 1j * w[:, None] * e, -(w**2)[:, None] * e]
        where.append((rows, n))
    if not cols:
        return
    x = np.hstack(cols)  # (J, 3 n per vehicle)
    uva = (hp.phase_matrix @ np.vstack([x.real, x.imag])).T
    at = 0
    for rows, n in where:
        u[rows, col], vel[rows, col], acc[rows, col] = (
            uva[at : at + n],
            uva[at + n : at + 2 * n],
            uva[at + 2 * n : at + 3 * n],
        )
        at += 3 * n


def assemble(
    sys: CoupledSystem, t: float, on: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Dense ``M(t), C(t), K(t)`` of the coupled system (bridge modes first).

    ``on`` says which axles act on the bridge (default: those within ``[0, L]`` at t).
    """
    N, nd, v = sys.n_modes, sys.n_dof, sys.speed
    mm, cc, kk = np.zeros((nd, nd)), np.zeros((nd, nd)), np.zeros((nd, nd))
    b = slice(0, N)
    mb = sys.modal_mass
    mm[b, b] = np.diag(np.full(N, mb))
    cc[b, b] = np.diag(2 * sys.zeta * mb * sys.omega)
    kk[b, b] = np.diag(mb * sys.omega**2)
    if on is None:
        xi = sys.x0 + v * t
        on = (xi >= 0.0) & (xi <= sys.span)
    phi, dphi, ddphi = _shapes_on(sys, t, on)
    for j in range(sys.n_int.size):
        rows, axr, n = _vehicle_blocks(sys, j)
        mm[rows, rows] = sys.m00[j, :n, :n]
        cc[rows, rows] = sys.c00[j, :n, :n]
        kk[rows, rows] = sys.k00[j, :n, :n]
        for i in axr:
            p, dp, ddp = phi[i], dphi[i], ddphi[i]
            mw, kw, cw = sys.mw[i], sys.kww[i], sys.cww[i]
            kv, cv = sys.k0w[i, :n], sys.c0w[i, :n]
            mm[b, b] += mw * np.outer(p, p)
            cc[b, b] += np.outer(p, 2 * v * mw * dp + cw * p)
            kk[b, b] += np.outer(p, mw * v**2 * ddp + cw * v * dp + kw * p)
            cc[b, rows] += np.outer(p, cv)
            kk[b, rows] += np.outer(p, kv)
            cc[rows, b] += np.outer(cv, p)
            kk[rows, b] += np.outer(kv, p) + np.outer(cv, v * dp)
    # moving-force vehicles (n = 0) still load the bridge through f
    return mm, cc, kk


def force(sys: CoupledSystem, t: float, excitation: WheelInput, on: np.ndarray | None = None) -> np.ndarray:
    """Right-hand side ``f(t)`` for every profile, shape (n_dof, P) (``on`` as in
    :func:`assemble`)."""
    N, v = sys.n_modes, sys.speed
    xi = sys.x0 + v * t
    if on is None:
        on = (xi >= 0.0) & (xi <= sys.span)
    phi = _shapes_on(sys, t, on)[0]
    r, rp, rpp = excitation.at(xi)  # (A, P) each
    f = np.zeros((sys.n_dof, excitation.n_profiles))
    g = (
        sys.static_loads[:, None]
        - sys.mw[:, None] * v**2 * rpp
        - sys.kww[:, None] * r
        - sys.cww[:, None] * v * rp
    )
    f[:N] = phi.T @ g
    for j in range(sys.n_int.size):
        rows, axr, n = _vehicle_blocks(sys, j)
        for i in axr:
            f[rows] -= np.outer(sys.k0w[i, :n], r[i]) + np.outer(sys.c0w[i, :n], v * rp[i])
    return f


def integrate_numpy(
    sys: CoupledSystem, excitation: WheelInput, state0: InitialState, points: np.ndarray, record: bool = False
) -> PeakResult:
    """Plain dense integration (the reference path for the kernel).

    Every step is one dense solve of (M10); a step that contains support crossings
    (:func:`support_crossings`) is split into sub-steps ending at them. Returns the same
    :class:`PeakResult` as :func:`railbridge.kernel.integrate`.
    """
    u, vel, acc = (a.copy() for a in state0[:3])
    start = state0[3]
    frozen = [(_vehicle_blocks(sys, j)[0], start[j]) for j in range(sys.n_int.size)]
    held = [(rows, u[rows].copy(), vel[rows].copy(), acc[rows].copy()) for rows, _ in frozen]
    dt = sys.dt
    N, P = sys.n_modes, excitation.n_profiles
    shapes = sys.mode_shapes(points)  # (n_pts, N)
    events = support_crossings(sys)
    tol = 1e-9 * dt
    coefficients: dict[float, tuple] = {}

    def coeffs(h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if h not in coefficients:
            pm, bet, gam = bridge_coefficients(sys, h)
            coefficients[h] = (
                pm,
                np.concatenate([bet, np.full(sys.n_internal, h * h / 4)]),
                np.concatenate([gam, np.full(sys.n_internal, h / 2)]),
            )
        return coefficients[h]

    out = empty_peaks(P)
    track = _peak_track(shapes @ u[:N], shapes @ acc[:N])
    hist = np.zeros((sys.n_steps + 1 if record else 1, 3, N, P))
    hist[0] = u[:N], vel[:N], acc[:N]
    ev = 0
    for step in range(1, sys.n_steps + 1):
        t0, t1 = (step - 1) * dt, step * dt
        while ev < events.size and events[ev] <= t0 + tol:
            ev += 1
        ends = []
        while ev < events.size and events[ev] < t1 - tol:
            ends.append(float(events[ev]))
            ev += 1
        ta = t0
        for tb in [*ends, t1]:
            h = dt if not ends else tb - ta
            pm, bet_all, gam_all = coeffs(h)
            ut = u + h * vel + h * h / 4 * acc
            vt = vel + h / 2 * acc
            ut[:N] = pm[:, 0, 0, None] * u[:N] + pm[:, 0, 1, None] * vel[:N] + pm[:, 0, 2, None] * acc[:N]
            vt[:N] = pm[:, 1, 0, None] * u[:N] + pm[:, 1, 1, None] * vel[:N] + pm[:, 1, 2, None] * acc[:N]
            on = axles_on(sys, tb, h)
            mm, cc, kk = assemble(sys, tb, on)
            rhs = force(sys, tb, excitation, on) - cc @ vt - kk @ ut
            acc = np.linalg.solve(mm + cc * gam_all[None, :] + kk * bet_all[None, :], rhs)
            u = ut + bet_all[:, None] * acc
            vel = vt + gam_all[:, None] * acc
            # A vehicle still on the approach keeps its closed-form start state
            # (it cannot act on the bridge before then).
            for (rows, s0), (_, u0, v0, a0) in zip(frozen, held, strict=True):
                if step <= s0:
                    u[rows], vel[rows], acc[rows] = u0, v0, a0
            # A sub-step ends at a crossing; the step's end may fall on one too.
            crossing = tb != t1 or bool(ev < events.size and abs(events[ev] - t1) <= tol)
            _update_peaks(out, shapes @ u[:N], shapes @ acc[:N], tb, track, crossing)
            ta = tb
        if not np.all(np.abs(u[:N]) <= divergence_limit(sys)):
            from .errors import NumericalError

            raise NumericalError(
                f"integration diverged or became non-finite at t = {t1:.4g} s "
                f"(L = {sys.span:g} m, v = {sys.speed:g} m/s, dt = {dt:.3g} s)"
            )
        if record:
            hist[step] = u[:N], vel[:N], acc[:N]
    return PeakResult(**out, steps=sys.n_steps, history=hist if record else None)


class PeakResult(NamedTuple):
    """What an integrator returns, per column (column 0 the perfect-rail reference).

    The peaks are over the recorded points and the whole time window.
    """

    #: (P,) largest |w| [m]
    peak_deflection: np.ndarray
    #: (P,) largest |w''| [m/s^2]
    peak_acceleration: np.ndarray
    #: (P,) index into the points where the deflection peak occurred
    deflection_point: np.ndarray
    #: (P,) time of the deflection peak [s]
    deflection_time: np.ndarray
    #: (P,) index into the points where the acceleration peak occurred
    acceleration_point: np.ndarray
    #: (P,) time of the acceleration peak [s]
    acceleration_time: np.ndarray
    #: steps integrated (fewer than ``n_steps`` when free vibration ends early, eq. M17)
    steps: int
    #: (T, 3, N, P) modal q [m], q' [m/s], q'' [m/s^2] at every step, when recorded
    history: np.ndarray | None = None


def empty_peaks(P: int) -> dict[str, np.ndarray]:
    """Zeroed peak arrays for P profiles: the integrators' working buffers, the
    :class:`PeakResult` fields but ``steps`` and ``history``."""
    return {
        "peak_deflection": np.zeros(P),
        "peak_acceleration": np.zeros(P),
        "deflection_point": np.zeros(P, np.int64),
        "deflection_time": np.zeros(P),
        "acceleration_point": np.zeros(P, np.int64),
        "acceleration_time": np.zeros(P),
    }


def parabola_peak(t0: float, y0: float, t1: float, y1: float, t2: float, y2: float) -> float:
    """Vertex of the parabola through three samples ``(t, y)`` whose middle one is the
    largest (docs/model.md, eq. M20); ``y1`` when it is not a local maximum.

    Plain Python on scalars, so that the kernel compiles this same function.
    """
    if not (y0 <= y1 and y2 <= y1 and t1 > t0 and t2 > t1):
        return y1
    h0, h1 = t1 - t0, t2 - t1
    c = ((y2 - y1) / h1 + (y0 - y1) / h0) / (h0 + h1)
    if not c < 0.0:
        return y1
    b = (y2 - y1) / h1 - c * h1
    return y1 - b * b / (4.0 * c)


def _update_peaks(
    out: dict, w: np.ndarray, a: np.ndarray, t: float, track: dict, crossing: bool = False
) -> None:
    """Largest samples over points and time, refined between samples (M20) unless the
    largest sample is at a support crossing (``crossing``), where the acceleration has a
    corner.

    ``track`` holds, per quantity, the largest sample, the value one sample earlier at its
    point and that time, whether the next sample is still to come, and the last sample.
    """
    for name, val in (("deflection", np.abs(w)), ("acceleration", np.abs(a))):
        tr = track[name]
        for p in np.nonzero(tr["pending"])[0]:
            k = out[f"{name}_point"][p]
            out[f"peak_{name}"][p] = parabola_peak(
                tr["t_before"][p], tr["before"][p], out[f"{name}_time"][p], tr["raw"][p], t, val[k, p]
            )
        tr["pending"][:] = False
        idx = np.argmax(val, axis=0)
        cols = np.arange(val.shape[1])
        best = val[idx, cols]
        better = best > tr["raw"]
        tr["raw"][better] = best[better]
        out[f"peak_{name}"][better] = best[better]
        out[f"{name}_point"][better] = idx[better]
        out[f"{name}_time"][better] = t
        tr["before"][better] = tr["last"][idx, cols][better]
        tr["t_before"][better] = tr["t_last"]
        tr["pending"][better] = not crossing
        tr["last"] = val
        tr["t_last"] = t


def _peak_track(w0: np.ndarray, a0: np.ndarray) -> dict:
    """Empty peak tracking state for :func:`_update_peaks`, from the values at t = 0."""
    P = w0.shape[1]
    return {
        name: {
            "raw": np.zeros(P),
            "before": np.zeros(P),
            "t_before": np.zeros(P),
            "pending": np.zeros(P, bool),
            "last": np.abs(v),
            "t_last": 0.0,
        }
        for name, v in (("deflection", w0), ("acceleration", a0))
    }
