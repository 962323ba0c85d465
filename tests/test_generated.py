"""The generated kernel (native/codegen.py, native/generated.py) against the XLA loop it is generated from.

Each configuration runs the same batch of varied samples on ``sim.kernel = "generated"`` and on ``"xla"``: every leaf
of the final loop state (plant, controller, options, metrics, status, t_fail) agrees to 1e-9 of the leaf's scale in
float64 (1e-4 in float32), statuses and failure times equal, diverging samples included. The non-slow set covers every
controller family, every realism option, n modes, the three integrators, sampled control, the PRNG and both dtypes in
four builds; the slow test runs every key of the config table at its example value (generated from the table)."""

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import example_sets

import afsmc_jax as af
from afsmc_jax.config.schema import KEYS
from afsmc_jax.core import backends
from afsmc_jax.core import simulate as S
from afsmc_jax.native import build, codegen, generated

needs_cxx = pytest.mark.skipif(build.compiler() is None, reason="no C++ compiler: the kernel cannot be built here")
B = 7  # samples: one full tile of 4 float64 lanes and a partial one (8 float32 lanes: one partial tile)
N = 120


def _batch(sc, seed=0, spread=0.1):
    """sc as B samples (batch last), every float leaf scaled by 1 + spread * N(0, 1) per sample (some diverge)."""
    rng = np.random.default_rng(seed)

    def vary(x):
        x = jnp.asarray(x)
        if x.dtype.kind == "f":
            return x[..., None] * jnp.asarray(1 + spread * rng.standard_normal(x.shape + (B,)), x.dtype)
        return jnp.broadcast_to(x[..., None], x.shape + (B,))

    return jax.tree_util.tree_map(vary, sc)


def _run(setup, sc, kernel, n=N):
    su = dataclasses.replace(setup, kernel=kernel, n_steps=n, save_every=0)
    st = S.init(su, sc)
    return jax.jit(lambda s, x: S.steps(su, s, x, n))(sc, st)


def _leaves(state):
    out = []
    for path, x in jax.tree_util.tree_leaves_with_path(state):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.extended):
            x = jax.random.key_data(x)
        out.append((jax.tree_util.keystr(path), np.asarray(x)))
    return out


def assert_agree(a, b, rtol):
    for (name, x), (_, y) in zip(_leaves(a), _leaves(b), strict=True):
        assert x.shape == y.shape, name
        if x.dtype.kind != "f":
            np.testing.assert_array_equal(x, y, err_msg=name)
            continue
        np.testing.assert_array_equal(np.isfinite(x), np.isfinite(y), err_msg=name)
        x, y = x.astype(np.float64), y.astype(np.float64)
        fin = np.isfinite(x)
        scale = max(float(np.max(np.abs(x[fin]), initial=0.0)), 1e-300)
        np.testing.assert_array_less(np.abs(x[fin] - y[fin]) / scale, rtol, err_msg=name)
        np.testing.assert_array_equal(x[~fin], y[~fin], err_msg=name)


BUILDS = {
    "paper": [],
    "paper + heun": ["sim.method=heun"],
    "euler (dt 0.1 ms)": ["sim.method=euler", "sim.dt=1e-4"],
    "smc_sat+4 modes": ["controller.kind=smc_sat", "plant.modes=4", "controller.modes=4", "sim.dt=2.0e-4"],
    "realism set (lag, saturation, rate, noise, delay, wind, 1 kHz) + float32": [
        "actuator.kind=lag", "actuator.tau=0.01", "actuator.u_max=2e5", "actuator.rate_max=1e7",
        "sensor.noise_z=1e-4", "sensor.noise_zdot=1e-3", "sensor.delay=2", "sim.control_period=0.001",
        "disturbance.kind=wind", "disturbance.wind_std=[100.0, 50.0]", "sim.x64=false",
    ],
    "ntsm + joints only + payload": ["controller.kind=ntsm", 'controller.actuated="joints"', "plant.payload_step=20.0"],
    "a user's controller (docs/controllers.md's SMC-PI)": ['controller.kind="afsmc_jax.examples.smc_pi:factory"'],
}  # fmt: skip


def _build(sets):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", backends.KernelFallbackWarning)
        return af.build_run(af.load_config(None, ["sim.t_final=0.2", *sets]))


# the non-slow set: the paper's loop in float64 and the realism set in float32 (4 builds with the tests below)
SLOW_BUILDS = ("paper + heun", "euler (dt 0.1 ms)", "ntsm + joints only + payload", "smc_sat+4 modes",
               "a user's controller (docs/controllers.md's SMC-PI)")  # fmt: skip


