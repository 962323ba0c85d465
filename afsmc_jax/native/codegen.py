"""C++ from a jaxpr: the generator of the native kernels (``sim.kernel = "generated"``).

:func:`emit` turns the jaxpr of a function of one sample into straight-line C++ in which every value is a lane
vector of W samples (GCC vector extensions, :file:`generated_rt.h`). An array of the jaxpr becomes a C array of lane
vectors, element by element in row-major order; a value known when the code is generated (a literal, a constant of
the jaxpr, or anything computed from those alone) is folded here and never reaches the C++.

The heart is :data:`RULES`, one entry per primitive: the line(s) of C++ it becomes. The primitives that only move
data (broadcast, reshape, slice, concatenate, transpose, gathers at constant indices, ...) share one rule: the
primitive is applied, by JAX itself, to arrays of element numbers, and the result says which input element each
output element is. Sub-jaxprs (``jit``, ``custom_jvp_call``, ``custom_vjp_call``, ``checkpoint``) are inlined;
``cond`` evaluates its branches and selects lane by lane; the PRNG's primitives are expanded into JAX's own
definition of them (the key's implementation, and threefry2x32 as JAX lowers it), so the bits are JAX's bits.

A primitive that is not in the table raises :class:`Unsupported`, which names it (the backend then says so, and
``sim.kernel = "auto"`` falls back to the XLA loop with a warning).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend import core as jcore

C_VEC = {
    "float64": "v_f64",
    "float32": "v_f32",
    "int64": "v_i64",
    "uint64": "v_u64",
    "int32": "v_i32",
    "uint32": "v_u32",
    "int16": "v_i16",
    "uint16": "v_u16",
    "int8": "v_i8",
    "uint8": "v_u8",
    "bool": "v_b",
}
C_SCALAR = {
    "float64": "double",
    "float32": "float",
    "int64": "int64_t",
    "uint64": "uint64_t",
    "int32": "int32_t",
    "uint32": "uint32_t",
    "int16": "int16_t",
    "uint16": "uint16_t",
    "int8": "int8_t",
    "uint8": "uint8_t",
    "bool": "int64_t",
}


class Unsupported(NotImplementedError):
    """The jaxpr holds something the generator has no rule for; the message names it."""


def _key_dtype(dtype) -> bool:
    return jax.dtypes.issubdtype(dtype, jax.dtypes.extended)


def _phys(aval):
    """(shape, dtype name) of an aval as the kernel holds it: a PRNG key is its uint32 words."""
    if _key_dtype(aval.dtype):
        return tuple(aval.shape) + (2,), "uint32"  # threefry keys (the only implementation the loop uses)
    return tuple(aval.shape), np.dtype(aval.dtype).name


class Val:
    """A value of the jaxpr in the kernel: a constant (``const``, known now) or its elements, each a C++
    expression of one lane vector (``elems``, row-major: a variable, an element of an input array, a literal)."""

    def __init__(self, shape, dtype, elems=None, const=None, varying=True):
        self.shape, self.dtype, self.elems, self.const = tuple(shape), dtype, elems, const
        self.varying = varying and const is None  # changes from step to step (else: computed once, before the loop)

    @property
    def size(self) -> int:
        return math.prod(self.shape)

    @property
    def vec(self) -> str:
        if self.dtype not in C_VEC:
            raise Unsupported(f"dtype {self.dtype}")
        return C_VEC[self.dtype]


def _lit(x, dtype: str) -> str:
    """A C++ literal of scalar ``x`` in ``dtype``."""
    if dtype == "bool":
        return "-1" if bool(x) else "0"
    if dtype.startswith("float"):
        x = float(x)
        if math.isnan(x):
            return f"std::numeric_limits<{C_SCALAR[dtype]}>::quiet_NaN()"
        if math.isinf(x):
            return ("-" if x < 0 else "") + f"std::numeric_limits<{C_SCALAR[dtype]}>::infinity()"
        return f"({C_SCALAR[dtype]}){float(x).hex()}"
    return f"({C_SCALAR[dtype]}){int(x)}{'ULL' if dtype.startswith('u') else 'LL'}"


class Emitter:
    """Collects the C++ of one jaxpr: ``body`` (what each step computes), ``pre`` (what depends on no varying input:
    computed once per call, before the loop of steps), ``statics`` (tables of indices). Every element of every value
    is a variable of its own (the compiler keeps them in registers where it can); only an array indexed per sample
    (a delay buffer) is a C array."""

    def __init__(self, tag: str = ""):
        self.tag = tag  # in every name: the emitters of one source (a step and its VJP) never share a name
        self.body: list[str] = []
        self.pre: list[str] = []
        self.lines = self.body  # where the rule being emitted writes
        self.varying = True
        self.statics: list[str] = []
        self._n = 0
        self._tables: dict = {}
        self.cse: dict = {}
        self.rcp: dict = {}
        self.reciprocals = False

    def name(self, prefix="v") -> str:
        self._n += 1
        return f"{prefix}{self.tag}{self._n}"

    def new(self, shape, dtype) -> Val:
        """A value whose elements the rule then sets (:meth:`set`), each once."""
        n = self.name()
        size = int(np.prod(shape, dtype=int))
        return Val(shape, dtype, elems=[f"{n}_{k}" for k in range(size)], varying=self.varying)

    def set(self, v: Val, k: int, expr: str) -> None:
        self.lines.append(f"{v.vec} {v.elems[k]} = {expr};")

    def table(self, values, ctype="int32_t") -> str:
        """A static table of ``values`` (shared between equal tables)."""
        values = tuple(int(x) for x in values)
        key = (ctype, values)
        if key not in self._tables:
            t = self.name("t")
            self.statics.append(f"static const {ctype} {t}[{len(values)}] = {{{', '.join(map(str, values))}}};")
            self._tables[key] = t
        return self._tables[key]

    def el(self, v: Val, k: int) -> str:
        """The C++ expression of element ``k`` of ``v`` (a value of size 1 broadcasts)."""
        if v.const is None:
            return v.elems[0 if v.size == 1 else k]
        flat = np.asarray(v.const).reshape(-1)
        return f"bc<{v.vec}>({_lit(flat[0 if flat.size == 1 else k], v.dtype)})"

    def array(self, v: Val) -> str:
        """``v`` as a C array of lane vectors (for indexing per sample); its name."""
        a = self.name("a")
        self.lines.append(f"{v.vec} {a}[{max(v.size, 1)}] = {{{', '.join(self.el(v, k) for k in range(v.size))}}};")
        return a

    def elementwise(self, out: Val, args, expr) -> Val:
        """out[k] = expr(*(element k of each arg)); lax's binary operations broadcast size-1 axes (e.g. (3, 1) *
        (1, 4)), and so does this."""
        idx = []
        for a in args:
            if a.size == 1 or a.shape == out.shape:
                idx.append(None)
            else:
                idx.append(np.broadcast_to(np.arange(a.size).reshape(a.shape), out.shape).reshape(-1))
        for k in range(out.size):
            terms = [self.el(a, k if t is None else int(t[k])) for a, t in zip(args, idx, strict=False)]
            self.set(out, k, expr(*terms))
        return out


# ---------------------------------------------------------------------------------------------------- the rules
RULES: dict = {}


def rule(*names):
    def deco(f):
        for n in names:
            RULES[n] = f
        return f

    return deco


def _out(em, eqn, i=0):
    shape, dtype = _phys(eqn.outvars[i].aval)
    return em.new(shape, dtype)


def _unary(expr_f, expr_i=None):
    def r(em, eqn, x):
        o = _out(em, eqn)
        e = expr_f if (expr_i is None or o.dtype.startswith("float")) else expr_i
        return [em.elementwise(o, [x], lambda a: e(a, o))]

    return r


def _binary(expr_f, expr_i=None):
    def r(em, eqn, x, y):
        o = _out(em, eqn)
        e = expr_f if (expr_i is None or x.dtype.startswith("float")) else expr_i
        return [em.elementwise(o, [x, y], lambda a, b: e(a, b, o))]

    return r


for _n, _e in {
    "add": lambda a, b, o: f"{a} + {b}",
    "sub": lambda a, b, o: f"{a} - {b}",
    "mul": lambda a, b, o: f"{a} * {b}",
    "and": lambda a, b, o: f"{a} & {b}",
    "or": lambda a, b, o: f"{a} | {b}",
    "xor": lambda a, b, o: f"{a} ^ {b}",
    "pow": lambda a, b, o: f"vpow({a}, {b})",
    "atan2": lambda a, b, o: f"vatan2({a}, {b})",
    "nextafter": lambda a, b, o: f"vnextafter({a}, {b})",
}.items():
    RULES[_n] = _binary(_e)


@rule("add_any")
def _add_any(em, eqn, x, y):
    """x + y, the sum of two cotangents of a transposed jaxpr (a VJP); an element that is a constant zero on one
    side is the other side's element, no operation (XLA's algebraic simplifier does the same, A + 0 => A). Half of
    the lines of a step's VJP are such sums: the transposes of slices and pads fill zeros."""
    o = _out(em, eqn)
    if x.size != o.size or y.size != o.size:
        return [em.elementwise(o, [x, y], lambda a, b: f"{a} + {b}")]

    def zero(v, k):  # a constant zero, or an element that is the literal zero (a pad's fill, moved in)
        if v.const is not None:
            return np.asarray(v.const).reshape(-1)[k] == 0
        return v.elems[k] == f"bc<{v.vec}>({_lit(0, v.dtype)})"

    for k in range(o.size):
        if zero(y, k):
            o.elems[k] = em.el(x, k)
        elif zero(x, k):
            o.elems[k] = em.el(y, k)
        else:
            em.set(o, k, f"{em.el(x, k)} + {em.el(y, k)}")
    return [o]


