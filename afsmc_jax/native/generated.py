"""The generated kernel: core's own step, traced for one sample and emitted as C++ (``sim.kernel = "generated"``).

The loop's public step (:func:`afsmc_jax.core.simulate.step`) of one sample is traced to a jaxpr, which
:mod:`afsmc_jax.native.codegen` emits as C++ over lane vectors of W samples; the kernel runs K steps per call (the
whole run, or a block of the recorded trajectory), metrics, status and freeze included, so a tile of samples stays
in registers and L1 across steps. No physics is written here: every configuration the loop can build -- every
controller (a user's too), every realism option, n modes, Euler, Heun, RK4, continuous or sampled control, float32
or float64 -- is the step JAX traces. A primitive the generator has no rule for is refused by name
(:func:`unsupported`), and ``sim.kernel = "auto"`` then takes the XLA loop with a warning.

* **State in two buffers.** The scenario's leaves and the loop state's leaves are packed, batch-last, into one
  float buffer and one int32 buffer each (bools as 0 / 1, uint32 and the PRNG keys' words bit for bit); the traced
  function unpacks them, steps and packs again, so the kernel has one signature for every configuration.
* **Same numbers** as the XLA loop to rounding: the same operations, IEEE, no fast-math, no FMA contraction; exp,
  log, sin, cos from glibc's vector math on x86-64 (libmvec), else the C library lane by lane. Each lane computes
  alone, so results do not depend on the chunk, the batch size or the device.
* **Derivatives** are the XLA loop's: the call is a ``jax.custom_jvp`` whose rule is ``jax.jvp`` of the XLA steps on
  the same inputs (forward mode directly, reverse mode by JAX's transpose of that rule).
* **Builds.** The source is keyed by the jaxpr, the run-time header and the lane width, kept in the compilation
  cache (``<cache>/native``) with its library (:mod:`afsmc_jax.native.build`), so a warm cache neither generates nor
  compiles. No compiler, or a failed build, is a reason (:func:`unsupported`), never an error of the run.
"""

from __future__ import annotations

import ctypes
import dataclasses
import hashlib
import os
import re
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend import core as jcore

from afsmc_jax.core.backends import Backend
from afsmc_jax.native import build, codegen
from afsmc_jax.runtime.compile_cache import cache_dir

HERE = os.path.dirname(os.path.abspath(__file__))
RUNTIME = os.path.join(HERE, "generated_rt.h")
# lanes per vector: two AVX2 registers of float64 / float32 (the widths measured fastest here, docs/performance.md)
LANES = {
    np.dtype(np.float64): int(os.environ.get("AFSMC_GEN_W64", 4)),
    np.dtype(np.float32): int(os.environ.get("AFSMC_GEN_W32", 8)),
}


# -O2: the generated code is straight-line; -O3 compiled 10-20 % longer and ran no faster beyond the noise here;
# -fno-math-errno and -fno-trapping-math change no result (IEEE arithmetic kept) and let sqrt be one instruction
OPT = "-O2 -fno-math-errno -fno-trapping-math"
# the step's VJP, ~13k lines (now cut into pieces: _source_adjoint): one region for the register allocator built it
# whole in ~20 s instead of ~32 s here (-O1 took 155 s); it changes no operation
ADJOINT_OPT = OPT + " -fira-region=one"


class _Leaf:
    """Where one leaf of a pytree lives in the packed buffers: group "f" (floats) or "i" (int32), its offset and size
    there, its per-sample shape (``lead``), its kind (float, int32, uint32, bool, key) and whether the batched leaf
    had the batch axes (an unbatched one is broadcast in and read back from lane 0)."""

    def __init__(self, group, offset, lead, kind, batched, shape, dtype):
        self.group, self.offset, self.lead, self.kind = group, offset, lead, kind
        self.batched, self.shape, self.dtype = batched, shape, dtype
        self.size = int(np.prod(lead, dtype=int))


def _layout(tree, batch: tuple, dtype) -> tuple[list[_Leaf], object, int, int]:
    """The packing of a batched pytree (batch-last): its leaves, treedef and the sizes of the two buffers."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    out, nf, ni = [], 0, 0
    nb = len(batch)
    for x in leaves:
        if codegen._key_dtype(x.dtype):
            shape, kind = tuple(x.shape), "key"
            try:
                full = np.broadcast_shapes(shape, batch)
            except ValueError:
                full = shape + batch
            lead = full[: len(full) - nb] + (2,)
            batched = shape[len(shape) - nb :] == batch and nb > 0
        else:
            shape = tuple(np.shape(x))
            dt = np.dtype(x.dtype)
            kind = (
                "float"
                if dt == np.dtype(dtype)
                else {"int32": "int32", "uint32": "uint32", "bool": "bool"}.get(dt.name)
            )
            if kind is None:
                raise codegen.Unsupported(f"a loop leaf of dtype {dt.name}")
            try:
                full = np.broadcast_shapes(shape, batch)
            except ValueError:
                full = shape + batch
            lead = full[: len(full) - nb]
            batched = nb > 0 and shape[len(shape) - nb :] == batch and len(shape) >= nb
        size = int(np.prod(lead, dtype=int))
        if kind == "float":
            out.append(_Leaf("f", nf, lead, kind, batched, shape, x.dtype))
            nf += size
        else:
            out.append(_Leaf("i", ni, lead, kind, batched, shape, x.dtype))
            ni += size
    return out, treedef, nf, ni


def _pack_one(x, leaf: _Leaf, dtype):
    """One sample's leaf -> its flat run in its buffer (per-sample, inside the traced function)."""
    if leaf.kind == "key":
        x = jax.random.key_data(x)
    x = jnp.reshape(x, (-1,))
    if leaf.kind == "float":
        return x.astype(dtype)
    if leaf.kind in ("uint32", "key"):
        return jax.lax.bitcast_convert_type(x.astype(jnp.uint32), jnp.int32)
    return x.astype(jnp.int32)


