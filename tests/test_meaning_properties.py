"""Laws that hold for every input, checked by hypothesis over random inputs (docs/model.md, docs/sweep.md):

* conservation: with no input and no damping the energy of the plant is constant along its motion, dE/dt = 0
  (E = T + V of core/model.energy; its rate by a jvp along the acceleration), for the Christoffel plant of either
  variant, at any state and any gravity; and with an input u, dE/dt = zdot' u (the power the input puts in);
* invariance: a sample's values depend on the seed, the target and its index only -- not on which other samples
  are drawn with it (the chunk, the worker, the order);
* monotonicity: a corner of a larger k-box of ``afsmc margin`` is never nearer the centre than a corner of a smaller
  one, and the radius of a point is the least k whose box holds it; the margin's worst value never falls as the box
  grows;
* symmetry: the planar arm mirrored about the vertical through its base (theta_i -> pi - theta_i for both absolute
  boom angles, q -> -q, the rates negated) is the same machine, gravity included. So a mirrored reference from the
  mirrored start gives the mirrored motion (z -> c - z), the negated torques and the same error metrics, for every
  controller and every model error.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import synthetic_margin
from hypothesis import given, settings
from hypothesis import strategies as st

from afsmc_jax.core import model
from afsmc_jax.core.params import BoomParams, as_dtype
from afsmc_jax.core.simulate import SimSetup
from afsmc_jax.studies import sampling

jax.config.update("jax_enable_x64", True)

ANGLE = st.floats(-3.0, 3.0)
DEFL = st.floats(-0.05, 0.05)
RATE = st.floats(-2.0, 2.0)
STATE = st.tuples(ANGLE, ANGLE, DEFL, DEFL, DEFL, DEFL)
RATES = st.tuples(*(RATE,) * 6)


def _power(variant: str, g: float, z, zd, u):
    p = as_dtype(BoomParams(g=g), jnp.float64)
    z, zd, u = (jnp.asarray(v, jnp.float64) for v in (z, zd, u))
    zdd = model.acceleration(p, z, zd, u, variant)
    dE = jax.jvp(lambda a, b: model.energy(p, a, b, variant), (z, zd), (zd, zdd))[1]
    scale = float(model.kinetic_energy(p, z, zd, variant)) + float(jnp.abs(zd) @ jnp.abs(u)) + 1.0
    return float(dE), float(zd @ u), scale


@settings(max_examples=40, deadline=None)
@given(z=STATE, zd=RATES, g=st.sampled_from([0.0, 9.81]), variant=st.sampled_from(["consistent", "full"]))
def test_the_energy_is_conserved_with_no_input_and_no_damping(z, zd, g, variant):
    dE, _, scale = _power(variant, g, z, zd, np.zeros(6))
    assert abs(dE) <= 1e-9 * scale, (dE, scale)


@settings(max_examples=40, deadline=None)
@given(z=STATE, zd=RATES, u=st.tuples(*(st.floats(-1e5, 1e5),) * 6), variant=st.sampled_from(["consistent", "full"]))
def test_the_input_power_is_the_energy_rate(z, zd, u, variant):
    dE, power, scale = _power(variant, 9.81, z, zd, u)
    assert abs(dE - power) <= 1e-9 * scale, (dE, power)


FACTORS = {
    "estimate.a_B": {"dist": "uniform", "low": 0.4, "high": 1.0},
    "plant.m": {"dist": "log-normal", "median": 150.0, "sigma": 0.2, "low": 100.0, "high": 250.0},
    "gains.A": {"dist": "log-uniform", "low": 1e4, "high": 1e5},
}


@functools.cache
def _design(design: str):
    """(spec, every sample's values) of one design; built on first use (not at import: a broken sampler then fails
    the test instead of its collection)."""
    sweep = {"n": 64 if design in ("sobol", "morris") else 500, "seed": 11, "design": design}
    spec = sampling.parse_sweep({"sim": {"t_final": 0.1}, "sweep": sweep, "sample": FACTORS})
    return spec, sampling.draw(spec, np.arange(spec.n))


@settings(max_examples=30, deadline=None)
@given(design=st.sampled_from(["random", "lhs", "sobol", "morris"]), data=st.data())
def test_a_samples_values_do_not_depend_on_the_other_samples_drawn_with_it(design, data):
    """Any subset, in any order, with repeats: a chunk, a worker's share, a resume (non-contiguous rows included,
    which a Sobol' design draws by fast-forwarding its generator per contiguous run)."""
    spec, every = _design(design)
    idx = np.asarray(data.draw(st.lists(st.integers(0, spec.n - 1), min_size=1, max_size=40)))
    got = sampling.draw(spec, idx)
    for name in spec.names:
        np.testing.assert_array_equal(got[name], every[name][idx])