@rule("div")
def _div(em, eqn, x, y):
    """x / y; with ``Emitter.reciprocals`` a float divisor used more than once, or one that is the same in every step,
    becomes one reciprocal and products (one rounding more: <= 1 ulp; float division is the slowest operation)."""
    o = _out(em, eqn)
    if not (em.reciprocals and o.dtype.startswith("float")) or y.const is not None:
        return [em.elementwise(o, [x, y], lambda a, b: f"{a} / {b}")]

    def rcp(b):
        if b not in em.rcp:
            r = em.name("r")
            (em.pre if not y.varying else em.lines).append(f"{o.vec} {r} = bc<{o.vec}>(1) / {b};")
            em.rcp[b] = r
        return em.rcp[b]

    return [em.elementwise(o, [x, y], lambda a, b: f"{a} * {rcp(b)}")]


RULES["max"] = _binary(lambda a, b, o: f"vmax({a}, {b})", lambda a, b, o: f"imax({a}, {b})")
RULES["min"] = _binary(lambda a, b, o: f"vmin({a}, {b})", lambda a, b, o: f"imin({a}, {b})")
RULES["rem"] = _binary(lambda a, b, o: f"vfmod({a}, {b})", lambda a, b, o: f"{a} % {b}")
for _n, _op in {"eq": "==", "ne": "!=", "lt": "<", "le": "<=", "gt": ">", "ge": ">="}.items():
    RULES[_n] = _binary(functools.partial(lambda op, a, b, o: f"as_b({a} {op} {b})", _op))