def _unpack_one(f, i, leaf: _Leaf):
    if leaf.group == "f":
        return f[leaf.offset : leaf.offset + leaf.size].reshape(leaf.lead).astype(leaf.dtype)
    x = i[leaf.offset : leaf.offset + leaf.size].reshape(leaf.lead)
    if leaf.kind == "bool":
        return x != 0
    if leaf.kind == "uint32":
        return jax.lax.bitcast_convert_type(x, jnp.uint32)
    if leaf.kind == "key":
        return jax.random.wrap_key_data(jax.lax.bitcast_convert_type(x, jnp.uint32))
    return x


def _pack_batched(tree, layout, nf, ni, batch, dtype):
    """A batched pytree -> (F (nf, N), I (ni, N)) buffers."""
    leaves = jax.tree_util.tree_leaves(tree)
    n, nb = int(np.prod(batch, dtype=int)), len(batch)
    fs, is_ = [], []
    for x, leaf in zip(leaves, layout, strict=True):
        if leaf.kind == "key":
            x = jax.random.key_data(x)  # (..., 2): the words last; they go before the batch axes
            x = jnp.moveaxis(x, -1, x.ndim - 1 - nb) if leaf.batched else x.reshape(x.shape + (1,) * nb)
        x = jnp.broadcast_to(jnp.asarray(x), leaf.lead + batch).reshape(leaf.size, n)
        if leaf.group == "f":
            fs.append(x.astype(dtype))
        elif leaf.kind in ("uint32", "key"):
            is_.append(jax.lax.bitcast_convert_type(x.astype(jnp.uint32), jnp.int32))
        else:
            is_.append(x.astype(jnp.int32))
    F = jnp.concatenate(fs, axis=0) if fs else jnp.zeros((0, n), dtype)
    I = jnp.concatenate(is_, axis=0) if is_ else jnp.zeros((0, n), jnp.int32)  # noqa: E741
    return F, I


def _unpack_batched(F, I, layout, treedef, batch):  # noqa: E741
    """(F, I) buffers -> the batched pytree, each leaf in its own shape and dtype (an unbatched leaf from lane 0)."""
    out = []
    for leaf in layout:
        buf = F if leaf.group == "f" else I
        x = buf[leaf.offset : leaf.offset + leaf.size].reshape(leaf.lead + batch)
        if leaf.kind == "bool":
            x = x != 0
        elif leaf.kind in ("uint32", "key"):
            x = jax.lax.bitcast_convert_type(x, jnp.uint32)
        else:
            x = x.astype(leaf.dtype)
        if not leaf.batched:
            x = x.reshape(leaf.lead + (-1,))[..., 0]
        elif leaf.kind == "key":
            x = jnp.moveaxis(x, len(leaf.lead) - 1, -1)
        if leaf.kind == "key":
            x = jax.random.wrap_key_data(x)
        elif not leaf.batched:
            x = x.reshape(leaf.shape)
        out.append(x)
    return jax.tree_util.tree_unflatten(treedef, out)


class Kernel:
    """The generated kernel of one (setup, scenario shapes): its FFI target and how to pack for it."""

    def __init__(self, target, sc_layout, sc_tree, st_layout, st_tree, sizes, dtype, source, timings):
        self.target, self.sc_layout, self.sc_tree = target, sc_layout, sc_tree
        self.st_layout, self.st_tree, self.sizes, self.dtype = st_layout, st_tree, sizes, dtype
        self.source, self.timings = source, timings

    def pack(self, sc, state, batch: tuple):
        """(PF, PI, SF, SI): the scenario's and the state's packed buffers."""
        pf, pi, sf, si = self.sizes
        return (
            *_pack_batched(sc, self.sc_layout, pf, pi, batch, self.dtype),
            *_pack_batched(state, self.st_layout, sf, si, batch, self.dtype),
        )

    def unpack(self, SF, SI, batch: tuple):  # noqa: N803
        return _unpack_batched(SF, SI, self.st_layout, self.st_tree, batch)

    def raw(self, PF, PI, SF, SI, k: int):  # noqa: N803
        """(SF, SI) after k steps from the packed buffers (one call)."""
        sd = lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype)  # noqa: E731
        call = jax.ffi.ffi_call(self.target, (sd(SF), sd(SI)), vmap_method="broadcast_all")
        return call(PF, PI, SF, SI, k=np.int64(k))

    def __call__(self, sc, state, k: int, batch: tuple):
        return self.unpack(*self.raw(*self.pack(sc, state, batch), k), batch)


class Adjoint:
    """The generated reverse mode of a :class:`Kernel`: ``raw(PF, PI, SF, SI, CT, ACC, k) -> (ACC', CT')``, the
    cotangents after k steps back from the state (SF, SI) k steps before the cotangent CT of the float state: the
    kernel steps forward k steps recording each step's state, then applies the VJP of the step (JAX's transpose,
    traced and emitted like the step) from the last to the first, adding each step's cotangent of the scenario's
    floats to ACC (the order of the XLA loop's transpose) and carrying the state's."""

    def __init__(self, target, sizes):
        self.target, self.sizes = target, sizes

    def raw(self, PF, PI, SF, SI, CT, ACC, k: int):  # noqa: N803
        sd = lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype)  # noqa: E731
        call = jax.ffi.ffi_call(self.target, (sd(PF), sd(SF)), vmap_method="broadcast_all")
        return call(PF, PI, SF, SI, CT, ACC, k=np.int64(k))


def _arr(name: str, n: int, dtype: str, varying: bool):
    """The generator's value of a C array ``name`` of n lane vectors (an input of the emitted jaxpr)."""
    return codegen.Val((n,), dtype, elems=[f"{name}[{k}]" for k in range(n)], varying=varying)


