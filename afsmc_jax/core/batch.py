"""Batches of runs: chunked, laid out batch-last, spread over devices (:func:`simulate_batch`).

Batching happens here, at the edge: the loop (:func:`afsmc_jax.core.simulate.run`) takes one sample, or a batch
on the trailing axes of every leaf, which is the layout XLA vectorises best on a CPU.
"""

from __future__ import annotations

import functools
from concurrent.futures import ThreadPoolExecutor

import jax
import jax.numpy as jnp

from afsmc_jax.core.realism import broadcast_batch
from afsmc_jax.core.simulate import Scenario, SimSetup, run
from afsmc_jax.core.solution import Solution


def to_batch_last(tree):
    """Every leaf's leading (batch) axis moved to the end: the layout the loop runs fastest in."""
    return jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, 0, -1), tree)


def to_batch_first(tree):
    """The inverse of :func:`to_batch_last`."""
    return jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, -1, 0), tree)


@functools.partial(jax.jit, static_argnums=0)
def simulate_batch_last(setup: SimSetup, sc_last: Scenario) -> Solution:
    """The loop on a batch laid out batch-last (every leaf's batch on its trailing axis, see
    :func:`to_batch_last`): the compiled unit of :func:`simulate_batch`. Returns the Solution batch-last too."""
    return run(setup, sc_last)


@functools.partial(jax.jit, static_argnums=(1, 2))
def _pad_batch(sc: Scenario, size: int, n_chunks: int) -> Scenario:
    """Every leaf padded on its leading axis to n_chunks * size by repeating its last sample."""

    def pad(x):
        n = n_chunks * size - x.shape[0]
        return x if n == 0 else jnp.concatenate([x, jnp.repeat(x[-1:], n, axis=0)])

    return jax.tree_util.tree_map(pad, sc)


@functools.partial(jax.jit, static_argnums=2)
def _take_chunk(sc: Scenario, lo, size: int) -> Scenario:
    """Samples lo .. lo + size - 1 of a padded batch, batch on the last axis (one compiled call per chunk)."""
    return to_batch_last(jax.tree_util.tree_map(lambda x: jax.lax.dynamic_slice_in_dim(x, lo, size, 0), sc))


@functools.partial(jax.jit, static_argnums=1)
def _gather_chunks(sols: list, B: int) -> Solution:
    """The chunk Solutions (batch last) joined, cut to B samples, batch first (one compiled call)."""
    sol = sols[0] if len(sols) == 1 else jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs, axis=-1), *sols)
    return to_batch_first(jax.tree_util.tree_map(lambda x: x[..., :B], sol))


def simulate_batch(setup: SimSetup, sc: Scenario, chunk_size: int | None = None, devices=None) -> Solution:
    """Simulate a batch: every leaf of ``sc`` has a leading batch axis of the same size B.

    Same results as ``vmap(simulate)`` (tested), laid out for speed: inside the compiled function the
    batch is the last axis of every array, so each model and controller entry is a contiguous vector
    over samples and XLA emits plain vector arithmetic instead of loops of 6x6 matrix products.

    ``chunk_size`` (default B) is the compiled unit: the batch runs as equal chunks (the last one padded by
    repeating its final sample) through one compiled function, so the working set stays in cache and memory
    does not grow with B beyond the outputs. ``devices`` (a list of jax devices, e.g. ``jax.devices()``;
    on CPU ``XLA_FLAGS=--xla_force_host_platform_device_count=N`` gives N host devices) spreads the chunks
    over them, round-robin: each device runs the *same* compiled chunk function on its own chunks, from its own
    host thread, so the devices work concurrently. Results are therefore
    bit-identical to a one-device run with the same ``chunk_size`` (tested), whatever the number of
    devices. (Splitting one chunk's batch axis with a ``NamedSharding`` instead lets the SPMD partitioner
    compile a different program, whose results differ from the one-device run in the last bits -- measured,
    see the benchmark -- so the chunk, not the device, is the unit of work.) Give at least one chunk per
    device, e.g. ``chunk_size = B // len(devices)``, to use them all. Across hosts, run one process per host
    on its own share of the samples (the sweep's ``--worker I/N``).
    Returns a Solution whose leaves have the batch on the leading axis (on the first device).
    """
    B = sc.z0.shape[0]
    if sc.realism is not None:  # a nominal Realism beside batched plant / gain leaves gets the batch axis here
        sc = sc._replace(realism=broadcast_batch(sc.realism, B))
    size = B if chunk_size is None else max(1, min(int(chunk_size), B))
    devs = list(devices) if devices is not None and len(devices) > 1 else [None]
    n_chunks = -(-B // size)
    # Padding, slicing and the layout change are compiled calls (one per chunk, not one per leaf): with ~30
    # leaves, per-leaf host dispatch cost several ms per chunk, which short runs of large batches felt.
    padded = _pad_batch(sc, size, n_chunks)

    def run_chunk(j, dev):
        part = _take_chunk(padded, j * size, size)
        if dev is not None:
            part = jax.device_put(part, dev)
        sol = simulate_batch_last(setup, part)
        if dev is not None:
            sol = jax.block_until_ready(sol)
        return sol

    if devs[0] is None:
        sols = [run_chunk(j, None) for j in range(n_chunks)]
    else:
        # One host thread per device, each running its own chunks in order (chunk k on device k mod D): the CPU
        # client executes a call on the dispatching thread, so only separate threads make the devices overlap.
        def run_device(k):
            return [run_chunk(j, devs[k]) for j in range(k, n_chunks, len(devs))]

        with ThreadPoolExecutor(max_workers=len(devs)) as pool:
            per_device = list(pool.map(run_device, range(len(devs))))
        sols = [per_device[j % len(devs)][j // len(devs)] for j in range(n_chunks)]
        sols = [jax.device_put(sol, devs[0]) for sol in sols]
    return _gather_chunks(sols, B)