for _n, _e in {
    "neg": lambda a, o: f"-{a}",
    "exp": lambda a, o: f"vexp({a})",
    "log": lambda a, o: f"vlog({a})",
    "sin": lambda a, o: f"vsin({a})",
    "cos": lambda a, o: f"vcos({a})",
    "tan": lambda a, o: f"vtan({a})",
    "tanh": lambda a, o: f"vtanh({a})",
    "asin": lambda a, o: f"vasin({a})",
    "acos": lambda a, o: f"vacos({a})",
    "atan": lambda a, o: f"vatan({a})",
    "sqrt": lambda a, o: f"vsqrt({a})",
    "rsqrt": lambda a, o: f"bc<{o.vec}>(1) / vsqrt({a})",
    "cbrt": lambda a, o: f"vcbrt({a})",
    "log1p": lambda a, o: f"vlog1p({a})",
    "expm1": lambda a, o: f"vexpm1({a})",
    "exp2": lambda a, o: f"vexp2({a})",
    "floor": lambda a, o: f"vfloor({a})",
    "ceil": lambda a, o: f"vceil({a})",
    "erf": lambda a, o: f"verf({a})",
    "erf_inv": lambda a, o: f"verfinv({a})",
    "square": lambda a, o: f"{a} * {a}",
    "logistic": lambda a, o: f"bc<{o.vec}>(1) / (bc<{o.vec}>(1) + vexp(-{a}))",
    "is_finite": lambda a, o: f"as_b(({a} - {a}) == ({a} - {a}))",
}.items():
    RULES[_n] = _unary(_e)