def _emit(fn_jaxpr, ins, outs_to, tag: str = ""):
    """The Emitter of ``fn_jaxpr`` applied to ``ins``; its body ends by storing output j into the C array
    ``outs_to[j]``."""
    em = codegen.Emitter(tag)
    em.reciprocals = True
    outs = codegen.emit_closed(em, fn_jaxpr, ins)
    for o, dst in zip(outs, outs_to, strict=True):
        for k in range(o.size):
            em.body.append(f"{dst}[{k}] = {em.el(o, k)};")
    return em


def _step_ins(sizes, dtype, sf_name="sf_v", si_name="si_v"):
    pf, pi, sf, si = sizes
    f = np.dtype(dtype).name
    return [_arr("pf_v", pf, f, False), _arr("pi_v", pi, "int32", False), _arr(sf_name, sf, f, True),
            _arr(si_name, si, "int32", True)]  # fmt: skip


def _ffi_source(name: str, tile: str, signature: str, w: int, ins, outs) -> list[str]:
    """The XLA FFI handler of a tile function: ``ins`` and ``outs`` are (name, C type, FFI type, rows) of its
    buffers, each (..., rows, N), batch-last; the state ``sf`` gives N and the leading (vmapped) axes; the tile runs
    on W lanes at a time and takes the buffers, then (N, b, lanes, K)."""
    params = [f"ffi::Buffer<ffi::{ft}> {n}" for n, _, ft, _ in ins]
    params += [f"ffi::ResultBuffer<ffi::{ft}> {n}" for n, _, ft, _ in outs]
    ptrs = [f"    const {ct}* {n}_p = {n}.typed_data() + r * {rows} * N;" for n, ct, _, rows in ins]
    ptrs += [f"    {ct}* {n}_p = {n}->typed_data() + r * {rows} * N;" for n, ct, _, rows in outs]
    args = ", ".join(f"{n}_p" for n, *_ in (*ins, *outs))
    bind = "".join(f".Arg<ffi::Buffer<ffi::{ft}>>()" for _, _, ft, _ in ins)
    bind += "".join(f".Ret<ffi::Buffer<ffi::{ft}>>()" for _, _, ft, _ in outs)
    return [
        f"// generated by afsmc_jax/native/generated.py: the XLA FFI handler of {name}",
        "#include <cstdint>",
        '#include "xla/ffi/api/ffi.h"',
        "namespace ffi = xla::ffi;",
        f'extern "C" {signature};',
        "namespace {",
        f"constexpr int64_t AFSMC_W = {w};",
        f"ffi::Error run({', '.join(params)}, int64_t K) {{",
        "  auto d = sf.dimensions();",
        '  if (d.size() < 2) return ffi::Error::InvalidArgument("the state must be (..., n, N)");',
        "  int64_t N = d[d.size() - 1], reps = 1;",
        "  for (size_t j = 0; j + 2 < d.size(); ++j) reps *= d[j];",
        "  for (int64_t r = 0; r < reps; ++r) {",
        *ptrs,
        f"    for (int64_t b = 0; b < N; b += AFSMC_W) {tile}({args}, N, b, "
        "(int)(N - b < AFSMC_W ? N - b : AFSMC_W), K);",
        "  }",
        "  return ffi::Error::Success();",
        "}",
        "}  // namespace",
        f'XLA_FFI_DEFINE_HANDLER_SYMBOL({name}, run, ffi::Ffi::Bind(){bind}.Attr<int64_t>("k"));',
    ]


# a step of more lines than this is split into pieces, one source each, compiled at once (one core each): the C++
# compiler's time grows with the function it optimises, and a second core compiles the second half
PIECE_LINES = int(os.environ.get("AFSMC_GEN_PIECE_LINES", 2000))
_NAME = re.compile(r"\b[var][fb]?\d+(?:_\d+)?\b")  # the emitter's value names (codegen.Emitter.name)
_DECL = re.compile(r"^(v_\w+) ([var][fb]?\d+(?:_\d+)?)(?:\[(\d+)\])?(?: = |;)")


def n_pieces(lines: int) -> int:
    """The number of pieces of a step of ``lines`` lines: one per PIECE_LINES, at most one per core, at least 1
    (``AFSMC_GEN_PIECES`` sets it)."""
    if os.environ.get("AFSMC_GEN_PIECES"):
        return max(1, int(os.environ["AFSMC_GEN_PIECES"]))
    return max(1, min(os.cpu_count() or 1, round(lines / PIECE_LINES)))


def _decls(lines) -> dict:
    """{name: (C type, array length or None, line index)} of the values ``lines`` declare."""
    out = {}
    for i, ln in enumerate(lines):
        m = _DECL.match(ln)
        if m:
            out[m.group(2)] = (m.group(1), m.group(3), i)
    return out


def _cuts(body, n: int, first: int) -> list[int]:
    """n - 1 line indices that cut ``body`` into n pieces of about equal length (the first also holds ``first``
    lines before the loop), each where the fewest values live across it (within +-10 % of the even cut), never
    inside a rule's group of lines (a declared value and the lane loop that fills it)."""
    if n <= 1:
        return []
    decl = _decls(body)
    last = {}
    for i, ln in enumerate(body):
        for nm in _NAME.findall(ln):
            if nm in decl:
                last[nm] = i
    live = np.zeros(len(body) + 1, dtype=np.int64)  # live[c]: values declared before c and used at or after c
    for nm, (_, _, d) in decl.items():
        if last.get(nm, d) > d:
            live[d + 1] += 1
            live[last[nm] + 1] -= 1
    live = np.cumsum(live)
    # a cut goes before an initialised declaration: never between a declaration and the lane loop that fills it
    ok = [c for c in range(1, len(body)) if _DECL.match(body[c]) and " = " in body[c]]
    if not ok:
        return []
    total = len(body) + first
    cuts = []
    for j in range(1, n):
        target = j * total / n - first
        lo, hi = target - 0.1 * total / n, target + 0.1 * total / n
        cand = [c for c in ok if lo <= c <= hi and (not cuts or c > cuts[-1])] or [
            min(ok, key=lambda c: abs(c - target))
        ]
        cuts.append(int(min(cand, key=lambda c: (live[c], abs(c - target)))))
    return sorted(set(cuts))


