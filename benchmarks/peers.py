"""The same 18-state model for the peers: a vectorised NumPy right-hand side (scipy) and a
CasADi expression (SUNDIALS CVODES), both written from ``stance_jax/model/full.py`` (3.15).

Neither is used by stance_jax itself; ``benchmarks/run.py`` checks each against the JAX
trajectory before timing it.
"""

from __future__ import annotations

import os

os.environ.setdefault("PJRT_NPROC", "1")  # no LAPACK deadlock: docs/troubleshooting.md

import casadi as ca
import numpy as np
from scipy.integrate import solve_ivp

from stance_jax.model.params import ANGLE_SIGN, Params


def constants(params: Params) -> dict:
    """Plain NumPy copies of everything the right-hand side needs (per-unit arrays (4,))."""
    g, t = params.geometry, params.tissue
    return dict(
        inertia=float(params.body.inertia),
        gbar=float(params.body.gravity_coefficient),
        d=np.asarray(g.d),
        r=np.asarray(g.r),
        phase=ANGLE_SIGN * np.asarray(g.alpha),
        rest=np.asarray(g.rest_angle),
        m=np.asarray(t.mass),
        k=np.asarray(t.stiffness),
        c=np.asarray(t.damping),
    )


def numpy_rhs(params: Params):
    """``f(t, z)`` for ``solve_ivp(..., vectorized=True)``: z of shape (18,) or (18, k)."""
    q = constants(params)
    d, r, ph = q["d"][:, None], q["r"][:, None], q["phase"][:, None]
    m, k, c = q["m"], q["k"], q["c"]
    y0 = np.sqrt(d**2 + r**2 - 2 * d * r * np.cos(q["rest"][:, None] + ph))
    mu = (m[:, 1] + m[:, 2])[:, None]
    kbc, cbc = (k[:, 1] + k[:, 2])[:, None], (c[:, 1] + c[:, 2])[:, None]
    kb, cb = k[:, 1][:, None], c[:, 1][:, None]
    kab, cab, ma = (k[:, 0] + k[:, 1])[:, None], (c[:, 0] + c[:, 1])[:, None], m[:, 0][:, None]
    inertia, gbar = q["inertia"], q["gbar"]

    def f(t, z):
        z = np.asarray(z, dtype=float)
        vector = z.ndim == 1
        z = z.reshape(18, -1)
        alpha, ad = z[0], z[9]
        x = z[1:9].reshape(2, 4, -1)
        xd = z[10:18].reshape(2, 4, -1)
        s, co = np.sin(alpha + ph), np.cos(alpha + ph)
        ybar = np.sqrt(d**2 + r**2 - 2 * d * r * co)
        arm = d * r * s / ybar
        slope = (d * r * co - arm**2) / ybar
        y = ybar - y0
        force = kbc * y - kb * x + cbc * arm * ad - cb * xd  # (2, 4, k)
        total_inertia = 2 * inertia + 2 * np.sum(mu * arm**2, axis=0)
        coriolis = 2 * np.sum(mu * arm * slope, axis=0) * ad**2
        generalised = 2 * gbar * np.sin(alpha) - np.sum(arm * force, axis=(0, 1))
        add = (generalised - coriolis) / total_inertia
        xdd = (-cab * xd - kab * x + cb * arm * ad + kb * y) / ma
        out = np.concatenate([ad[None], xd.reshape(8, -1), add[None], xdd.reshape(8, -1)])
        return out[:, 0] if vector else out

    return f


def scipy_solve(params: Params, z0, ts, method: str, rtol: float, atol: float):
    """``solve_ivp`` of the NumPy model sampled at ``ts``; returns (states (n, 18), nfev)."""
    f = numpy_rhs(params)
    sol = solve_ivp(
        f,
        (float(ts[0]), float(ts[-1])),
        np.asarray(z0),
        method=method,
        t_eval=np.asarray(ts),
        rtol=rtol,
        atol=atol,
        vectorized=method != "LSODA",
    )
    if not sol.success:
        raise RuntimeError(f"scipy {method} failed: {sol.message}")
    return sol.y.T, sol.nfev