RULES["not"] = _unary(lambda a, o: f"~{a}")
RULES["abs"] = _unary(lambda a, o: f"vabs_f({a})", lambda a, o: f"sel(as_b({a} < 0), -{a}, {a})")
RULES["sign"] = _unary(
    lambda a, o: f"vsign({a})", lambda a, o: f"cvt<{o.vec}>(-as_b({a} > 0)) - cvt<{o.vec}>(-as_b({a} < 0))"
)


@rule("round")
def _round(em, eqn, x):
    o = _out(em, eqn)
    fn = "vround_even" if "EVEN" in str(eqn.params.get("rounding_method")) else "vround_away"
    return [em.elementwise(o, [x], lambda a: f"{fn}({a})")]


@rule("integer_pow")
def _integer_pow(em, eqn, x):
    """x ** y by repeated squaring, as lax lowers it (the same products in the same order)."""
    y = int(eqn.params["y"])
    o = _out(em, eqn)
    if y == 0:
        return [em.elementwise(o, [x], lambda a: f"bc<{o.vec}>(1)")]

    def expr(a):
        acc, base, n = None, a, abs(y)
        terms = []
        while n:
            if n & 1:
                acc = base if acc is None else f"({acc} * {base})"
            n >>= 1
            if n:
                base = f"({base} * {base})"
            terms.append(acc)
        return acc if y > 0 else f"bc<{o.vec}>(1) / {acc}"

    return [em.elementwise(o, [x], expr)]


@rule("shift_left", "shift_right_logical", "shift_right_arithmetic")
def _shift(em, eqn, x, s):
    o = _out(em, eqn)
    bits = 8 * np.dtype(o.dtype).itemsize
    u = o.vec.replace("v_i", "v_u")
    name = eqn.primitive.name
    if name == "shift_left":
        f = lambda a, b: f"sel(as_b(cvt<{u}>({b}) < {bits}), {a} << {b}, bc<{o.vec}>(0))"  # noqa: E731
    elif name == "shift_right_logical":
        f = lambda a, b: (  # noqa: E731
            f"sel(as_b(cvt<{u}>({b}) < {bits}), ({o.vec})(({u}){a} >> ({u}){b}), bc<{o.vec}>(0))"
        )
    else:
        f = lambda a, b: f"({a} >> imin({b}, bc<{o.vec}>({bits - 1})))"  # noqa: E731
    return [em.elementwise(o, [x, s], f)]


@rule("select_n")
def _select_n(em, eqn, p, *cases):
    o = _out(em, eqn)

    def expr(pk, *ck):
        if p.dtype == "bool":
            return f"sel({pk}, {ck[1]}, {ck[0]})"
        e = ck[-1]
        for j in range(len(ck) - 2, -1, -1):
            e = f"sel(as_b({pk} == {j}), {ck[j]}, {e})"
        return e

    return [em.elementwise(o, [p, *cases], expr)]


@rule("clamp")
def _clamp(em, eqn, lo, x, hi):
    o = _out(em, eqn)
    mx, mn = ("vmax", "vmin") if o.dtype.startswith("float") else ("imax", "imin")
    return [em.elementwise(o, [lo, x, hi], lambda a, b, c: f"{mn}({mx}({b}, {a}), {c})")]


@rule("convert_element_type")
def _convert(em, eqn, x):
    _, dtype = _phys(eqn.outvars[0].aval)
    if dtype == x.dtype:
        return [x]
    o = _out(em, eqn)
    if x.dtype == "bool":
        return [em.elementwise(o, [x], lambda a: f"from_b<{o.vec}>({a})")]
    if dtype == "bool":
        return [em.elementwise(o, [x], lambda a: f"as_b({a} != 0)")]
    return [em.elementwise(o, [x], lambda a: f"cvt<{o.vec}>({a})")]