def _pieces(pre, body, name: str, V: str, n: int, params: str | None = None, args: str | None = None):
    """The step's ``body`` cut into n pieces: (piece 0's lines, inline in the tile function after ``pre``; the
    lines that fill the structs P (values before the loop that later pieces read) and L (values a piece declares
    that a later piece reads); the struct definitions; the calls of pieces 1..n-1 in the loop; their functions'
    sources). A later piece reads such a value as P->x or L->x; piece j stores its own into L at its end. The
    operations are the same, in the same order: only where a value lives changes. ``params`` and ``args``: the
    buffers a piece takes and the names it is called with (default: the step's, pf_v .. ni_v)."""
    cuts = _cuts(body, n, len(pre))
    if not cuts:
        return body, [], [], [], []
    parts = [body[a:b] for a, b in zip([0, *cuts], [*cuts, len(body)], strict=True)]
    pre_decl = _decls(pre)
    owner = {}  # name -> the piece that declares it
    decl = {}
    for j, part in enumerate(parts):
        for nm, d in _decls(part).items():
            owner[nm], decl[nm] = j, d
    used_later: dict[str, set] = {}
    for j, part in enumerate(parts):
        for ln in part:
            for nm in _NAME.findall(ln):
                if (nm in owner and owner[nm] < j) or (nm in pre_decl and j > 0):
                    used_later.setdefault(nm, set()).add(j)
    p_names = sorted((nm for nm in used_later if nm in pre_decl), key=lambda x: pre_decl[x][2])
    l_names = sorted((nm for nm in used_later if nm in owner), key=lambda x: (owner[x], decl[x][2]))

    def member(nm, d):
        return f"  {d[0]} {nm}{'' if d[1] is None else f'[{d[1]}]'};"

    def store(nm, d, dst):
        if d[1] is None:
            return f"{dst}{nm} = {nm};"
        return f"for (int q = 0; q < {d[1]}; ++q) {dst}{nm}[q] = {nm}[q];"

    structs = [f"struct {name}_P {{", *(member(nm, pre_decl[nm]) for nm in p_names), "  char pad_;", "};",
               f"struct {name}_L {{", *(member(nm, decl[nm]) for nm in l_names), "  char pad_;", "};"]  # fmt: skip
    fill_p = [store(nm, pre_decl[nm], "P.") for nm in p_names]
    if params is None:
        params = (f"const {V}* pf_v, const v_i32* pi_v, const {V}* sf_v, const v_i32* si_v, {V}* nf_v, "
                  "v_i32* ni_v")  # fmt: skip
        args = "pf_v, pi_v, sf_v, si_v, nf_v, ni_v"
    sig = f"void {name}_piece{{j}}({params}, const {name}_P* P, {name}_L* L)"
    ref = {nm: f"P->{nm}" for nm in p_names}
    piece0 = list(parts[0]) + [store(nm, decl[nm], "L.") for nm in l_names if owner[nm] == 0]
    calls, sources = [], []
    for j in range(1, len(parts)):
        refs = {**ref, **{nm: f"L->{nm}" for nm in l_names if owner[nm] < j}}
        sub = lambda m, refs=refs: refs.get(m.group(0), m.group(0))  # noqa: E731
        lines = [_NAME.sub(sub, ln) for ln in parts[j]]
        lines += [store(nm, decl[nm], "L->") for nm in l_names if owner[nm] == j]
        calls.append(f"{name}_piece{j}({args}, &P, &L);")
        sources.append((sig.format(j=j), lines))
    return piece0, fill_p, structs, calls, sources


def _piece_texts(pieces, head, of: str) -> list[str]:
    """The sources of pieces 2..n (:func:`_pieces`' functions) of ``of``, each after ``head``."""
    return [
        "\n".join([f"// generated by afsmc_jax/native/codegen.py: piece {k + 2} of {of}", *head,
                   f'extern "C" {sig} {{', *("  " + ln for ln in body), "}"]) + "\n"
        for k, (sig, body) in enumerate(pieces)
    ]  # fmt: skip


