"""Digital filter coefficients used inside the scan (plain Python floats; no JAX, so the NumPy twin shares them)."""

from __future__ import annotations

import math


def highpass_coefficients(cutoff: float, dt: float) -> tuple[tuple[float, float, float], tuple[float, float]]:
    """((b0, b1, b2), (a1, a2)) of a 2nd-order Butterworth high-pass at ``cutoff`` [Hz] for the step dt [s].

    y[n] = b0 x[n] + b1 x[n-1] + b2 x[n-2] - a1 y[n-1] - a2 y[n-2]. Bilinear transform with pre-warping, so the
    -3 dB point is exactly at the cut-off. It runs inside the scan (a few multiply-adds per step), so the
    chattering index (power of u above the cut-off) needs no stored trajectory. b0 + b1 + b2 = 0: a constant
    input gives exactly zero output.
    """
    if not (0 < cutoff < 0.5 / dt):
        raise ValueError(f"cut-off must be in (0, 1 / (2 dt)) = (0, {0.5 / dt:g}) Hz, got {cutoff}")
    k = math.tan(math.pi * cutoff * dt)
    q = math.sqrt(2.0)
    norm = 1.0 / (1.0 + q * k + k * k)
    b = (norm, -2.0 * norm, norm)
    a = (2.0 * (k * k - 1.0) * norm, (1.0 - q * k + k * k) * norm)
    return b, a
