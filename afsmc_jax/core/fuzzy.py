"""Fuzzy basis xi(s) of the adaptive gain k_i = theta_k_i^T xi(s_i)  (paper eq. 7).

Singleton fuzzification, product inference and centre-average defuzzification with Gaussian sets
mu_m(s) = exp(-((s - alpha_m) / sigma_m)^2), m = NB, NS, ZE, PS, PB::

    xi_m(s) = mu_m(s) / sum_j mu_j(s)

Shapes: s (6,) sliding variables [rad/s for theta, m/s for q]; centers, widths (6, 5) in the unit of s
(or (6, B), (6, 5, B) for a batch on the last axis).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

# |s - alpha| / sigma is clipped to this many widths beyond the outermost centre. Past a few widths the
# basis is one-hot to machine precision, so the clip does not change xi; it keeps the squared logits
# (<= 1e8) finite in float32 for any finite s.
CLIP_WIDTHS = 1.0e4


@jax.named_scope("fuzzy_basis")
def fuzzy_basis(s: jax.Array, centers: jax.Array, widths: jax.Array) -> jax.Array:
    """xi(s): (6, 5), rows non-negative and summing to one, finite for any finite s.

    Normalised in log space: for |s| far outside the centres (the paper's s_2(0) is about 52 while the
    widths are pi/24) every exp(-((s - alpha)/sigma)^2) underflows and the textbook ratio is 0/0.
    Subtracting the largest logit before exponentiating (a softmax) gives the same ratio exactly.
    """
    wmax = widths.max(axis=1, keepdims=True)
    sc = jnp.clip(s[:, None], centers[:, :1] - CLIP_WIDTHS * wmax, centers[:, -1:] + CLIP_WIDTHS * wmax)
    logits = -jnp.square((sc - centers) / widths)
    # the rule axis is axis 1 so that a batch on the last axis reduces across rules as vector operations
    logits = logits - jax.lax.stop_gradient(jnp.max(logits, axis=1, keepdims=True))
    mu = jnp.exp(logits)
    return mu / jnp.sum(mu, axis=1, keepdims=True)