def _source(fn_jaxpr, sizes, dtype, name: str, n: int | None = None) -> tuple[str, ...]:
    """(the tile function with the step's first piece, the FFI handler, the sources of pieces 2..n); n None: by the
    step's length (:func:`n_pieces`)."""
    pf, pi, sf, si = sizes
    T = codegen.C_SCALAR[np.dtype(dtype).name]
    F = "F64" if T == "double" else "F32"  # the FFI's name of the float type
    V = codegen.C_VEC[np.dtype(dtype).name]
    em = _emit(fn_jaxpr, _step_ins(sizes, dtype), ("nf_v", "ni_v"))
    n = n_pieces(len(em.body) + len(em.pre)) if n is None else n
    piece0, fill_p, structs, calls, pieces = _pieces(em.pre, list(em.body), name, V, n)
    w = LANES[np.dtype(dtype)]
    rt_hash = hashlib.sha256(_read(RUNTIME).encode()).hexdigest()[:16]
    head = [f"#define AFSMC_W {w}", f"#define AFSMC_MASK_BYTES {np.dtype(dtype).itemsize}", '#include "generated_rt.h"',
            "namespace {", *em.statics, "}  // namespace", *structs]  # fmt: skip
    tile = f"{name}_tile"
    signature = (f"void {tile}(const {T}* pf, const int32_t* pi, const {T}* sf, const int32_t* si, {T}* of, "
                 "int32_t* oi, int64_t N, int64_t b, int nl, int64_t K)")  # fmt: skip
    lines = [
        f"// generated by afsmc_jax/native/codegen.py from the jaxpr of one step of one sample; runtime {rt_hash}",
        *head,
        *(f'extern "C" {sig};' for sig, _ in pieces),
        f'extern "C" {signature} {{',
        f"  {V} pf_v[{max(pf, 1)}]; v_i32 pi_v[{max(pi, 1)}]; {V} sf_v[{max(sf, 1)}]; v_i32 si_v[{max(si, 1)}];",
        "  for (int l = 0; l < AFSMC_W; ++l) {",
        "    int64_t c = b + (l < nl ? l : nl - 1);",
        f"    for (int q = 0; q < {pf}; ++q) pf_v[q][l] = pf[q * N + c];",
        f"    for (int q = 0; q < {pi}; ++q) pi_v[q][l] = pi[q * N + c];",
        f"    for (int q = 0; q < {sf}; ++q) sf_v[q][l] = sf[q * N + c];",
        f"    for (int q = 0; q < {si}; ++q) si_v[q][l] = si[q * N + c];",
        "  }",
        *("  " + ln for ln in em.pre),
        *([f"  {name}_P P; {name}_L L;", *("  " + ln for ln in fill_p)] if pieces else []),
        "  for (int64_t it = 0; it < K; ++it) {",
        f"    {V} nf_v[{max(sf, 1)}]; v_i32 ni_v[{max(si, 1)}];",
        *("    " + ln for ln in piece0),
        *("    " + ln for ln in calls),
        f"    for (int q = 0; q < {sf}; ++q) sf_v[q] = nf_v[q];",
        f"    for (int q = 0; q < {si}; ++q) si_v[q] = ni_v[q];",
        "  }",
        "  for (int l = 0; l < nl; ++l) {",
        f"    for (int q = 0; q < {sf}; ++q) of[q * N + b + l] = sf_v[q][l];",
        f"    for (int q = 0; q < {si}; ++q) oi[q * N + b + l] = si_v[q][l];",
        "  }",
        "}",
        'extern "C" const char* afsmc_generated_math() { return sizeof(' + T + ") == 8 ? AFSMC_VMATH_F64 : "
        "AFSMC_VMATH_F32; }",
    ]
    piece_texts = _piece_texts(pieces, head, f"the step of {name}")
    # the FFI's handler in a source of its own: its header alone takes ~2.5 s to compile, in parallel with the step
    ffi_lines = _ffi_source(
        name, tile, signature, w, [("pf", T, F, pf), ("pi", "int32_t", "S32", pi), ("sf", T, F, sf),
        ("si", "int32_t", "S32", si)], [("of", T, F, sf), ("oi", "int32_t", "S32", si)]
    )  # fmt: skip
    return ("\n".join(lines) + "\n", "\n".join(ffi_lines) + "\n", *piece_texts)


def _per_sample(setup, sc, state, step_fn):
    """(jaxpr of one step of one sample on the packed buffers, layouts, sizes)."""
    dtype = sc.z0.dtype
    batch = tuple(sc.z0.shape[1:])
    sc_l, sc_t, pf, pi = _layout(sc, batch, dtype)
    st_l, st_t, sf, si = _layout(state, batch, dtype)

    def g(PF, PI, SF, SI):  # noqa: N803
        sc1 = jax.tree_util.tree_unflatten(sc_t, [_unpack_one(PF, PI, lf) for lf in sc_l])
        st1 = jax.tree_util.tree_unflatten(st_t, [_unpack_one(SF, SI, lf) for lf in st_l])
        st2 = step_fn(sc1, st1)
        leaves = jax.tree_util.tree_leaves(st2)
        fs = [_pack_one(x, lf, dtype) for x, lf in zip(leaves, st_l, strict=True) if lf.group == "f"]
        is_ = [_pack_one(x, lf, dtype) for x, lf in zip(leaves, st_l, strict=True) if lf.group == "i"]
        return (jnp.concatenate(fs) if fs else jnp.zeros((0,), dtype)), (
            jnp.concatenate(is_) if is_ else jnp.zeros((0,), jnp.int32)
        )

    sds = lambda n, d: jax.ShapeDtypeStruct((n,), d)  # noqa: E731
    closed = jax.make_jaxpr(g)(sds(pf, dtype), sds(pi, jnp.int32), sds(sf, dtype), sds(si, jnp.int32))
    return closed, (sc_l, sc_t, st_l, st_t), (pf, pi, sf, si)


_KERNELS: dict = {}


# what a generated source depends on besides the jaxpr: the generator, this module and the run-time header
def _read(path: str) -> str:
    with open(path) as fh:
        return fh.read()


_GENERATOR = "".join(_read(p) for p in (codegen.__file__, __file__, RUNTIME))


