"""The fuzzy basis: a partition of unity, exact where the textbook formula is defined, finite everywhere."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from afsmc_jax.core.fuzzy import fuzzy_basis
from afsmc_jax.core.params import Gains

G = Gains.create()


def textbook(s, c, w):
    mu = np.exp(-(((s[:, None] - c) / w) ** 2))
    return mu / mu.sum(-1, keepdims=True)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=6, max_size=6))
def test_partition_of_unity_and_finite(s):
    for dtype in (jnp.float64, jnp.float32):
        xi = np.asarray(fuzzy_basis(jnp.asarray(s, dtype), jnp.asarray(G.centers, dtype), jnp.asarray(G.widths, dtype)))
        assert np.all(np.isfinite(xi))
        assert np.all(xi >= 0)
        np.testing.assert_allclose(xi.sum(-1), 1.0, rtol=0, atol=1e-6 if dtype == jnp.float32 else 1e-14)


def test_matches_textbook_where_defined():
    s = np.linspace(-1.0, 1.0, 6)
    np.testing.assert_allclose(
        fuzzy_basis(jnp.asarray(s), G.centers, G.widths), textbook(s, G.centers, G.widths), rtol=1e-12, atol=1e-300
    )


def test_paper_initial_sliding_variable_is_handled():
    # s_2(0) ~ 52 in the paper's scenario: every membership underflows and the textbook ratio is 0/0.
    s = np.array([0.0, 51.98, 0.0, 0.0, 0.0, -51.98])
    with np.errstate(invalid="ignore"):
        assert np.isnan(textbook(s, G.centers, G.widths)[1]).all()
    xi = np.asarray(fuzzy_basis(jnp.asarray(s), G.centers, G.widths))
    np.testing.assert_allclose(xi[1], [0, 0, 0, 0, 1], atol=1e-300)
    np.testing.assert_allclose(xi[5], [1, 0, 0, 0, 0], atol=1e-300)


def test_gradient_finite_everywhere():
    s = jnp.array([0.0, 52.0, 1e6, -1e6, 0.1, -0.2])
    g = jax.jacfwd(lambda s: fuzzy_basis(s, G.centers, G.widths))(s)
    assert np.all(np.isfinite(g))
    gw = jax.grad(lambda w: jnp.sum(fuzzy_basis(s, G.centers, w) * G.centers))(jnp.asarray(G.widths))
    assert np.all(np.isfinite(gw))


def _softmax_reference(s, c, w):
    # the same ratio in log space, unclipped: an independent route to xi wherever the textbook one underflows
    logits = -(((s[:, None] - c) / w) ** 2)
    e = np.exp(logits - logits.max(-1, keepdims=True))
    return e / e.sum(-1, keepdims=True)


def test_matches_log_space_reference_beyond_the_outer_centres_at_any_width_scale():
    # the clip at 1e4 widths beyond the outermost centres must not change xi, whatever the widths' unit: sets a
    # thousand times wider or narrower than the paper's, s from the outer centre out to 40 widths beyond it
    steps = np.linspace(0.0, 40.0, 81)
    for k in (1e-3, 1.0, 1e3):
        c, w = np.asarray(G.centers) * k, np.asarray(G.widths) * k
        for j in steps:
            s = np.where(np.arange(6) % 2 == 0, c[:, 0] - j * w.max(1), c[:, -1] + j * w.max(1))
            np.testing.assert_allclose(
                fuzzy_basis(jnp.asarray(s), jnp.asarray(c), jnp.asarray(w)),
                _softmax_reference(s, c, w),
                rtol=1e-10,
                atol=1e-300,
                err_msg=f"width scale {k}, {j} widths beyond",
            )