@rule("bitcast_convert_type")
def _bitcast(em, eqn, x):
    o = _out(em, eqn)
    if np.dtype(o.dtype).itemsize != np.dtype(x.dtype).itemsize:
        raise Unsupported("bitcast_convert_type between element sizes")
    return [em.elementwise(o, [x], lambda a: f"({o.vec})({a})")]


@rule("stop_gradient", "copy", "copy_p", "optimization_barrier")
def _identity(em, eqn, *xs):
    return list(xs)


# ----------------------------------------------------------------- data movement: element numbers through JAX
MOVES = (
    "broadcast_in_dim",
    "reshape",
    "squeeze",
    "transpose",
    "slice",
    "concatenate",
    "rev",
    "pad",
    "split",
    "stack",
    "unstack",
    "gather",
    "dynamic_slice",
    "scatter",
    "dynamic_update_slice",
)
# the operands that are data (moved); the others (indices) must be known when the code is generated
_DATA = {"gather": (0,), "dynamic_slice": (0,), "scatter": (0, 2), "dynamic_update_slice": (0, 1)}


def _moved_numpy(eqn, ids):
    """The common moves of element numbers in NumPy (exact: integers moved, nothing computed), or None: JAX's own
    primitive then moves them (:func:`_eval`, an XLA compile per new shape, ~10 ms: most of the emitter's time)."""
    name, p, x = eqn.primitive.name, eqn.params, ids[0]
    if name == "reshape" and p.get("dimensions") is None:
        return [x.reshape(p["new_sizes"])]
    if name == "broadcast_in_dim" and not p.get("sharding"):
        shape = [1] * len(p["shape"])
        for i, d in enumerate(p["broadcast_dimensions"]):
            shape[d] = x.shape[i]
        return [np.broadcast_to(x.reshape(shape), p["shape"])]
    if name == "squeeze":
        return [np.squeeze(x, axis=tuple(p["dimensions"]))]
    if name == "transpose":
        return [np.transpose(x, p["permutation"])]
    if name == "slice":
        strides = p.get("strides") or (1,) * x.ndim
        idx = tuple(slice(a, b, c) for a, b, c in zip(p["start_indices"], p["limit_indices"], strides, strict=True))
        return [x[idx]]
    if name == "concatenate":
        return [np.concatenate(ids, axis=p["dimension"])]
    if name == "rev":
        return [np.flip(x, axis=tuple(p["dimensions"]))]
    if name == "stack":
        return [np.stack(ids, axis=p["axis"])]
    if name == "unstack":
        return list(np.moveaxis(x, p["axis"], 0))
    if name == "split":
        return np.split(x, np.cumsum(p["sizes"])[:-1], axis=p["axis"])
    return None


def _moved(eqn, ids) -> list[np.ndarray]:
    out = _moved_numpy(eqn, ids)
    return _eval(eqn, ids) if out is None else [np.ascontiguousarray(r) for r in out]


def _move(em, eqn, *args):
    name = eqn.primitive.name
    data = _DATA.get(name, tuple(range(len(args))))
    if any(args[i].const is None for i in range(len(args)) if i not in data):
        if name == "dynamic_slice":
            return _dynamic_slice(em, eqn, *args)
        if name == "dynamic_update_slice":
            return _dynamic_update_slice(em, eqn, *args)
        raise Unsupported(f"{name} at indices computed per sample")
    ids, base = [], 0
    for i, a in enumerate(args):
        if i in data:
            ids.append(np.arange(base, base + a.size, dtype=np.int32).reshape(a.shape))
            base += a.size
        else:
            ids.append(np.asarray(a.const))
    res = _moved(eqn, ids)
    srcs = [a for i, a in enumerate(args) if i in data]
    starts = np.cumsum([0] + [a.size for a in srcs])
    outs = []
    for r, var in zip(res, eqn.outvars, strict=True):
        r = r.reshape(-1)
        j = np.searchsorted(starts, r, side="right") - 1
        shape, dtype = _phys(var.aval)
        if all(srcs[q].const is not None for q in set(j.tolist())):
            vals = np.array([np.asarray(srcs[q].const).reshape(-1)[e - starts[q]] for q, e in zip(j, r, strict=False)])
            outs.append(Val(shape, dtype, const=vals.reshape(shape).astype(dtype)))
            continue
        # the elements are the inputs' elements, renamed: no code
        elems = [em.el(srcs[q], int(e - starts[q])) for q, e in zip(j, r, strict=False)]
        outs.append(Val(shape, dtype, elems=elems, varying=any(srcs[q].varying for q in set(j.tolist()))))
    return outs