def kernel(setup, sc, state, step_fn) -> Kernel | str:
    """The generated kernel of (setup, the shapes of sc and state), built once per process (and once per machine:
    the library is cached); or the reason it cannot be built, naming what it lacks."""
    dtype = np.dtype(sc.z0.dtype)
    if dtype not in LANES:
        return f"dtype {dtype.name} (it has float32 and float64)"
    if jax.default_backend() != "cpu":
        return f"the backend is {jax.default_backend()} (the kernel is for CPUs)"
    shapes = jax.tree_util.tree_map(lambda x: (tuple(np.shape(x)), str(x.dtype)), (sc, state))
    key = (setup, repr(shapes))
    if key in _KERNELS:
        return _KERNELS[key]
    t0 = time.perf_counter()
    try:
        closed, (sc_l, sc_t, st_l, st_t), sizes = _per_sample(setup, sc, state, step_fn)
        text = str(closed) + "".join(np.asarray(c).tobytes().hex() if not codegen._key_dtype(getattr(c, "dtype",
            np.float64)) else np.asarray(jax.random.key_data(c)).tobytes().hex() for c in closed.consts)  # fmt: skip
        pieces = f"{os.environ.get('AFSMC_GEN_PIECES', '')}/{PIECE_LINES}"  # a piece count set by hand: its own
        tag = hashlib.sha256((text + _GENERATOR + str(LANES[dtype]) + str(dtype) + pieces).encode()).hexdigest()[:20]
        name = f"afsmc_gen_{tag}"
        path = _source_path(name)
        t1 = time.perf_counter()
        paths = _kept_sources(path)
        if paths is None:
            texts = _source(closed, sizes, dtype, name)
            paths = _source_paths(path, len(texts) - 1)
            _write(texts, paths, replace=True)  # a set of one generation (a piece count of its own)
            _write(
                [f"{len(texts) - 1}\n"], [path[: -len(".cpp")] + ".pieces"], replace=True
            )  # last: the sources are in
        t2 = time.perf_counter()
    except codegen.Unsupported as e:
        _KERNELS[key] = f"the generator has no rule for {e}"
        return _KERNELS[key]
    lib, why = build.library(name, path, ffi=True, opt=os.environ.get("AFSMC_GEN_OPT", OPT), extra=paths[1:])
    if lib is None:
        _KERNELS[key] = why
        return why
    jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(getattr(lib, name)), platform="cpu")
    lib.afsmc_generated_math.restype = ctypes.c_char_p
    timings = dict(trace_s=t1 - t0, emit_s=t2 - t1, compile_s=build.build_seconds(name))
    k = Kernel(name, sc_l, sc_t, st_l, st_t, sizes, dtype, path, timings)
    k.math = lib.afsmc_generated_math().decode()
    k.jaxpr = closed
    _KERNELS[key] = k
    return k


def _source_paths(path: str, n: int) -> tuple[str, ...]:
    """The sources of a kernel of n pieces: the tile function (``path``), the FFI handler, pieces 2..n."""
    stem = path[: -len(".cpp")]
    return (path, stem + "_ffi.cpp", *(f"{stem}_piece{k}.cpp" for k in range(2, n + 1)))


def _adjoint_paths(path: str, n: int) -> tuple[str, ...]:
    """The sources of a reverse mode whose VJP is in n pieces: the driver (``path``), the VJP, the FFI handler, the
    VJP's pieces 2..n."""
    stem = path[: -len(".cpp")]
    return (path, stem + "_vjp.cpp", stem + "_ffi.cpp", *(f"{stem}_vjp{k}.cpp" for k in range(2, n + 1)))


def _kept_sources(path: str, paths_of=None) -> tuple[str, ...] | None:
    """The sources an earlier process generated for this kernel (its ``.pieces`` file names how many; ``paths_of``
    gives their paths, default :func:`_source_paths`), or None."""
    try:
        with open(path[: -len(".cpp")] + ".pieces") as fh:
            paths = (paths_of or _source_paths)(path, int(fh.read()))
    except (OSError, ValueError):
        return None
    return paths if all(os.path.exists(q) for q in paths) else None


def _write(texts, paths, replace: bool = False) -> None:
    for text, dst in zip(texts, paths, strict=True):
        if os.path.exists(dst) and not replace:
            continue
        tmp = dst + f".{os.getpid()}.tmp"
        with open(tmp, "w") as fh:
            fh.write(text)
        os.replace(tmp, dst)


def _vjp_jaxpr(closed, sizes, dtype):
    """The jaxpr of (PF, PI, SF, SI, CT) -> (CT_PF, CT_SF): JAX's VJP of one step of one sample (its float state
    out) at (PF, SF), the integer buffers held; no derivative is written here."""
    pf, pi, sf, si = sizes
    step = jcore.jaxpr_as_fun(closed)

    def vjp(PF, PI, SF, SI, CT):  # noqa: N803
        _, back = jax.vjp(lambda a, b: step(a, PI, b, SI)[0], PF, SF)
        return back(CT)

    sds = lambda n, d: jax.ShapeDtypeStruct((n,), d)  # noqa: E731
    return jax.make_jaxpr(vjp)(sds(pf, dtype), sds(pi, jnp.int32), sds(sf, dtype), sds(si, jnp.int32), sds(sf, dtype))


