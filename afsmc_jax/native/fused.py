"""The fused step: one RK4 step of the paper's closed loop as one XLA FFI call (``sim.kernel``).

XLA:CPU runs the loop body as ~140 kernels per step, each a pass over the batch through memory
(docs/performance.md). ``fused_step.cpp`` does the whole step -- four stages of plant and controller -- for a tile
of W samples in the vector registers (8 float64 or 16 float32 lanes with AVX-512), one pass over memory per step.
The check after the step (status, t_fail, freeze) is done in the same call, by simulate._check_and_freeze's rule; the
loop around it (metrics, chunks, devices) is the project's, unchanged (simulate.py).

* **What it covers** (:func:`unsupported` says why not, naming the setting): the paper's loop -- plant and
  controller model ``"consistent"``, AFSMC with none of the adaptation changes, every axis actuated, two modes per
  beam in plant and controller, ``sim.method = "rk4"``, the controller inside the right-hand side
  (``sim.control_period = 0``), none of the realism options, float32 or float64, on a CPU with a C++ compiler.
  Everything else runs the XLA loop, with ``sim.kernel = "auto"`` after a warning that names why, with ``"fused"``
  as an error before anything is computed (:mod:`afsmc_jax.core.backends` chooses; this module is the backend
  :data:`BACKEND` it finds through the entry point ``afsmc_jax.backends: fused``).
* **Same numbers**: the step is numba_peer's right-hand side (the NumPy twin's operations in their order), with
  glibc's vector exp / sin / cos; it agrees with the XLA step to rounding (tests/test_fused.py: a run of the bench
  workload to 1e-9 in float64, statuses and failure times equal). Each lane computes alone, so results do not
  depend on the chunk, the batch size or the device.
* **Derivatives** go through the XLA step: the fused call is a ``jax.custom_jvp`` whose rule is ``jax.jvp`` of the
  XLA step on the same inputs, so ``grad``, ``jacfwd`` and ``vmap`` of a gradient see the XLA loop (its numbers);
  only a run that is not differentiated uses the kernel.
* **vmap**: ``vmap_method="broadcast_all"``; the kernel takes any leading axes.
"""

from __future__ import annotations

import ctypes
import functools
import math
import os

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.core import model
from afsmc_jax.core.backends import Backend
from afsmc_jax.core.controllers import ControllerSpec
from afsmc_jax.core.fuzzy import CLIP_WIDTHS
from afsmc_jax.core.realism import RealismSpec
from afsmc_jax.native import build
from afsmc_jax.native import layout as L

SOURCE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "fused_step.cpp")
_TARGETS = {np.dtype(np.float64): "afsmc_fused_step_f64", np.dtype(np.float32): "afsmc_fused_step_f32"}
_ADJOINTS = {np.dtype(np.float64): "afsmc_fused_adjoint_f64", np.dtype(np.float32): "afsmc_fused_adjoint_f32"}
# the exponent floor of the fuzzy basis, by itemsize (numpy_reference.EXP_FLOOR: exp(-300) = 5e-131 is noise)
_EXP_FLOOR = {8: -300.0, 4: -30.0}


@functools.cache
def _library() -> tuple[ctypes.CDLL | None, str]:
    lib, why = build.library("fused_step", SOURCE, ffi=True)
    if lib is None:
        return None, why
    for name in (*_TARGETS.values(), *_ADJOINTS.values()):
        jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(getattr(lib, name)), platform="cpu")
    lib.afsmc_fused_math.restype = ctypes.c_char_p
    return lib, ""


def available() -> bool:
    """Whether the kernel could be built and loaded here (compiles it at the first call of a process)."""
    return _library()[0] is not None


def description() -> str:
    """The kernel's vector width and math library, or why it is not available (for provenance and reports)."""
    lib, why = _library()
    if lib is None:
        return f"not available: {why}"
    return (
        f"{lib.afsmc_fused_lanes_f64()} float64 / {lib.afsmc_fused_lanes_f32()} float32 lanes, "
        f"{lib.afsmc_fused_math().decode()}"
    )