@settings(max_examples=30, deadline=None)
@given(k1=st.floats(0.01, 5.0), k2=st.floats(0.01, 5.0), u=st.lists(st.floats(0.0, 1.0), min_size=2, max_size=2))
def test_the_k_boxes_are_nested_and_a_points_radius_is_its_least_box(k1, k2, u):
    from afsmc_jax.studies.margin.search import KBox, physical, radius

    kb = KBox(np.array([0.8, np.log(5e4)]), np.array([0.3, 0.5]), np.array([False, True]), np.array([0.0, -np.inf]))
    lo, hi = sorted((k1, k2))
    x_lo = np.asarray(physical(kb, lo, np.asarray([u])))
    x_hi = np.asarray(physical(kb, hi, np.asarray([u])))
    assert radius(kb, x_lo)[0] <= radius(kb, x_hi)[0] + 1e-12
    assert radius(kb, x_lo)[0] <= lo + 1e-9  # the point lies in the lo-box (clipping only moves it inwards)


def test_the_margins_degradation_curve_never_falls_as_the_box_grows(tmp_path):
    """A larger box never has a smaller worst case. The search's curve (docs/margin.md) is the worst value among
    every point it ran of radius <= k; checked against the points themselves, with their radii computed by hand
    (max_j |x_j - c_j| / h_j), on a synthetic metric with an interior bump (the forward runs replaced, so the whole
    bisection runs in a moment)."""

    def metric(x):  # a bump at (0.78, 0.93): worst inside the box, not at a corner
        return np.exp(-((x[:, 0] - 0.78) ** 2 + (x[:, 1] - 0.93) ** 2) / 0.05**2)

    m, xs, cols = synthetic_margin(tmp_path, "max_e_theta2 <= 0.5", lambda x: {"max_e_theta2": metric(x)})
    vs = cols["max_e_theta2"]
    r = np.max(np.abs(xs - [0.7, 0.9]) / [0.1, 0.1], axis=1)
    ps = sorted(m.probes, key=lambda p: p.k)
    assert len(ps) >= 6 and m.k_hi is not None
    curve = [p.worst["max_e_theta2 <= 0.5"] for p in ps]
    for p, w in zip(ps, curve, strict=True):
        inside = r <= p.k * (1 + 1e-9)
        assert w == pytest.approx(vs[inside].max(), rel=1e-12), p.k  # the largest value in the k-box
    assert all(a <= b for a, b in zip(curve, curve[1:], strict=False)), curve


MIRROR_C = np.array([np.pi, np.pi, 0.0, 0.0, 0.0, 0.0])


def _mirrored(t):
    from afsmc_jax.core.reference import paper_reference

    zd, zdd, zddd = paper_reference(t)
    return jnp.asarray(MIRROR_C, zd.dtype) - zd, -zdd, -zddd