def _source_adjoint(closed, vclosed, sizes, dtype, name: str) -> tuple[str, ...]:
    """(the driver: K steps forward recording each state, then K steps back; the VJP of one step, with its first
    piece; the FFI handler; the VJP's pieces 2..n)."""
    pf, pi, sf, si = sizes
    T = codegen.C_SCALAR[np.dtype(dtype).name]
    F = "F64" if T == "double" else "F32"
    V = codegen.C_VEC[np.dtype(dtype).name]
    fname = np.dtype(dtype).name
    w = LANES[np.dtype(dtype)]
    rt_hash = hashlib.sha256(_read(RUNTIME).encode()).hexdigest()[:16]
    head = [f"#define AFSMC_W {w}", f"#define AFSMC_MASK_BYTES {np.dtype(dtype).itemsize}", '#include "generated_rt.h"']
    fwd = _emit(closed, _step_ins(sizes, dtype), ("nf_v", "ni_v"), tag="f")
    back = _emit(vclosed, [*_step_ins(sizes, dtype, "xf", "xi"), _arr("ct_v", sf, fname, True)], ("gp", "gs"), "b")
    bstep = f"{name}_bstep"
    bparams = f"const {V}* pf_v, const v_i32* pi_v, const {V}* xf, const v_i32* xi, const {V}* ct_v, {V}* gp, {V}* gs"
    bsig = f"void {bstep}({bparams})"
    # the VJP of a step is ~13k lines: cut into pieces as the step is, compiled at once
    n = n_pieces(len(back.pre) + len(back.body))
    piece0, fill_p, structs, calls, pieces = _pieces(
        back.pre, list(back.body), bstep, V, n, bparams, "pf_v, pi_v, xf, xi, ct_v, gp, gs"
    )
    bhead = [*head, "namespace {", *back.statics, "}  // namespace", *structs]
    tile = f"{name}_tile"
    signature = (f"void {tile}(const {T}* pf, const int32_t* pi, const {T}* sf, const int32_t* si, const {T}* ct, "
                 f"const {T}* acc, {T}* opf, {T}* osf, int64_t N, int64_t b, int nl, int64_t K)")  # fmt: skip
    driver = [
        f"// generated by afsmc_jax/native/generated.py: the reverse mode of K steps of one sample; runtime {rt_hash}",
        *head,
        "#include <vector>",
        "namespace {",
        *fwd.statics,
        "}  // namespace",
        f'extern "C" {bsig};',
        f'extern "C" {signature} {{',
        f"  {V} pf_v[{max(pf, 1)}]; v_i32 pi_v[{max(pi, 1)}]; {V} sf_v[{max(sf, 1)}]; v_i32 si_v[{max(si, 1)}];",
        f"  {V} ct_v[{max(sf, 1)}]; {V} acc_v[{max(pf, 1)}];",
        "  for (int l = 0; l < AFSMC_W; ++l) {",
        "    int64_t c = b + (l < nl ? l : nl - 1);",
        f"    for (int q = 0; q < {pf}; ++q) {{ pf_v[q][l] = pf[q * N + c]; acc_v[q][l] = acc[q * N + c]; }}",
        f"    for (int q = 0; q < {pi}; ++q) pi_v[q][l] = pi[q * N + c];",
        f"    for (int q = 0; q < {sf}; ++q) {{ sf_v[q][l] = sf[q * N + c]; ct_v[q][l] = ct[q * N + c]; }}",
        f"    for (int q = 0; q < {si}; ++q) si_v[q][l] = si[q * N + c];",
        "  }",
        f"  std::vector<{V}> hf((size_t)K * {max(sf, 1)}); std::vector<v_i32> hi((size_t)K * {max(si, 1)});",
        "  {",
        *("    " + ln for ln in fwd.pre),
        "    for (int64_t it = 0; it < K; ++it) {",
        f"      for (int q = 0; q < {sf}; ++q) hf[it * {sf} + q] = sf_v[q];",
        f"      for (int q = 0; q < {si}; ++q) hi[it * {si} + q] = si_v[q];",
        f"      {V} nf_v[{max(sf, 1)}]; v_i32 ni_v[{max(si, 1)}];",
        *("      " + ln for ln in fwd.body),
        f"      for (int q = 0; q < {sf}; ++q) sf_v[q] = nf_v[q];",
        f"      for (int q = 0; q < {si}; ++q) si_v[q] = ni_v[q];",
        "    }",
        "  }",
        "  for (int64_t it = K - 1; it >= 0; --it) {",
        f"    {V} gp[{max(pf, 1)}]; {V} gs[{max(sf, 1)}];",
        f"    {bstep}(pf_v, pi_v, hf.data() + it * {sf}, hi.data() + it * {si}, ct_v, gp, gs);",
        f"    for (int q = 0; q < {pf}; ++q) acc_v[q] += gp[q];",
        f"    for (int q = 0; q < {sf}; ++q) ct_v[q] = gs[q];",
        "  }",
        "  for (int l = 0; l < nl; ++l) {",
        f"    for (int q = 0; q < {pf}; ++q) opf[q * N + b + l] = acc_v[q][l];",
        f"    for (int q = 0; q < {sf}; ++q) osf[q * N + b + l] = ct_v[q][l];",
        "  }",
        "}",
    ]
    vjp_lines = [
        f"// generated by afsmc_jax/native/codegen.py from JAX's VJP of one step of one sample; runtime {rt_hash}",
        *bhead,
        *(f'extern "C" {sig};' for sig, _ in pieces),
        f'extern "C" {bsig} {{',
        *("  " + ln for ln in back.pre),
        *([f"  {bstep}_P P; {bstep}_L L;", *("  " + ln for ln in fill_p)] if pieces else []),
        *("  " + ln for ln in piece0),
        *("  " + ln for ln in calls),
        "}",
    ]
    piece_texts = _piece_texts(pieces, bhead, f"the VJP of {name}")
    ffi_lines = _ffi_source(
        name, tile, signature, w, [("pf", T, F, pf), ("pi", "int32_t", "S32", pi), ("sf", T, F, sf),
        ("si", "int32_t", "S32", si), ("ct", T, F, sf), ("acc", T, F, pf)], [("opf", T, F, pf), ("osf", T, F, sf)]
    )  # fmt: skip
    return (*("\n".join(x) + "\n" for x in (driver, vjp_lines, ffi_lines)), *piece_texts)


_ADJOINTS: dict = {}


