"""Scalar metrics of a run from the reductions made inside the scan (:class:`simulate.Metrics`).

Every function works on one sample or, elementwise, on a batch (leading axes of the Metrics leaves).
Units: errors in rad / m, u in N m / N, total variation of u per second of reduced time.
"""

from __future__ import annotations

import math

import numpy as np

from .simulate import STATUS_NAMES, Metrics, Solution

COORDS = ("theta1", "theta2", "q11", "q12", "q21", "q22")


def metric_arrays(met: Metrics, dt: float, transient: float = 0.0) -> dict[str, np.ndarray]:
    """Named metric arrays; per-coordinate ones get a trailing axis of 6 (or 4 for the deflections).

    dt, transient [s]: those of the SimSetup. A sample whose |s_i| still exceeded reach_tol at its last reduced
    step (the end of the run, or its failure) gets t_reach = inf: it never reached the layer for good.
    """
    n = np.maximum(np.asarray(met.n), 1.0)
    dur = n * dt
    first_step = math.ceil(transient / dt - 1e-9)
    t_end = (first_step + np.asarray(met.n)) * dt  # end of the last reduced step
    return {
        "rms_e": np.sqrt(np.asarray(met.sum_e2) / n[..., None]),
        "max_e": np.asarray(met.max_e),
        "rms_platform_x": np.sqrt(np.asarray(met.sum_pe2)[..., 0] / n),
        "rms_platform_y": np.sqrt(np.asarray(met.sum_pe2)[..., 1] / n),
        "max_platform_x": np.asarray(met.max_pe)[..., 0],
        "max_platform_y": np.asarray(met.max_pe)[..., 1],
        "max_platform_norm": np.asarray(met.max_pe_norm),
        "rms_platform_norm": np.sqrt(np.sum(np.asarray(met.sum_pe2), axis=-1) / n),
        "rms_u": np.sqrt(np.asarray(met.sum_u2) / n[..., None]),
        "max_u": np.asarray(met.max_u),
        "tv_u_per_s": np.asarray(met.tv_u) / dur[..., None],
        "max_q": np.asarray(met.max_q),
        "rms_q": np.sqrt(np.asarray(met.sum_q2) / n[..., None]),
        "max_q_end": np.asarray(met.max_q_end),
        # fraction of the power of u - mean(u) above SimSetup.chatter_cutoff (as a periodogram of u - mean(u))
        "hf_frac_u": np.asarray(met.sum_hp2) / np.maximum(np.asarray(met.m2_u), np.finfo(np.float64).tiny),
        # t_reach == end of the reduced window: |s| was above reach_tol at the last step -> not reached (inf)
        "t_reach": np.where(np.asarray(met.t_reach) >= t_end[..., None] - 0.5 * dt, np.inf, np.asarray(met.t_reach)),
    }


def summarize(sol: Solution, dt: float, transient: float = 0.0) -> dict:
    """JSON-ready metrics of one run: per-coordinate metrics as {coord: value}."""
    arrs = metric_arrays(sol.metrics, dt, transient)
    out: dict = {}
    for key, val in arrs.items():
        val = np.asarray(val)
        if val.ndim == 1 and val.shape[0] == 6:
            out[key] = {c: float(v) for c, v in zip(COORDS, val, strict=True)}
        elif val.ndim == 1 and val.shape[0] == 4:
            out[key] = {c: float(v) for c, v in zip(COORDS[2:], val, strict=True)}
        else:
            out[key] = float(val)
    z_final = np.asarray(sol.final[0])
    out["residual_q"] = {c: float(abs(v)) for c, v in zip(COORDS[2:], z_final[2:], strict=True)}
    out["status"] = STATUS_NAMES[int(sol.status)]
    t_fail = float(sol.t_fail)
    out["t_fail"] = None if not np.isfinite(t_fail) else t_fail
    return out