def unsupported_setup(setup) -> str | None:
    """Why the fused step cannot run ``setup`` (a :class:`~afsmc_jax.core.simulate.SimSetup`), naming the setting;
    None if it can (the scenario is checked by :func:`unsupported`)."""
    c = setup.controller
    checks = (
        (setup.method == "rk4", f'sim.method = "{setup.method}" (it has "rk4" only)'),
        (setup.control_every == 0, "sim.control_period > 0 (it has the controller inside the right-hand side only)"),
        (setup.plant_model == "consistent", f'plant.model = "{setup.plant_model}" (it has "consistent" only)'),
        (c.kind == "afsmc", f'controller.kind = "{getattr(c.kind, "name", c.kind)}" (it has "afsmc" only)'),
        (c.model == "consistent", f'controller.model = "{c.model}" (it has "consistent" only)'),
        (c.actuated == ControllerSpec().actuated, f'controller.actuated = "{c.actuated}"'),
        (not c.adaptation, f"controller.adaptation = {list(c.adaptation)} (it has none of them)"),
        (c.modes == 2, f"controller.modes = {c.modes} (it has 2)"),
        (setup.realism == RealismSpec(), "a realism option (actuator, sensor, disturbance or payload) is on"),
        (getattr(setup, "reference", None) is None, "a reference of the user's (it has the paper's only)"),
    )
    for ok, why in checks:
        if not ok:
            return why
    return None


def unsupported(setup, sc) -> str | None:
    """Why the fused step cannot run (setup, scenario) here, naming the setting; None if it can."""
    why = unsupported_setup(setup)
    if why is not None:
        return why
    if sc.z0.shape[0] != 6:
        return f"plant.modes = {(sc.z0.shape[0] - 2) // 2} (it has 2)"
    if np.dtype(sc.z0.dtype) not in _TARGETS:
        return f"dtype {np.dtype(sc.z0.dtype).name} (it has float32 and float64)"
    if jax.default_backend() != "cpu":
        return f"the backend is {jax.default_backend()} (the kernel is for CPUs)"
    lib, why = _library()
    if lib is None:
        return why
    return None


def _full(a, lead: tuple, batch: tuple, dtype) -> jax.Array:
    """``a`` (lead, or lead + batch) broadcast to lead + batch and flattened to (prod lead, N)."""
    a = jnp.asarray(a, dtype)
    a = jnp.broadcast_to(a, lead + batch)
    return a.reshape((int(np.prod(lead, dtype=int)), int(np.prod(batch, dtype=int))))