@needs_cxx
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW_BUILDS else n for n in BUILDS])
def test_generated_kernel_equals_the_xla_loop(name, monkeypatch):
    if name == "paper":  # the portable build: no vector math library (what a target without glibc's builds)
        monkeypatch.setenv("AFSMC_NATIVE_GENERIC", "1")
        monkeypatch.setattr(generated, "_KERNELS", {})
    setup, sc = _build(BUILDS[name])
    sc = _batch(sc, spread=0.1 if name.startswith("paper") else 0.01)
    a, b = _run(setup, sc, "xla"), _run(setup, sc, "generated")
    assert_agree(a, b, 1e-9 if sc.z0.dtype == jnp.float64 else 1e-4)
    if name == "paper":
        assert [k.math for k in generated._KERNELS.values()] == ["the C library, lane by lane"]
    assert np.any(np.asarray(a.status) == 0)  # the batch has samples that run on ...
    if name.startswith("paper"):
        assert np.any(np.asarray(a.status) != 0)  # ... and samples that diverge, on both


@needs_cxx
def test_a_python_loop_of_step_equals_run_bit_for_bit_and_the_trajectory_too(monkeypatch):
    monkeypatch.setenv("AFSMC_NATIVE_GENERIC", "1")  # the paper's portable build of the test above (one build)
    monkeypatch.setattr(generated, "_KERNELS", {})
    setup, sc = _build([])
    su = dataclasses.replace(setup, kernel="generated", n_steps=25, save_every=5)
    st = S.init(su, sc)
    step = jax.jit(lambda x: S.step(su, sc, x))
    for _ in range(25):
        st = step(st)
    sol = S.simulate(su, sc)
    for x, y in zip(
        jax.tree_util.tree_leaves(S.solution(st).metrics), jax.tree_util.tree_leaves(sol.metrics), strict=False
    ):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    ref = S.simulate(dataclasses.replace(su, kernel="xla"), sc)
    np.testing.assert_allclose(np.asarray(sol.z), np.asarray(ref.z), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(sol.u), np.asarray(ref.u), rtol=1e-9, atol=1e-9)


def test_the_numpy_moves_of_element_numbers_are_jaxs():
    """codegen._moved_numpy (reshape, broadcast_in_dim, squeeze, transpose, slice, concatenate, rev, stack, unstack,
    split) moves element
    numbers exactly as JAX's primitive does (codegen._eval), for each equation of a function that uses them all."""

    def f(a, b):
        c = jnp.concatenate([a.reshape(2, 6), b[None, :6]], axis=0)  # reshape, slice, broadcast/reshape, concatenate
        d = jnp.transpose(jnp.broadcast_to(c[:, None, :], (3, 2, 6)), (2, 0, 1))[::-1]  # broadcast_in_dim, rev
        e, g = jnp.split(c, [2], axis=0)  # split
        h = jax.lax.stack([a[0], a[1]], axis=1)  # stack (lax's primitive), unstack below
        return jnp.squeeze(d[1:5:2, :, :1], axis=2), jax.lax.rev(c, (1,))[:, 1:6:2], e, g, h, jax.lax.unstack(h, 1)

    jaxpr = jax.make_jaxpr(f)(jnp.zeros((3, 4), jnp.int32), jnp.zeros(8, jnp.int32)).jaxpr
    seen = set()
    for eqn in jaxpr.eqns:
        ids = [np.arange(int(np.prod(v.aval.shape)), dtype=np.int32).reshape(v.aval.shape) + 100 * k
               for k, v in enumerate(eqn.invars)]  # fmt: skip
        fast = codegen._moved_numpy(eqn, ids)
        if fast is None:
            continue
        seen.add(eqn.primitive.name)
        for x, y in zip(fast, codegen._eval(eqn, ids), strict=True):
            np.testing.assert_array_equal(x, y, err_msg=str(eqn))
    want = {"reshape", "broadcast_in_dim", "squeeze", "transpose", "slice", "concatenate", "rev", "stack", "unstack",
            "split"}  # fmt: skip
    assert seen >= want, seen