def _mirror_case(kind, a, dz):
    import dataclasses

    import afsmc_jax as af
    from afsmc_jax.core import metrics

    cfg = af.load_config(None, [f'controller.kind="{kind}"', "sim.t_final=0.5", "sim.save_every=5",
                                'sim.kernel="xla"', f"controller.estimate={list(a)}"])  # fmt: skip
    setup, sc = af.build_run(cfg)
    sc = sc._replace(z0=sc.z0 + jnp.asarray(dz))
    ref = af.simulate(setup, sc)
    mir = af.simulate(
        dataclasses.replace(setup, reference=_mirrored), sc._replace(z0=MIRROR_C - sc.z0, zdot0=-sc.zdot0)
    )
    assert int(ref.status) == int(mir.status)  # a_B past a_B* fails, mirrored or not
    assert float(ref.t_fail) == float(mir.t_fail)
    scale = np.max(np.abs(np.asarray(ref.z)), axis=0) + 1e-6
    np.testing.assert_allclose((MIRROR_C - np.asarray(mir.z)) / scale, np.asarray(ref.z) / scale, rtol=0, atol=1e-10)
    u_scale = np.max(np.abs(np.asarray(ref.u)))
    np.testing.assert_allclose(-np.asarray(mir.u) / u_scale, np.asarray(ref.u) / u_scale, rtol=0, atol=1e-10)
    got, want = metrics.summarize(mir, setup.dt), metrics.summarize(ref, setup.dt)
    flat = lambda d: {k: v for k, v in d.items() if isinstance(v, float | int)} | {  # noqa: E731
        f"{k}.{c}": x for k, v in d.items() if isinstance(v, dict) for c, x in v.items()}  # fmt: skip
    got, want = flat(got), flat(want)
    assert set(got) == set(want) and len(want) > 20
    for key, w in want.items():
        if key == "wall_s":
            continue
        assert got[key] == pytest.approx(w, rel=1e-8, abs=1e-12, nan_ok=True), key  # the error metrics: equal


# a_B below a_B* = 1.0045 (past it the loop is unstable, and its growth amplifies rounding like any other difference)
MODEL_ERROR = st.tuples(st.floats(0.6, 1.2), st.floats(0.4, 1.2), st.floats(0.6, 1.0))
# start off the switching surface on every axis: on it exactly (an error of exactly 0, which a computed-torque law
# with the exact model keeps at exactly 0), sgn(0) = 0 meets sgn(+-1e-17) of the mirrored rounding
SIGN = st.sampled_from([-1.0, 1.0])
ANGLE_OFFSET = st.builds(lambda m, sign: m * sign, st.floats(0.01, 0.1), SIGN)
DEFL_OFFSET = st.builds(lambda m, sign: m * sign, st.floats(1e-4, 2e-3), SIGN)
START = st.tuples(ANGLE_OFFSET, ANGLE_OFFSET, *(DEFL_OFFSET,) * 4)


@settings(max_examples=3, deadline=None)
@given(a=MODEL_ERROR, dz=START)
def test_a_mirrored_reference_gives_mirrored_errors(a, dz):
    """The paper's controller (fuzzy basis, adaptive gains: symmetric sets, so the adapted gains mirror too)."""
    _mirror_case("afsmc", a, dz)


def test_the_hand_written_fused_step_refuses_a_users_reference_by_name():
    import dataclasses

    from afsmc_jax.core import backends

    setup = SimSetup(kernel="xla")
    assert backends.unsupported_setup(setup, backends.FUSED) is None  # the paper's loop: it runs
    why = backends.unsupported_setup(dataclasses.replace(setup, reference=_mirrored), backends.FUSED)
    assert why is not None and "reference" in why, why
    with pytest.raises(ValueError, match="SimSetup.reference must be a function"):
        SimSetup(reference=[0.0, 1.0])  # bad input: refused before any compute


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["smc", "smc_sat", "fsmc", "sta", "ntsm", "ctc", "pd"])
@settings(max_examples=2, deadline=None)
@given(a=MODEL_ERROR, dz=START)
def test_a_mirrored_reference_gives_mirrored_errors_for_every_controller(kind, a, dz):
    _mirror_case(kind, a, dz)