for _n in MOVES:
    RULES[_n] = _move


def _starts(em, operand_shape, window, idx) -> str:
    """C++ computing ``o``, the flat offset of the window's first element in lane l, clamped as XLA does."""
    strides = [int(np.prod(operand_shape[d + 1 :], dtype=int)) for d in range(len(operand_shape))]
    lines = ["int64_t o = 0;"]
    for d, s in enumerate(idx):
        hi = operand_shape[d] - window[d]
        lines.append(f"{{ int64_t s = (int64_t)({em.el(s, 0)})[l]; s = s < 0 ? 0 : (s > {hi} ? {hi} : s); "
                     f"o += s * {strides[d]}; }}")  # fmt: skip
    return " ".join(lines)


def _rel(operand_shape, window) -> np.ndarray:
    """The flat offsets of a window's elements from its first, row-major over the window."""
    full = np.arange(int(np.prod(operand_shape, dtype=int))).reshape(operand_shape)
    return full[tuple(slice(0, w) for w in window)].reshape(-1)


def _dynamic_slice(em, eqn, x, *idx):
    window = tuple(eqn.params["slice_sizes"])
    src = em.array(x)
    o = _out(em, eqn)
    rel = _rel(x.shape, window)
    for k in range(o.size):
        em.lines.append(f"{o.vec} {o.elems[k]};")
    copy = " ".join(f"{o.elems[q]}[l] = {src}[o + {int(rel[q])}][l];" for q in range(o.size))
    em.lines.append(f"for (int l = 0; l < AFSMC_W; ++l) {{ {_starts(em, x.shape, window, idx)} {copy} }}")
    return [o]


def _dynamic_update_slice(em, eqn, x, u, *idx):
    dst = em.array(x)
    rel = _rel(x.shape, u.shape)
    copy = " ".join(f"{dst}[o + {int(rel[q])}][l] = ({em.el(u, q)})[l];" for q in range(u.size))
    em.lines.append(f"for (int l = 0; l < AFSMC_W; ++l) {{ {_starts(em, x.shape, u.shape, idx)} {copy} }}")
    shape, dtype = _phys(eqn.outvars[0].aval)
    return [Val(shape, dtype, elems=[f"{dst}[{k}]" for k in range(x.size)], varying=em.varying)]


# ------------------------------------------------------------------------------------- contractions, reductions
@rule("dot_general")
def _dot_general(em, eqn, a, b):
    (lc, rc), (lb, rb) = eqn.params["dimension_numbers"]
    A = np.arange(a.size).reshape(a.shape)
    B = np.arange(b.size).reshape(b.shape)
    lf = [d for d in range(len(a.shape)) if d not in lc and d not in lb]
    rf = [d for d in range(len(b.shape)) if d not in rc and d not in rb]
    A = A.transpose([*lb, *lf, *lc]).reshape(
        int(np.prod([a.shape[d] for d in lb], dtype=int)), -1, int(np.prod([a.shape[d] for d in lc], dtype=int))
    )
    B = B.transpose([*rb, *rf, *rc]).reshape(A.shape[0], -1, A.shape[2])
    o = _out(em, eqn)
    k = 0
    for bi in range(A.shape[0]):
        for i in range(A.shape[1]):
            for j in range(B.shape[1]):
                terms = [f"{em.el(a, int(p))} * {em.el(b, int(q))}" for p, q in zip(A[bi, i], B[bi, j], strict=False)]
                em.set(o, k, " + ".join(terms) if terms else f"bc<{o.vec}>(0)")
                k += 1
    return [o]


def _reduce(combine, init):
    def r(em, eqn, x):
        axes = tuple(eqn.params["axes"])
        keep = [d for d in range(len(x.shape)) if d not in axes]
        X = np.arange(x.size).reshape(x.shape).transpose([*keep, *axes]).reshape(-1, int(np.prod(
            [x.shape[d] for d in axes], dtype=int)))  # fmt: skip
        o = _out(em, eqn)
        for k in range(X.shape[0]):
            terms = [em.el(x, int(e)) for e in X[k]]
            e = terms[0] if terms else init(o)
            for t in terms[1:]:
                e = combine(e, t, o)
            em.set(o, k, e)
        return [o]

    return r


