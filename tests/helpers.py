"""Helpers several test modules share (no test module imports another): the tiny sweep, the one-chunk sweep of the
every-key test, the Lyapunov tests' run, the fused tests' varied workload, the schema's example --set strings, the
sensitivity tests' designs of known indices."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.bench.workload import workload
from afsmc_jax.core.controllers import ControllerSpec
from afsmc_jax.core.simulate import SimSetup, run
from afsmc_jax.studies import sampling
from afsmc_jax.studies.sensitivity import SensitivityData

# ---- the Lyapunov tests' run (tests/test_lyapunov.py, tests/test_controller_properties.py: one compile each)
LYAPUNOV_DT, LYAPUNOV_N_STEPS = 2.5e-4, 400  # 0.1 s: the reaching phase, where s^T A s is large and V falls by a third


def loop_setup(variant, **kw):
    """The run of the Lyapunov tests (shared with tests/test_controller_properties.py: one compile each)."""
    return SimSetup(
        plant_model=variant,
        controller=ControllerSpec("afsmc", variant),
        dt=LYAPUNOV_DT,
        n_steps=LYAPUNOV_N_STEPS,
        save_every=1,
        **kw,
    )


# ---- the fused step's tests (tests/test_fused.py, tests/test_fused_adjoint.py)
def varied(B=12, seed=3):
    """The workload with every input the kernel's constants read made to differ: a plant that is not the
    controller's model and differs per sample (masses, lengths, stiffness, gravity, modal and Rayleigh damping),
    per-rule centres and widths, a deflected and moving initial state."""
    rng = np.random.default_rng(seed)
    sc = workload(B, jnp.float64)
    u = lambda lo, hi, *shape: jnp.asarray(rng.uniform(lo, hi, (B, *shape)))  # noqa: E731
    p = sc.plant
    plant = dataclasses.replace(
        p,
        m1=p.m1 * u(0.8, 1.2),
        m2=p.m2 * u(0.8, 1.2),
        m=p.m * u(0.5, 1.5),
        l1=p.l1 * u(0.9, 1.1),
        l2=p.l2 * u(0.9, 1.1),
        g=p.g * u(0.95, 1.05),
        EI1=p.EI1 * u(0.7, 1.3),
        EI2=p.EI2 * u(0.7, 1.3),
        zeta=u(0.0, 0.05, 4),
        rayleigh_alpha=u(0.0, 0.5),
        rayleigh_beta=u(0.0, 1e-4),
    )
    g = sc.gains
    gains = dataclasses.replace(g, centers=g.centers + u(-0.3, 0.3, 6, 1), widths=g.widths * u(0.5, 2.0, 6, 5))
    z0 = sc.z0 + u(-0.01, 0.01, 6)
    zdot0 = sc.zdot0 + u(-0.05, 0.05, 6)
    return sc._replace(plant=plant, gains=gains, z0=z0, zdot0=zdot0)


# ---- config examples (tests/test_schema.py, tests/test_every_key.py)
def toml_value(v):
    if isinstance(v, dict):  # an inline table
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"
    return json.dumps(v) if not isinstance(v, bool) else ("true" if v else "false")


def example_sets(k) -> list[str]:
    """The --set strings that put key k at its example value (with the keys it needs)."""
    return [*k.example_with, f"{k.name}={toml_value(k.example)}"]


# ---- the tiny sweep (tests/test_sweep.py, tests/test_sweep_resume.py)
TOML = """
[sim]
t_final = 0.05
x64 = false
transient = 0.01
save_every = 5
reach_tol = 1.0e3  # 50 ms runs are still reaching: the settle test is not what this sweep tests
[sweep]
name = "tiny"
n = {n}
seed = 7
chunk_size = {chunk}
[sample."estimate.a_B"]
dist = "uniform"
low = 0.5
high = 0.95
[sample."plant.m"]
dist = "log-uniform"
low = 20.0
high = 300.0
[sample."gains.lam[1]"]
dist = "normal"
mean = 100.0
sigma = 10.0
low = 60.0
"""
N, CHUNK = 10, 4


def write_cfg(path, n=N, chunk=CHUNK):
    path.write_text(TOML.format(n=n, chunk=chunk))
    return str(path)


# ---- the one-chunk sweep of 2 samples (tests/test_every_key.py, tests/test_outputs.py)
SWEEP = """[sweep]
n = 2
chunk_size = 2
[sample."estimate.a_B"]
dist = "uniform"
low = 0.7
high = 0.71
"""


# ---- comparisons (tests/test_nmode.py, tests/test_symbolic.py; tests/test_numba_peer.py, tests/test_simd_peer.py)
def close(actual, expected, what, rtol):
    """Elementwise rtol plus an absolute floor of rtol * max|expected| (entries span many decades)."""
    actual, expected = np.asarray(actual, dtype=float), np.asarray(expected, dtype=float)
    assert actual.shape == expected.shape, f"{what}: shape {actual.shape} != expected {expected.shape}"
    scale = max(np.max(np.abs(expected)), 1e-300)
    err = np.abs(actual - expected)
    bad = err > rtol * (np.abs(expected) + scale)
    if np.any(bad):
        idx = np.argwhere(bad)
        first = tuple(idx[0])
        raise AssertionError(
            f"{what}: {len(idx)} entries differ (worst rel err {np.max(err) / scale:.3e}); "
            f"indices {idx.tolist()[:12]}; first {first}: actual {actual[first]!r}, expected {expected[first]!r}"
            f"\nactual=\n{actual}\nexpected=\n{expected}"
        )


def rel(a, b, rows=slice(None)):
    """max |a - b| / max |b| over ``rows``."""
    a, b = np.asarray(a, np.float64)[rows], np.asarray(b, np.float64)[rows]
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-30))


# ---- the sensitivity tests' designs (tests/test_sensitivity.py, tests/test_meaning_sensitivity.py)
RESAMPLES = 200  # bootstrap resamples in the tests (speed); the default is 1000


def sweep_spec(samples: dict, n: int, design: str = "sobol", **sweep):
    return sampling.parse_sweep(
        {"sim": {"t_final": 0.1}, "sweep": {"n": n, "design": design, **sweep}, "sample": samples}
    )


LINEAR_INPUTS = {  # normal (inverse CDF), normal, uniform, and a dummy that y does not use
    "initial.z0[0]": {"dist": "normal", "mean": 0.0, "sigma": 1.0},
    "initial.z0[1]": {"dist": "normal", "mean": 2.0, "sigma": 0.5},
    "estimate.a_C": {"dist": "uniform", "low": 0.2, "high": 1.2},
    "plant.zeta": {"dist": "uniform", "low": 0.0, "high": 1.0},
}
LINEAR_C = np.array([1.0, 2.0, 3.0, 0.0])


def values(spec, idx=None) -> np.ndarray:
    idx = np.arange(spec.n) if idx is None else idx
    v = sampling.draw(spec, idx)
    return np.stack([v[p.target] for p in spec.factors], axis=1)


def data_of(spec, outputs: dict, failed=None) -> SensitivityData:
    idx = np.arange(spec.n)
    return SensitivityData(
        design=spec.design,
        factors=tuple(p.target for p in spec.factors),
        n_base=spec.options["n"],
        units=sampling.design_units(spec, idx),
        metrics=outputs,
        failed=np.zeros(spec.n, bool) if failed is None else failed,
        second_order=spec.options["second_order"],
        levels=spec.options["levels"],
    )


# ---- a kill between two iterations of a resumable loop (tests/test_checkpoint.py, tests/test_tune.py)
class Stopped(Exception):
    """What :class:`StopAfter` raises."""


class StopAfter:
    """A progress stream that stops the run after ``n`` lines: a kill at an arbitrary iteration."""

    def __init__(self, n):
        self.n = n

    def write(self, s):
        self.n -= s.count("\n")
        if self.n < 0:
            raise Stopped

    def flush(self):
        pass


# ---- afsmc margin's search on a synthetic metric (tests/test_margin.py, tests/test_meaning_properties.py)
MARGIN_TWO_FACTORS = """
[sweep]
n = 4
[sample."estimate.a_B"]
dist = "uniform"
low = 0.6
high = 0.8
[sample."estimate.a_D"]
dist = "uniform"
low = 0.8
high = 1.0
[margin]
samples = 6
certificate = 20
tolerance = 0.01
gradient = false
"""


def synthetic_margin(tmp_path, spec: str, metric, fine_metric=None, loss=None, table: str = MARGIN_TWO_FACTORS):
    """``find_margin`` over ``table`` (default MARGIN_TWO_FACTORS: box centre (0.7, 0.9), half-ranges 0.1) with the
    simulations replaced, so that the whole search runs in a moment: the forward runs' metric columns are
    ``metric(x) -> {column: (n,)}`` of the points x (n, 2) (``"__status"`` optional, 0 by default; ``fine_metric``
    at dt / dt_check, default the same), and for the ascent (``margin.gradient``), the loop's objective J is
    ``loss(x)`` (jnp, differentiable) of the physical points. What the search makes of them -- padding, violations,
    verdicts, radii, the ascent over the k-box, the bisection -- is the package's own. Returns (Margin, the points run
    at dt, their columns)."""
    import jax.numpy as jnp

    from afsmc_jax.studies.margin import load_margin, search

    path = tmp_path / "synthetic.toml"
    path.write_text(table)
    ms = load_margin(str(path), specs=[spec])
    seen = []

    def fake_run(self, xb, fine):
        cols = {k: np.asarray(v, np.float64) for k, v in ((fine_metric or metric) if fine else metric)(xb).items()}
        if not fine:
            seen.append((np.asarray(xb), cols))
        cols.setdefault("__status", np.zeros(len(xb)))
        cols["__t_fail"] = np.where(cols["__status"] != 0, 1.0, np.inf)
        return cols

    def fake_loop(setup, sc):  # the ascent's run: the scenario itself, read by fake_evaluate
        return sc

    def fake_evaluate(obj, sc, dt, t_end):
        x = jnp.stack([sc.estimate.a_B, sc.estimate.a_D], axis=-1)
        J = loss(x)
        return {"J": J, "ok": jnp.ones(J.shape, bool)}

    saved = search.Evaluator._run, search.run, search.evaluate
    search.Evaluator._run = fake_run
    if loss is not None:
        search.run, search.evaluate = fake_loop, fake_evaluate
    try:
        m = search.find_margin(ms, progress=None)
    finally:
        search.Evaluator._run, search.run, search.evaluate = saved
    xs = np.concatenate([x for x, _ in seen])
    cols = {k: np.concatenate([c[k] for _, c in seen]) for k in seen[0][1]}
    return m, xs, cols


# ---- the adjoints' tests (tests/test_fused_adjoint.py, tests/test_generated_adjoint.py)


def adjoint_loss(setup, sc):
    """Every metric of the samples that held, each with a weight of its own (a fixed draw) and scaled to O(1)."""
    sol = run(setup, sc)
    ok = sol.status == 0
    total = 0.0
    rng = np.random.default_rng(0)
    for name in sol.metrics._fields:
        m = getattr(sol.metrics, name)
        if not jnp.issubdtype(m.dtype, jnp.floating):
            continue
        m = jnp.where(jnp.isfinite(m), m, 0.0)
        w = float(rng.uniform(0.5, 1.5))
        per = jnp.sum(m.reshape((-1,) + ok.shape), axis=0)
        total = total + w * jnp.sum(jnp.where(ok, per, 0.0)) / (1.0 + jnp.max(jnp.abs(jax.lax.stop_gradient(per))))
    return total


def leaves(g):
    return [(jax.tree_util.keystr(p), np.asarray(a)) for p, a in jax.tree_util.tree_leaves_with_path(g)]


def assert_leaves_close(got, ref, tol):
    for (name, a), (_, b) in zip(leaves(got), leaves(ref), strict=True):
        assert np.all(np.isfinite(a)), name
        scale = max(float(np.max(np.abs(b))), 1e-300)
        assert float(np.max(np.abs(a - b))) <= tol * scale, (name, float(np.max(np.abs(a - b))) / scale)


def poisoned(sc):
    """Lane 0 with lam = 1e200: its first RK4 step overflows (s ~ lam e) from a finite state, so it fails as
    non-finite in that step, with inf and NaN in the stages after the first."""
    lam = np.array(sc.gains.lam)
    lam[0] = 1e200
    return sc._replace(gains=dataclasses.replace(sc.gains, lam=jnp.asarray(lam)))


def assert_projection_close(loss, sc, grad, tol, seed=0):
    """``grad`` (a gradient of ``loss`` at ``sc``, leaf by leaf) against forward mode: for one random tangent v
    (normal entries, lane 0 zero, each leaf scaled by 1 / its largest |grad| so that every leaf weighs alike),
    <grad, v> equals jvp(loss)(sc; v) to ``tol`` relative to sum |grad_i v_i|. One jvp instead of a reverse pass
    (cheaper to compile); any wrong component moves the projection, as v is random."""
    rng = np.random.default_rng(seed)
    flat, tree = jax.tree_util.tree_flatten(sc)
    g = [np.asarray(a) for a in jax.tree_util.tree_leaves(grad)]
    floor = 1e-12 * max(float(np.max(np.abs(a), initial=0.0)) for a in g)
    v = []
    for a, ga in zip(flat, g, strict=True):
        r = rng.standard_normal(np.shape(a))
        r[..., 0] = 0.0  # the failed lane: its tangent would carry the NaN of its diverged stages
        v.append(jnp.asarray(r / max(float(np.max(np.abs(ga), initial=0.0)), floor), dtype=jnp.asarray(a).dtype))
    tangent = jax.tree_util.tree_unflatten(tree, v)
    forward = float(jax.jit(lambda s, t: jax.jvp(loss, (s,), (t,))[1])(sc, tangent))
    terms = [ga * np.asarray(va) for ga, va in zip(g, v, strict=True)]
    got = float(sum(np.sum(t) for t in terms))
    scale = float(sum(np.sum(np.abs(t)) for t in terms))
    assert np.isfinite(forward) and abs(got - forward) <= tol * scale, (got, forward, abs(got - forward) / scale)