def coefficients(setup, sc) -> tuple[jax.Array, jax.Array]:
    """(P (N_P, N), G (N_G,)): the kernel's per-sample constants of ``sc`` (batch on the trailing axes, N samples)
    and the run's constants, in the run's dtype -- the NumPy twin's formulas (numpy_reference.BatchLoop)."""
    dtype = sc.z0.dtype
    batch = sc.z0.shape[1:]
    one = lambda a: _full(a, (), batch, dtype)[0]  # noqa: E731
    P = [None] * L.N_P

    def put(col, a, k=1):
        if k == 1:
            P[col] = one(a)
        else:
            rows = _full(a, (k,), batch, dtype)
            for j in range(k):
                P[col + j] = rows[j]

    pi = math.pi
    # ---- plant
    p = sc.plant
    m1, m2, m, l1, l2, g = p.m1, p.m2, p.m, p.l1, p.l2, p.g
    kc = (m2 / 2 + m) * l1 * l2
    h = 2 * m2 * l1 / pi
    a1, a2 = m1 * l1 / pi, m2 * l2 / pi
    M = model.modal_mass(p)
    Kq = model.modal_stiffness(p)
    g11 = (m1 / 3 + m2 + m) * l1**2
    g22 = (m2 / 3 + m) * l2**2
    s00a = g11 - a1 * a1 / M[0] - (a1 / 2) ** 2 / M[1]
    s00b = h * h / M[2]
    s01 = kc - h * a2 / M[2]
    s11 = g22 - a2 * a2 / M[2] - (a2 / 2) ** 2 / M[3]
    for col, a in (
        (L.S00A, s00a),
        (L.S00B, s00b),
        (L.S01, s01),
        (L.D0, s00a * s11),
        (L.D1, s00b * s11 + s01 * s01),
        (L.S11, s11),
        (L.HM00, -a1 / M[0]),
        (L.HM01, a1 / 2 / M[1]),
        (L.HM02, -h / M[2]),
        (L.HM12, -a2 / M[2]),
        (L.HM13, a2 / 2 / M[3]),
        (L.H00, a1),
        (L.H01, -a1 / 2),
        (L.H12, a2),
        (L.H13, -a2 / 2),
        (L.PKC, kc),
        (L.PH, h),
        (L.PGB0, (m1 / 2 + m2 + m) * g * l1),
        (L.PGB1, (m2 / 2 + m) * g * l2),
        (L.L1, l1),
        (L.L2, l2),
    ):
        put(col, a)
    omega = jnp.sqrt(Kq / M)
    damping = 2 * p.zeta * omega * M + p.rayleigh_alpha * M + p.rayleigh_beta * Kq
    put(L.MINV, 1.0 / M, 4)
    put(L.PKQ, Kq, 4)
    put(L.PCD, damping, 4)
    # ---- the controller's model, the estimate factors folded in
    q, e = sc.model, sc.estimate
    m1, m2, m, l1, l2, g = q.m1, q.m2, q.m, q.l1, q.l2, q.g
    aD, aC, aB = e.a_D, e.a_C, e.a_B
    kc = (m2 / 2 + m) * l1 * l2
    h = 2 * m2 * l1 / pi
    a1, a2 = m1 * l1 / pi, m2 * l2 / pi
    for col, a in (
        (L.CGD0, aD * ((m1 / 3 + m2 + m) * l1**2)),
        (L.CGD1, aD * ((m2 / 3 + m) * l2**2)),
        (L.CKC, aD * kc),
        (L.CH, aD * h),
        (L.CH00, aD * a1),
        (L.CH01, aD * (-a1 / 2)),
        (L.CH12, aD * a2),
        (L.CH13, aD * (-a2 / 2)),
        (L.CK20, aC * kc),
        (L.CK21, aC * (-kc)),
        (L.CH20, aC * (h / 2)),
        (L.CH21, aC * (-h / 2)),
        (L.CGB0, aB * ((m1 / 2 + m2 + m) * g * l1)),
        (L.CGB1, aB * ((m2 / 2 + m) * g * l2)),
    ):
        put(col, a)
    put(L.CM, aD * model.modal_mass(q), 4)
    put(L.CKQ, aB * model.modal_stiffness(q), 4)
    # ---- gains and fuzzy sets (rule index 5 i + m, as theta_k's rows)
    gn = sc.gains
    centers, widths = jnp.asarray(gn.centers, dtype), jnp.asarray(gn.widths, dtype)
    wmax = jnp.max(widths, axis=1)
    put(L.LAM, gn.lam, 6)
    put(L.AG, gn.A, 6)
    put(L.GAM, gn.gamma, 6)
    put(L.LO, centers[:, 0] - CLIP_WIDTHS * wmax, 6)
    put(L.HI, centers[:, -1] + CLIP_WIDTHS * wmax, 6)
    put(L.IW6, 1.0 / widths[:, 0], 6)
    n_rules = L.N_RULES
    put(L.CEN, centers.reshape((6 * n_rules,) + centers.shape[2:]), 6 * n_rules)
    put(L.IWID, (1.0 / widths).reshape((6 * n_rules,) + widths.shape[2:]), 6 * n_rules)
    put(L.CIW, (centers / widths).reshape((6 * n_rules,) + widths.shape[2:]), 6 * n_rules)
    assert all(c is not None for c in P)
    ty = np.dtype(dtype).type
    dt = ty(setup.dt)
    G = np.zeros(L.N_G, dtype)
    G[L.G_TH1D], G[L.G_RATE], G[L.G_HDT], G[L.G_DT] = 2 * math.pi / 3, math.pi / 180, ty(0.5) * dt, dt
    G[L.G_SIXTH], G[L.G_FLOOR], G[L.G_ONE] = dt / ty(6), _EXP_FLOOR[np.dtype(dtype).itemsize], 1
    G[L.G_QMAX], G[L.G_RMAX] = setup.max_deflection, setup.max_rate
    return jnp.stack(P), jnp.asarray(G)


def _call(P, G, t, z, zdot, theta, status, t_fail):
    """The FFI call on batch-last arrays: z, zdot (6, batch...), theta (6, 5, batch...), status, t_fail (batch...)."""
    batch = z.shape[1:]
    n = int(np.prod(batch, dtype=int))
    zf, zdf, thf = z.reshape(6, n), zdot.reshape(6, n), theta.reshape(6 * L.N_RULES, n)
    stf, tff = status.reshape(n), t_fail.reshape(n)
    sd = lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype)  # noqa: E731
    call = jax.ffi.ffi_call(
        _TARGETS[np.dtype(z.dtype)],
        (sd(zf), sd(zf), sd(thf), sd(stf), sd(tff), sd(zf), sd(zf)),
        vmap_method="broadcast_all",
    )
    z1, zd1, th1, st1, tf1, u, s = call(P, G, jnp.asarray(t, z.dtype), zf, zdf, thf, stf, tff)
    back = lambda a: a.reshape((6,) + batch)  # noqa: E731
    return (back(z1), back(zd1), th1.reshape(theta.shape)), st1.reshape(batch), tf1.reshape(batch), (back(u), back(s))


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def rk4_step(xla_step, P, G, args, x, status, t_fail):
    """One RK4 step from x = (z, zdot, theta) by the kernel, checked and frozen as simulate._check_and_freeze does:
    ((z, zdot, theta) after it, status, t_fail, (u, s) at the step start).

    ``args`` = (scenario, t, ...); ``xla_step(*args, x)`` is the same step in XLA and P, G are
    :func:`coefficients` of that scenario: derivatives are the XLA step's (the custom_jvp rule below), and P and G
    get none of their own (they are functions of the scenario, whose tangent the rule already follows)."""
    t = args[1]
    return _call(P, G, t, *x, status, t_fail)