RULES["reduce_sum"] = _reduce(lambda a, b, o: f"{a} + {b}", lambda o: f"bc<{o.vec}>(0)")
RULES["reduce_prod"] = _reduce(lambda a, b, o: f"{a} * {b}", lambda o: f"bc<{o.vec}>(1)")
RULES["reduce_and"] = _reduce(lambda a, b, o: f"({a} & {b})", lambda o: "bc<v_b>(-1)")
RULES["reduce_or"] = _reduce(lambda a, b, o: f"({a} | {b})", lambda o: "bc<v_b>(0)")
RULES["reduce_max"] = _reduce(
    lambda a, b, o: f"{'vmax' if o.dtype.startswith('float') else 'imax'}({a}, {b})",
    lambda o: f"bc<{o.vec}>(-std::numeric_limits<{C_SCALAR[o.dtype]}>::infinity())",
)
RULES["reduce_min"] = _reduce(
    lambda a, b, o: f"{'vmin' if o.dtype.startswith('float') else 'imin'}({a}, {b})",
    lambda o: f"bc<{o.vec}>(std::numeric_limits<{C_SCALAR[o.dtype]}>::infinity())",
)


# --------------------------------------------------------------------------------- control flow, sub-jaxprs, PRNG
def _sub(params):
    for k in ("jaxpr", "call_jaxpr", "fun_jaxpr"):
        j = params.get(k)
        if j is not None:
            return j
    return None


@rule("cond")
def _cond(em, eqn, index, *ops):
    branches = eqn.params["branches"]
    if index.const is not None:
        b = int(np.clip(np.asarray(index.const).reshape(()), 0, len(branches) - 1))
        return emit_closed(em, branches[b], ops)
    results = [emit_closed(em, br, ops) for br in branches]
    outs = []
    for n, var in enumerate(eqn.outvars):
        o = em.new(*_phys(var.aval))
        cases = [r[n] for r in results]

        def expr(ik, *ck):
            if index.dtype == "bool":
                return f"sel({ik}, {ck[1]}, {ck[0]})"
            e = ck[-1]
            for j in range(len(ck) - 2, -1, -1):
                e = f"sel(as_b({ik} <= {j}), {ck[j]}, {e})"  # an index out of range clamps, as XLA's
            return e

        outs.append(em.elementwise(o, [index, *cases], expr))
    return outs


def _trace(f, *avals):
    return jax.make_jaxpr(f)(*(jax.ShapeDtypeStruct(s, d) for s, d in avals))


@rule("random_wrap", "random_unwrap")
def _wrap(em, eqn, x):
    return [x]


def _key_impl(eqn):
    aval = eqn.invars[0].aval if eqn.primitive.name != "random_seed" else None
    impl = eqn.params["impl"] if aval is None else aval.dtype._impl
    if impl.key_shape != (2,):
        raise Unsupported(f"{eqn.primitive.name} of the PRNG {impl.name}")
    if aval is not None and aval.shape != ():
        raise Unsupported(f"{eqn.primitive.name} of an array of keys")
    return impl


@rule("random_seed")
def _random_seed(em, eqn, seed):
    impl = _key_impl(eqn)
    return emit_closed(em, _trace(impl.seed, (seed.shape, seed.dtype)), [seed])


@rule("random_fold_in")
def _random_fold_in(em, eqn, key, msg):
    impl = _key_impl(eqn)
    if msg.shape != ():
        raise Unsupported("random_fold_in of an array of messages")
    return emit_closed(em, _trace(impl.fold_in, ((2,), "uint32"), ((), msg.dtype)), [key, msg])


@rule("random_bits")
def _random_bits(em, eqn, key):
    impl = _key_impl(eqn)
    bw, shape = eqn.params["bit_width"], tuple(eqn.params["shape"])
    return emit_closed(em, _trace(lambda k: impl.random_bits(k, bw, shape), ((2,), "uint32")), [key])