def casadi_rhs(params: Params):
    """CasADi SX ``(z, p) -> dz/dt`` with p the 36 tissue values (mass, stiffness, damping; (4, 3)
    each, row-major), every other parameter a constant."""
    q = constants(params)
    z = ca.SX.sym("z", 18)
    p = ca.SX.sym("p", 36)
    mass, stiff, damp = (ca.reshape(p[12 * i : 12 * (i + 1)], 3, 4).T for i in range(3))
    alpha, ad = z[0], z[9]
    dx, ddx = [], []
    total_inertia = 2 * q["inertia"]
    coriolis = 0
    generalised = 2 * q["gbar"] * ca.sin(alpha)
    for i in range(4):
        d, r, ph = q["d"][i], q["r"][i], q["phase"][i]
        y0 = np.sqrt(d**2 + r**2 - 2 * d * r * np.cos(q["rest"][i] + ph))
        ybar = ca.sqrt(d**2 + r**2 - 2 * d * r * ca.cos(alpha + ph))
        arm = d * r * ca.sin(alpha + ph) / ybar
        slope = (d * r * ca.cos(alpha + ph) - arm**2) / ybar
        y = ybar - y0
        mu = mass[i, 1] + mass[i, 2]
        total_inertia = total_inertia + 2 * mu * arm**2
        coriolis = coriolis + 2 * mu * arm * slope * ad**2
        for leg in range(2):
            x, xd = z[1 + 4 * leg + i], z[10 + 4 * leg + i]
            force = (
                (stiff[i, 1] + stiff[i, 2]) * y
                - stiff[i, 1] * x
                + (damp[i, 1] + damp[i, 2]) * arm * ad
                - damp[i, 1] * xd
            )
            generalised = generalised - arm * force
            ddx.append(
                (
                    4 * leg + i,
                    (
                        -(damp[i, 0] + damp[i, 1]) * xd
                        - (stiff[i, 0] + stiff[i, 1]) * x
                        + damp[i, 1] * arm * ad
                        + stiff[i, 1] * y
                    )
                    / mass[i, 0],
                )
            )
            dx.append((4 * leg + i, xd))
    add = (generalised - coriolis) / total_inertia
    xd_sorted = [e for _, e in sorted(dx, key=lambda a: a[0])]
    xdd_sorted = [e for _, e in sorted(ddx, key=lambda a: a[0])]
    rhs = ca.vertcat(ad, *xd_sorted, add, *xdd_sorted)
    return z, p, rhs


def tissue_vector(params: Params) -> np.ndarray:
    """The 36 tissue values in the order of :func:`casadi_rhs`."""
    t = params.tissue
    return np.concatenate([np.asarray(a).ravel() for a in (t.mass, t.stiffness, t.damping)])


def casadi_integrator(params: Params, ts, rtol: float, atol: float, *, sensitivities: bool = False):
    """A CVODES integrator (BDF, Newton, exact Jacobian) with output on the grid ``ts``."""
    z, p, rhs = casadi_rhs(params)
    opts = {
        "abstol": atol,
        "reltol": rtol,
        "max_num_steps": 1_000_000,
        "linear_multistep_method": "bdf",
        "nonlinear_solver_iteration": "newton",
        "newton_scheme": "direct",
        "print_stats": False,
    }
    if sensitivities:
        opts.update({"fsens_err_con": True})
    ts = np.asarray(ts, dtype=float)
    return ca.integrator("F", "cvodes", {"x": z, "p": p, "ode": rhs}, float(ts[0]), ts[1:], opts)


def casadi_solve(integrator, z0, pvec):
    """Run a CVODES integrator; returns states (n, 18) including the initial one."""
    out = integrator(x0=np.asarray(z0), p=pvec)
    xf = np.asarray(out["xf"])
    return np.vstack([np.asarray(z0)[None], xf.T])


def casadi_initial_state(params: Params, alpha0: float, p):
    """The thesis initial condition (tendon balance at alpha0, at rest) as a function of p."""
    q = constants(params)
    stiff = ca.reshape(p[12:24], 3, 4).T
    ybar = np.sqrt(q["d"] ** 2 + q["r"] ** 2 - 2 * q["d"] * q["r"] * np.cos(alpha0 + q["phase"]))
    y = ybar - np.sqrt(
        q["d"] ** 2 + q["r"] ** 2 - 2 * q["d"] * q["r"] * np.cos(q["rest"] + q["phase"])
    )
    x = [stiff[i, 1] / (stiff[i, 0] + stiff[i, 1]) * y[i] for i in range(4)]
    return ca.vertcat(alpha0, *x, *x, *([0] * 9))


def casadi_gradient_function(params: Params, alpha0: float, ts, rtol: float, atol: float):
    """``(p, target) -> (loss, dloss/dp)`` by CVODES forward sensitivities of alpha(t) to p
    (the initial condition depends on p through the tendon balance, as in JAX)."""
    F = casadi_integrator(params, ts, rtol, atol, sensitivities=True)
    p = ca.MX.sym("p", 36)
    z0 = casadi_initial_state(params, alpha0, p)
    out = F(x0=z0, p=p)
    alpha = out["xf"][0, :].T  # (n-1,)
    jac = ca.jacobian(alpha, p)  # forward sensitivities: 36 directions
    G = ca.Function("G", [p], [alpha, jac])
    n = len(ts) - 1

    def grad(pv, target):
        a, J = G(pv)
        a = np.asarray(a).ravel()
        J = np.asarray(J)
        residual = a - np.asarray(target)[1:]
        return float(np.sum(residual**2) / n), 2 * J.T @ residual / n

    return grad