def adjoint(k: Kernel) -> Adjoint | str:
    """The generated reverse mode of kernel ``k`` (built once per process, cached like the kernel); or the reason
    it cannot be built."""
    if k.target in _ADJOINTS:
        return _ADJOINTS[k.target]
    t0 = time.perf_counter()
    try:
        vclosed = _vjp_jaxpr(k.jaxpr, k.sizes, k.dtype)
        name = k.target.replace("afsmc_gen_", "afsmc_genvjp_")
        path = _source_path(name)
        paths = _kept_sources(path, _adjoint_paths)
        if paths is None:
            texts = _source_adjoint(k.jaxpr, vclosed, k.sizes, k.dtype, name)
            paths = _adjoint_paths(path, len(texts) - 2)
            _write(texts, paths, replace=True)
            _write([f"{len(texts) - 2}\n"], [path[: -len(".cpp")] + ".pieces"], replace=True)  # last
    except codegen.Unsupported as e:
        _ADJOINTS[k.target] = f"the generator has no rule for {e} (in the step's VJP)"
        return _ADJOINTS[k.target]
    t1 = time.perf_counter()
    lib, why = build.library(name, path, ffi=True, opt=os.environ.get("AFSMC_GEN_OPT", ADJOINT_OPT), extra=paths[1:])
    if lib is None:
        _ADJOINTS[k.target] = why
        return why
    jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(getattr(lib, name)), platform="cpu")
    a = Adjoint(name, k.sizes)
    a.timings = dict(trace_emit_s=t1 - t0, compile_s=build.build_seconds(name))
    _ADJOINTS[k.target] = a
    return a


def _source_path(name: str) -> str:
    base = cache_dir()
    d = os.path.join(base, "native") if base is not None else tempfile.gettempdir()
    os.makedirs(d, exist_ok=True)
    return os.path.join(d, f"{name}.cpp")


def supports_setup(setup) -> str | None:
    if setup.checkpoint > 0 and not setup.reverse:
        return (
            "a checkpointed run that is not reverse-mode (the generated kernel checkpoints its own reverse mode: "
            "set SimSetup.reverse)"
        )
    return None


def unsupported(setup, sc) -> str | None:
    """Why the generated kernel cannot run (setup, sc): a setting, or a primitive it has no rule for; None if it can
    (this generates and compiles the kernel, once)."""
    why = supports_setup(setup)
    if why is not None:
        return why
    from afsmc_jax.core import simulate  # deferred: core imports the backends, a backend imports core's loop

    xs = dataclasses.replace(setup, kernel="xla")
    state = jax.eval_shape(lambda: simulate.init(xs, sc))
    k = kernel(xs, sc, state, lambda s, st: simulate.step(xs, s, st))
    if isinstance(k, str):
        return k
    if setup.reverse:
        a = adjoint(k)
        return a if isinstance(a, str) else None
    return None


def available() -> bool:
    return build.compiler() is not None


def description() -> str:
    if not available():
        return "not available: no C++ compiler ($CXX or g++) on PATH"
    w64, w32 = LANES[np.dtype(np.float64)], LANES[np.dtype(np.float32)]
    return f"generated from the traced step: {w64} float64 / {w32} float32 lanes"


def block_of(setup, n: int) -> int:
    """The steps between the stored states of a reverse-mode run of n steps: ``setup.checkpoint`` where it is a
    block shorter than the run, else round(sqrt(n)) (memory O(sqrt(n)) states, one more forward pass)."""
    if 0 < setup.checkpoint < n:
        return setup.checkpoint
    return max(1, round(float(np.sqrt(n))))


def _reverse(k: Kernel, adj: Adjoint, n: int, block: int):
    """(PF, PI, SF, SI) -> (SF, SI) after n steps, one kernel call; its VJP: the forward pass stores the state
    every ``block`` steps, the backward pass runs the generated adjoint over each block from the last."""
    nb, tail = divmod(n, block)

    @jax.custom_vjp
    def run(PF, PI, SF, SI):  # noqa: N803
        return k.raw(PF, PI, SF, SI, n)

    def fwd(PF, PI, SF, SI):  # noqa: N803
        end, starts = jax.lax.scan(lambda c, _: (k.raw(PF, PI, *c, block), c), (SF, SI), None, length=nb)
        last = end
        if tail:
            end = k.raw(PF, PI, *end, tail)
        return end, (PF, PI, starts, last)

    def bwd(res, cts):
        PF, PI, starts, last = res  # noqa: N806
        acc, ct = jnp.zeros_like(PF), cts[0]
        if tail:
            acc, ct = adj.raw(PF, PI, *last, ct, acc, tail)
        (acc, ct), _ = jax.lax.scan(
            lambda c, st: (adj.raw(PF, PI, *st, c[1], c[0], block), None), (acc, ct), starts, reverse=True
        )
        return acc, None, ct, None

    run.defvjp(fwd, bwd)
    return run


def make_steps(setup, sc, xla_steps):
    """f(state, n) -> state after n steps by the generated kernel (one call). Derivatives: ``xla_steps``'s jvp
    (forward mode, and reverse mode by JAX's transpose of it); with ``setup.reverse`` the generated adjoint
    (reverse mode only, :func:`_reverse`)."""
    xs = dataclasses.replace(setup, kernel="xla")
    from afsmc_jax.core import simulate  # deferred: as in unsupported

    batch = tuple(sc.z0.shape[1:])

    def steps(state, n):
        k = kernel(xs, sc, state, lambda s, st: simulate.step(xs, s, st))
        if isinstance(k, str):
            raise RuntimeError(f"the generated kernel cannot run: {k}")
        if setup.reverse:
            adj = adjoint(k)
            if isinstance(adj, str):
                raise RuntimeError(f"the generated adjoint cannot run: {adj}")
            return k.unpack(*_reverse(k, adj, n, block_of(setup, n))(*k.pack(sc, state, batch)), batch)

        @jax.custom_jvp
        def native(sc_, st):
            return k(sc_, st, n, batch)

        @native.defjvp
        def _jvp(primals, tangents):
            return jax.jvp(lambda a, b: xla_steps(a, b, n), primals, tangents)

        return native(sc, state)

    return steps


BACKEND = Backend(
    name="generated",
    supports_setup=supports_setup,
    supports=unsupported,
    available=available,
    description=description,
    make_step=None,
    targets=lambda: tuple(k.target for k in _KERNELS.values() if isinstance(k, Kernel)),
    make_steps=make_steps,
)
