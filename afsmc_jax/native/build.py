"""Compiling and loading the C++ of the closed loop (closed_loop.h) at first use.

``library(name, source, openmp=..., ffi=...)`` compiles ``source`` with ``$CXX`` (default ``g++``) as
``-O3 -march=native -ffp-contract=off -std=c++17`` (no fast-math: the arithmetic is IEEE, only exp / sin / cos
come from the vector math library) into a shared library and loads it with ctypes. The generated header
``afsmc_constants.h`` holds the index constants of :mod:`afsmc_jax.native.layout`, so the layouts have one definition.

The library is kept in ``<compilation cache>/native/`` (:func:`afsmc_jax.runtime.compile_cache.cache_dir`; emptied
by ``afsmc cache clear``), keyed by the sources, the flags, the compiler's version, jaxlib's version and this CPU's
model and flags (``-march=native`` code must not run on another CPU), else in a temporary directory. A library is
written under a temporary name and renamed, so concurrent processes never load a half-written file.

Without a compiler, or if the build fails, :func:`library` returns ``(None, reason)``: callers fall back or say why.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import time

from afsmc_jax.native import layout
from afsmc_jax.runtime.compile_cache import cache_dir

HERE = os.path.dirname(os.path.abspath(__file__))
FLAGS = ("-O3", "-march=native", "-ffp-contract=off", "-std=c++17", "-shared", "-fPIC")
LIBS = ("-lmvec", "-lm")


def constants_header() -> str:
    """The index constants of :mod:`afsmc_jax.native.layout` as C++ (N_P, S00A, G_*, T_*, M_*, A_*, N_*, STATUS_*)."""
    names = {k: v for k, v in vars(layout).items() if k.isupper() and not k.startswith("_") and isinstance(v, int)}
    return "#pragma once\n" + "".join(f"constexpr int {k} = {v};\n" for k, v in sorted(names.items()))


def has_libmvec() -> bool:
    """Whether glibc's vector math library is there to link (x86-64 Linux with glibc; not macOS, musl or ARM)."""
    return (
        platform.system() == "Linux" and platform.machine() in ("x86_64", "AMD64") and platform.libc_ver()[0] == "glibc"
    )


def compiler() -> str | None:
    return shutil.which(os.environ.get("CXX", "g++"))


def _cpu() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            lines = [ln for ln in fh if ln.startswith(("model name", "flags"))]
        return "".join(sorted(set(lines)))
    except OSError:
        return platform.processor()


def _compiler_version(cxx: str) -> str:
    try:
        return subprocess.run([cxx, "--version"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.TimeoutExpired):
        return ""


def _dir() -> str:
    base = cache_dir()
    if base is not None:
        d = os.path.join(base, "native")
        try:
            os.makedirs(d, exist_ok=True)
            return d
        except OSError:
            pass
    return tempfile.mkdtemp(prefix="afsmc_native_")


@functools.cache
def library(
    name: str, source: str, openmp: bool = False, ffi: bool = False, opt: str = "-O3", extra: tuple = ()
) -> tuple[ctypes.CDLL | None, str]:
    """(the loaded library, "") or (None, why not). ``source``: a path; it may include closed_loop.h. ``extra``:
    more source paths of the same library: every source is then compiled on its own, all at once (one process each,
    so that a second core compiles one while the first compiles another), and the objects linked."""
    cxx = compiler()
    if cxx is None:
        return None, "no C++ compiler ($CXX or g++) on PATH"
    flags = [g for f in FLAGS for g in (opt.split() if f == "-O3" else [f])] + (["-fopenmp"] if openmp else [])
    generic = os.environ.get("AFSMC_NATIVE_GENERIC", "") not in ("", "0")
    if generic:  # the portable path of the generated kernels' run-time: no vector math library (tested in CI)
        flags.append("-DAFSMC_GENERIC")
    libs = LIBS if (has_libmvec() and not generic) else tuple(x for x in LIBS if x != "-lmvec")
    includes = ["-I", HERE, "-I", os.path.dirname(os.path.abspath(source))]
    jaxlib_version = ""
    if ffi:
        import jax.ffi  # deferred: only a build against the FFI headers needs JAX
        import jaxlib  # deferred: as jax.ffi

        includes += ["-I", jax.ffi.include_dir()]
        jaxlib_version = jaxlib.__version__
    const = constants_header()
    texts = [const]
    for p in (source, *extra, os.path.join(HERE, "closed_loop.h"), os.path.join(HERE, "adjoint.h")):
        with open(p) as fh:
            texts.append(fh.read())
    key = "\0".join([*texts, " ".join(flags), _compiler_version(cxx), jaxlib_version, _cpu()])
    tag = hashlib.sha256(key.encode()).hexdigest()[:20]
    d = _dir()
    so = os.path.join(d, f"{name}-{tag}.so")
    if not os.path.exists(so):
        work = tempfile.mkdtemp(prefix="afsmc_build_")
        with open(os.path.join(work, "afsmc_constants.h"), "w") as fh:
            fh.write(const)
        tmp = os.path.join(work, os.path.basename(so))
        t0 = time.perf_counter()
        if extra:
            objs = [os.path.join(work, f"part{i}.o") for i in range(1 + len(extra))]
            steps = [[[cxx, *flags, *includes, "-I", work, "-c", src, "-o", o] for src, o in
                      zip((source, *extra), objs, strict=True)], [[cxx, *flags, *objs, "-o", tmp, *libs]]]  # fmt: skip
        else:
            steps = [[[cxx, *flags, *includes, "-I", work, source, "-o", tmp, *libs]]]
        for cmds in steps:  # the compilations at once, then the link
            why = _run_all(cmds, source)
            if why is not None:
                return None, why
        build_s = time.perf_counter() - t0
        try:
            os.replace(tmp, so)
        except OSError:
            so = tmp
        shutil.rmtree(work, ignore_errors=True) if so != tmp else None
        _BUILD_S[name] = build_s
    try:
        return ctypes.CDLL(so), ""
    except OSError as e:
        return None, f"loading {so} failed: {e}"


def _run_all(cmds: list, source: str) -> str | None:
    """Run the commands at once; None, or why the first that failed did."""
    try:
        procs = [subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for c in cmds]
    except OSError as e:
        return f"compiling {os.path.basename(source)} failed: {e}"
    why = None
    for p in procs:
        try:
            _, err = p.communicate(timeout=600)
        except subprocess.TimeoutExpired as e:
            p.kill()
            p.communicate()
            why = why or f"compiling {os.path.basename(source)} failed: {e}"
            continue
        if p.returncode != 0 and why is None:
            lines = [ln for ln in err.splitlines() if "error" in ln] or err.splitlines() or ["?"]
            why = f"compiling {os.path.basename(source)} failed: {lines[0]}"
    return why


_BUILD_S: dict[str, float] = {}


def build_seconds(name: str) -> float:
    """Seconds the compiler took for ``name`` in this process (0 when it came from the cache)."""
    return _BUILD_S.get(name, 0.0)