@rule("random_split")
def _random_split(em, eqn, key):
    impl = _key_impl(eqn)
    shape = tuple(eqn.params["shape"])
    return emit_closed(em, _trace(lambda k: impl.split(k, shape), ((2,), "uint32")), [key])


@rule("threefry2x32")
def _threefry(em, eqn, *args):
    from jax._src.random import threefry2x32 as tf  # deferred: JAX's own definition of the hash, private

    shape = _phys(eqn.outvars[0].aval)[0]
    f = lambda *a: tf._threefry2x32_lowering(  # noqa: E731
        *(jnp.broadcast_to(x, shape) for x in a), use_rolled_loops=False
    )
    return emit_closed(em, _trace(f, *((a.shape, a.dtype) for a in args)), list(args))


# ---------------------------------------------------------------------------------------------------- the walk
def _eval(eqn, args) -> list[np.ndarray]:
    """The equation applied to known arrays, now (also while an outer function is being traced)."""
    with jax.ensure_compile_time_eval():
        res = eqn.primitive.bind(*map(jnp.asarray, args), **eqn.params)
    return [np.asarray(r) for r in (res if eqn.primitive.multiple_results else [res])]


def _cse_key(eqn, vals):
    """Equal equations on equal inputs give equal outputs (every rule is pure): the key of one (None: not
    shared)."""
    if eqn.primitive.name == "cond":
        return None
    params = tuple(sorted((k, repr(v)) for k, v in eqn.params.items()))
    ins = tuple((tuple(v.elems), v.shape, v.dtype) if v.const is None else (v.shape, v.dtype,
                np.asarray(v.const).tobytes()) for v in vals)  # fmt: skip
    return (eqn.primitive.name, params, ins, tuple(str(o.aval) for o in eqn.outvars))


def _foldable(eqn, vals) -> bool:
    if not all(v.const is not None for v in vals):
        return False
    avals = [v.aval for v in (*eqn.invars, *eqn.outvars) if hasattr(v, "aval")]
    return not any(_key_dtype(a.dtype) for a in avals) and eqn.primitive.name not in ("threefry2x32",)


def emit_closed(em: Emitter, closed, args) -> list[Val]:
    """Emit a ClosedJaxpr (or Jaxpr) applied to ``args`` (Vals); returns its outputs (Vals)."""
    if isinstance(closed, jcore.ClosedJaxpr):
        jaxpr, consts = closed.jaxpr, closed.consts
    else:
        jaxpr, consts = closed, []
    env: dict = {}
    for v, c in zip(jaxpr.constvars, consts, strict=True):
        if _key_dtype(v.aval.dtype):
            c = jax.random.key_data(c)
        env[v] = Val(*_phys(v.aval), const=np.asarray(c))
    for v, a in zip(jaxpr.invars, args, strict=True):
        env[v] = a

    def read(x):
        if isinstance(x, jcore.Literal):
            shape, dtype = _phys(x.aval)
            return Val(shape, dtype, const=np.asarray(x.val, dtype=dtype).reshape(shape))
        return env[x]

    for eqn in jaxpr.eqns:
        vals = [read(x) for x in eqn.invars]
        name = eqn.primitive.name
        if _foldable(eqn, vals):
            res = _eval(eqn, [v.const for v in vals])
            outs = [Val(*_phys(var.aval), const=np.asarray(r)) for r, var in zip(res, eqn.outvars, strict=True)]
        elif name in RULES:
            key = _cse_key(eqn, vals)
            if key is not None and key in em.cse:
                outs = em.cse[key]
            else:
                # loop-invariant code motion: an equation of values that do not change between steps goes before
                # the loop (a cond too: its branches are all evaluated anyway)
                prev = em.varying, em.lines
                em.varying = any(v.varying for v in vals)
                em.lines = em.body if em.varying else em.pre
                try:
                    outs = RULES[name](em, eqn, *vals)
                finally:
                    em.varying, em.lines = prev
                if key is not None:
                    em.cse[key] = outs
        elif _sub(eqn.params) is not None:
            outs = emit_closed(em, _sub(eqn.params), vals)
        else:
            raise Unsupported(f"the primitive {name!r}")
        for var, o in zip(eqn.outvars, outs, strict=True):
            if not isinstance(var, jcore.DropVar):
                env[var] = o
    return [read(x) for x in jaxpr.outvars]