@rk4_step.defjvp
def _rk4_step_jvp(xla_step, primals, tangents):
    _, _, args, x, status, t_fail = primals
    _, _, dargs, dx, _, dt_fail = tangents
    return jax.jvp(lambda a, y, tf: xla_step(*a, y, status, tf), (args, x, t_fail), (dargs, dx, dt_fail))


def _adjoint_call(P, G, t, z, zdot, theta, status, t_fail, cz, czd, cth, ctf, cu, cs):
    """The adjoint FFI call (fused_step.cpp): the cotangents of the step's outputs -> (P's, (z's, zdot's,
    theta's), t_fail's), batch-last as :func:`_call`."""
    batch = z.shape[1:]
    n = int(np.prod(batch, dtype=int))
    six = lambda a: a.reshape(6, n)  # noqa: E731
    thirty = lambda a: a.reshape(6 * L.N_RULES, n)  # noqa: E731
    flat = lambda a: a.reshape(n)  # noqa: E731
    sd = lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype)  # noqa: E731
    zf, thf, tff = six(z), thirty(theta), flat(t_fail)
    call = jax.ffi.ffi_call(
        _ADJOINTS[np.dtype(z.dtype)],
        (sd(P.reshape(L.N_P, n)), sd(zf), sd(zf), sd(thf), sd(tff)),
        vmap_method="broadcast_all",
    )
    bP, bz, bzd, bth, btf = call(
        P.reshape(L.N_P, n), G, jnp.asarray(t, z.dtype), zf, six(zdot), thf, flat(status), tff,
        six(cz), six(czd), thirty(cth), flat(ctf), six(cu), six(cs),
    )  # fmt: skip
    back = lambda a: a.reshape((6,) + batch)  # noqa: E731
    return bP.reshape(P.shape), (back(bz), back(bzd), bth.reshape(theta.shape)), btf.reshape(batch)


@jax.custom_vjp
def rk4_step_reverse(P, G, t, x, status, t_fail):
    """:func:`rk4_step` for a run differentiated in reverse mode (``SimSetup.reverse``): its derivatives are the
    kernel's own adjoint (fused_step.cpp's ``adjoint``: the step recomputed, then the stages backwards, each the
    hand-written vector-Jacobian product of the right-hand side, adjoint.h), with respect to the state and to P
    (whose cotangent then flows back to the scenario through :func:`coefficients`, in JAX). Forward mode (jvp,
    jacfwd) cannot differentiate it: a run for those keeps ``SimSetup.reverse`` False and gets :func:`rk4_step`."""
    return _call(P, G, t, *x, status, t_fail)


def _reverse_fwd(P, G, t, x, status, t_fail):
    return _call(P, G, t, *x, status, t_fail), (P, G, t, x, status, t_fail)


def _reverse_bwd(res, ct):
    P, G, t, x, status, t_fail = res
    (cz, czd, cth), _, ctf, (cu, cs) = ct
    bP, bx, btf = _adjoint_call(P, G, t, *x, status, t_fail, cz, czd, cth, ctf, cu, cs)
    return bP, jnp.zeros_like(G), jnp.zeros_like(t), bx, None, btf


rk4_step_reverse.defvjp(_reverse_fwd, _reverse_bwd)


def make_step(setup, sc, xla_step):
    """The fused step of one run of (setup, sc): the kernel's constants computed once; ``xla_step`` is the XLA step
    of the same run, whose jvp is the fused call's derivative (:func:`rk4_step`). Returns
    f(x, ode, state, t, i, status, t_fail) -> (x after the step, checked and frozen; status; t_fail; (u, s) at the
    step start)."""
    P, G = coefficients(setup, sc)

    def step(x, ode, state, t, i, status, t_fail):
        if setup.reverse:  # derivatives by the kernel's own adjoint (reverse mode only)
            return rk4_step_reverse(P, G, t, x, status, t_fail)
        return rk4_step(xla_step, P, G, (sc, t, i, state, ode), x, status, t_fail)  # derivatives: the XLA step's

    return step


BACKEND = Backend(
    name="fused",
    supports_setup=unsupported_setup,
    supports=unsupported,
    available=available,
    description=description,
    make_step=make_step,
    targets=(*_TARGETS.values(), *_ADJOINTS.values()),
)