def test_a_step_is_cut_into_pieces_that_pass_on_what_later_pieces_read():
    """generated._pieces on a body of the emitter's line shapes: a later piece reads a value of the loop's preamble
    as P->x and one of an earlier piece as L->x (stored there at that piece's end), its own values as they are; no
    cut falls between a declaration and the lane loop that fills it."""
    pre = ["v_f64 v1_0 = pf_v[0] * pf_v[1];", "v_f64 a2[2] = {pf_v[0], pf_v[1]};"]
    body = [
        "v_f64 v3_0 = sf_v[0] * v1_0;",
        "v_f64 v4_0;",
        "v_f64 v4_1;",
        "for (int l = 0; l < AFSMC_W; ++l) { v4_0[l] = a2[0][l]; v4_1[l] = a2[1][l]; }",
        "v_f64 v5_0 = v3_0 + v4_1;",
        "v_f64 v6_0 = v5_0 * v1_0;",
        "v_f64 v7_0 = v6_0 - v3_0;",
        "nf_v[0] = v7_0 + a2[1];",
    ]
    for first in (0, 2, 6):  # wherever the even cut falls: never inside the declarations + lane loop (lines 1..3)
        assert all(c not in (1, 2, 3) for c in generated._cuts(body, 2, first))
    piece0, fill_p, structs, calls, pieces = generated._pieces(pre, body, "k", "v_f64", 2)
    (c,) = generated._cuts(body, 2, len(pre))
    assert (
        piece0[:c] == body[:c]
        and len(pieces) == 1
        and calls == ["k_piece1(pf_v, pi_v, sf_v, si_v, nf_v, ni_v, &P, &L);"]
    )
    later = pieces[0][1]
    text = "\n".join(later)
    for name in ("v1_0", "a2"):  # the preamble's values, read through P
        assert f"P->{name}" in text and any(name in ln for ln in fill_p) and any(name in ln for ln in structs)
    crossing = {nm for ln in body[:c] for nm in generated._NAME.findall(ln)} & {
        nm for ln in body[c:] for nm in generated._NAME.findall(ln)} - {"v1_0", "a2"}  # fmt: skip
    assert crossing and all(f"L->{nm}" in text and f"L.{nm} = {nm};" in piece0 for nm in crossing)
    assert not any(f"L->{nm}" in text for nm in generated._decls(body[c:]))  # its own values stay local
    assert generated._pieces(pre, body, "k", "v_f64", 1)[0] == body  # one piece: the body unchanged
    # the VJP's pieces take its own buffers: the same cut, called with them
    params = "const v_f64* pf_v, const v_f64* sf_v, v_f64* nf_v"
    vjp = generated._pieces(pre, body, "k", "v_f64", 2, params, "pf_v, sf_v, nf_v")
    assert vjp[3] == ["k_piece1(pf_v, sf_v, nf_v, &P, &L);"] and vjp[4][0][1] == later
    assert vjp[4][0][0] == f"void k_piece1({params}, const k_P* P, k_L* L)"


@needs_cxx
@pytest.mark.slow  # two builds; by default the paper's kernel above runs in pieces (2 on 2 cores) against the XLA loop
def test_a_kernel_in_pieces_is_the_kernel_in_one_bit_for_bit(monkeypatch):
    """The same step compiled as one function and cut into three (three sources compiled at once): the same
    operations in the same order, so every leaf of the state is equal bit for bit."""
    setup, sc = _build(["controller.kind=smc_sat", "sim.method=euler"])
    sc = _batch(sc, spread=0.05)
    out = {}
    for n in (1, 3):
        monkeypatch.setenv("AFSMC_GEN_PIECES", str(n))
        monkeypatch.setattr(generated, "_KERNELS", {})
        out[n] = _run(setup, sc, "generated")
        (k,) = [k for k in generated._KERNELS.values() if isinstance(k, generated.Kernel)]
        assert open(k.source[: -len(".cpp")] + ".pieces").read().strip() == str(n)
    for (name, x), (_, y) in zip(_leaves(out[1]), _leaves(out[3]), strict=True):
        np.testing.assert_array_equal(x, y, err_msg=name)


@needs_cxx
@pytest.mark.slow  # 45 s: two reverse-mode compilations of the loop
def test_derivatives_through_the_generated_kernel_are_the_xla_loops():
    """The gradient of a loss of every metric, diverging samples in the batch: the generated kernel's derivative rule
    is the XLA loop's jvp (reverse mode by JAX's transpose of it), so the two agree to rounding."""
    setup, sc = _build([])
    sc = _batch(sc, spread=0.1, seed=1)

    def loss(kernel):
        def f(lam):
            s = sc._replace(gains=dataclasses.replace(sc.gains, lam=lam))
            st = _run(setup, s, kernel, n=15)
            m = jax.tree_util.tree_leaves(st.metrics)
            return sum(jnp.sum(jnp.where(jnp.isfinite(x), x, 0.0)) for x in m if x.dtype.kind == "f"), st.status

        return f

    (_, st_x), g_x = jax.value_and_grad(loss("xla"), has_aux=True)(sc.gains.lam)
    (_, st_g), g_g = jax.value_and_grad(loss("generated"), has_aux=True)(sc.gains.lam)
    np.testing.assert_array_equal(np.asarray(st_g), np.asarray(st_x))
    assert np.any(np.asarray(st_x) == 0) and np.any(np.asarray(st_x) != 0)
    np.testing.assert_allclose(np.asarray(g_g), np.asarray(g_x), rtol=1e-10, atol=0)


@needs_cxx
def test_the_primitive_rules_on_their_own():
    """Every rule the loop leans on, in one build (with glibc's vector math where the platform has it), against JAX
    on the same inputs (broadcasting, contractions, reductions, data movement, selects, NaN in max and min, integer
    powers, cond, per-sample indexing, the PRNG)."""
    fns = {
        "bcast_mul": lambda x, y: (x[:3, None] * y[None, :4]).reshape(-1),
        "matvec": lambda x, y: x[:9].reshape(3, 3) @ y[:3],
        "matmat": lambda x, y: (x[:6].reshape(2, 3) @ y[:6].reshape(3, 2)).reshape(-1),
        "sum_max": lambda x, y: jnp.stack([jnp.sum(x[:6].reshape(2, 3), axis=0).sum(), jnp.max(x), jnp.min(y)]),
        "move": lambda x, y: jnp.concatenate([x[1:4][::-1], x[jnp.array([5, 0])], jnp.stack([y[2], x[3]])]),
        "at_set": lambda x, y: x[:4].at[jnp.array([2, 0])].set(y[:2]),
        "where_clip": lambda x, y: jnp.concatenate([jnp.where(x > 0, x, y), jnp.clip(x, -0.5, 0.5)]),
        "nan_max": lambda x, y: jnp.maximum(x, jnp.log(y)) + jnp.minimum(jnp.log(x), y),
        "powers": lambda x, y: x**3 + x**-2 + jnp.abs(y) ** 2.5 + jnp.sign(y),
        "math": lambda x, y: jnp.exp(x) + jnp.sin(y) * jnp.cos(x) + jnp.sqrt(jnp.abs(y)) + jnp.tanh(x),
        "cond": lambda x, y: jax.lax.cond(x[0] > 0, lambda: x * 2, lambda: y - 1.0),
        "dyn": lambda x, y: jax.lax.dynamic_slice(x, ((y[0] > 0).astype(jnp.int32) * 3,), (2,)),
        "dus": lambda x, y: jax.lax.dynamic_update_slice(x, y[:2], ((y[1] > 0).astype(jnp.int32) * 4,)),
        "finite": lambda x, y: jnp.isfinite(x / jnp.where(y > 0, y, 0.0)).astype(x.dtype),
        "erfinv": lambda x, y: jax.scipy.special.erfinv(jnp.tanh(x)),
        "prng": lambda x, y: jax.random.normal(
            jax.random.fold_in(jax.random.key((x[0] > 0).astype(jnp.int32)), 3), (3,)
        ),  # fmt: skip
    }
    rng = np.random.default_rng(3)
    x = jnp.asarray(rng.standard_normal((12, B)))
    y = jnp.asarray(rng.standard_normal((12, B)))
    x = x.at[0, 0].set(jnp.nan)  # NaN through max, min, where and comparisons
    vm = {k: jax.vmap(f, in_axes=(-1, -1), out_axes=-1) for k, f in fns.items()}
    ref = {k: f(x, y) for k, f in vm.items()}

    sc = {"z0": jnp.zeros((6, B)), "x": x}
    state = {"y": y, **{k: jnp.zeros_like(v) for k, v in ref.items()}}

    def step(s, st):
        return {"y": st["y"], **{k: f(s["x"], st["y"]) for k, f in fns.items()}}

    k = generated.kernel(("rules",), _Z0(sc), jax.eval_shape(lambda: state), lambda s, st: step(s.d, st))
    assert not isinstance(k, str), k
    out = jax.jit(lambda s, st: k(s, st, 1, (B,)))(_Z0(sc), state)
    for name, r in ref.items():
        np.testing.assert_allclose(np.asarray(out[name]), np.asarray(r), rtol=1e-12, atol=1e-14, err_msg=name)


@jax.tree_util.register_pytree_node_class
class _Z0:
    """A dict with a ``z0`` attribute (the kernel reads the dtype and the batch from it)."""

    def __init__(self, d):
        self.d = d
        self.z0 = d["z0"]

    def tree_flatten(self):
        return (self.d,), None

    @classmethod
    def tree_unflatten(cls, aux, children):
        return cls(children[0])


def test_an_unsupported_primitive_is_refused_by_name_and_auto_falls_back(monkeypatch):
    def f(x):
        return jnp.cumsum(x)

    closed = jax.make_jaxpr(f)(jnp.zeros(4))
    with pytest.raises(codegen.Unsupported, match="cumsum"):
        codegen.emit_closed(codegen.Emitter(), closed, [codegen.Val((4,), "float64", elems=[f"x[{i}]" for i in
                                                                                             range(4)])])  # fmt: skip
    monkeypatch.delitem(codegen.RULES, "sin")
    monkeypatch.setattr(generated, "_KERNELS", {})
    monkeypatch.setattr(backends, "_FALLBACKS", {})
    monkeypatch.setenv(backends.SWITCH, "on")
    setup, sc = _build(["controller.kind=smc_sat", "sim.t_final=0.003"])
    why = backends.unsupported(dataclasses.replace(setup, kernel="generated"), sc)
    assert "the generator has no rule for the primitive 'sin'" in why
    with pytest.warns(backends.KernelFallbackWarning, match="generated step cannot run the generator has no rule"):
        jax.eval_shape(lambda: S.run(dataclasses.replace(setup, kernel="auto"), sc))
    with pytest.raises(ValueError, match='sim.kernel = "generated" cannot run this configuration: the generator'):
        jax.eval_shape(lambda: S.run(dataclasses.replace(setup, kernel="generated"), sc))


def test_no_compiler_is_a_reason_and_auto_takes_the_xla_loop(monkeypatch):
    monkeypatch.setenv("CXX", "/nonexistent/c++")
    monkeypatch.setattr(generated, "_KERNELS", {})
    monkeypatch.setattr(backends, "_FALLBACKS", {})
    monkeypatch.setenv(backends.SWITCH, "on")
    build.library.cache_clear()
    try:
        setup, sc = _build(["controller.kind=smc_sat", "sim.t_final=0.004"])
        assert "no C++ compiler" in backends.unsupported(setup, sc, backends.GENERATED)
        with pytest.raises(ValueError, match='sim.kernel = "generated" cannot run this configuration: not avail'):
            dataclasses.replace(setup, kernel="generated")
        with pytest.warns(backends.KernelFallbackWarning, match="no C\\+\\+ compiler"):
            sol = S.simulate(dataclasses.replace(setup, kernel="auto"), sc)
        assert int(sol.status) == 0
        assert any("no C++ compiler" in r for r in backends.fallbacks())
    finally:
        build.library.cache_clear()


def _key_cases():
    """One case per distinct (SimSetup, dtype) among the keys' examples: the generated kernel depends on those
    alone (the scenario's values are its inputs)."""
    cases: dict = {}
    for k in KEYS:
        sets = ["sim.t_final=0.05", *example_sets(k)] if k.name != "sim.t_final" else example_sets(k)
        try:
            setup, sc = _build(sets)
        except Exception:  # noqa: BLE001 - a key whose example needs others: test_every_key's business
            continue
        cases.setdefault((dataclasses.replace(setup, kernel="auto"), str(sc.z0.dtype), sc.z0.shape), (k.name, sets))
    return list(cases.values())


@needs_cxx
@pytest.mark.slow
@pytest.mark.parametrize("case", _key_cases(), ids=lambda c: c[0])
def test_every_key_at_its_example_on_the_generated_kernel(case):
    _, sets = case
    setup, sc = _build(sets)
    sc = _batch(sc, spread=0.05)
    n = min(setup.n_steps, 60)
    assert_agree(_run(setup, sc, "xla", n), _run(setup, sc, "generated", n), 1e-9 if sc.z0.dtype == jnp.float64
                 else 1e-4)  # fmt: skip


def test_the_description_names_the_lanes_the_kernel_is_built_with(monkeypatch):
    if not generated.available():
        pytest.skip(generated.description())
    monkeypatch.setitem(generated.LANES, np.dtype(np.float64), 2)
    monkeypatch.setitem(generated.LANES, np.dtype(np.float32), 16)
    assert generated.description().endswith(": 2 float64 / 16 float32 lanes")
