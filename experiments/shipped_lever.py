"""The bench's "shipped" lever row, timed once in this process, for whichever afsmc_jax is first on the path.

``python experiments/shipped_lever.py B N_STEPS REPEATS`` prints one JSON line (median seconds over REPEATS calls
after a compiling call, sample-steps per second, and the package it timed). It imports the loop from the current
layout or, failing that, from the flat layout of earlier versions, so that ``experiments/shipped_before_after.py``
can time an earlier commit of the project against the current one in the same run.
"""

import hashlib
import json
import re
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import afsmc_jax

try:
    from afsmc_jax import SimSetup, run, to_batch_last
    from afsmc_jax.bench.workload import DT, workload
except ImportError:  # the flat layout before the one-core refactor
    from afsmc_jax.simulate import SimSetup
    from afsmc_jax.simulate import _run as run
    from afsmc_jax.simulate import _to_batch_last as to_batch_last

    from afsmc_jax.bench import DT, workload


def compiled_fingerprint(compiled) -> str:
    """sha256 of XLA's optimised program with names' numeric suffixes and source locations removed: two versions
    of the code whose fingerprints agree run the same machine program."""
    lines = [x for x in compiled.as_text().split("\n") if not re.match(r"^\s*\d+ [{\"]", x)]
    text = re.sub(r"\b([\w\-]+)\.\d+\b", r"\1", re.sub(r",?\s*stack_frame_id=\d+", "", "\n".join(lines)))
    text = re.sub(r"metadata=\{[^}]*\}", "", text)
    return hashlib.sha256(text.encode()).hexdigest()


def main(argv: list[str]) -> int:
    B, n, repeats = int(argv[0]), int(argv[1]), int(argv[2])
    setup = SimSetup(dt=DT, n_steps=n, save_every=0)
    last = to_batch_last(workload(B, jnp.float32))
    f = jax.jit(lambda a: run(setup, a))
    t0 = time.perf_counter()
    jax.block_until_ready(f(last))
    first = time.perf_counter() - t0
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(f(last))
        ts.append(time.perf_counter() - t0)
    med = float(np.median(ts))
    out = dict(
        median_s=med,
        compile_s=max(first - med, 0.0),
        sample_steps_per_s=B * n / med,
        devices=len(jax.devices()),
        package=afsmc_jax.__file__,
        compiled_sha256=compiled_fingerprint(f.lower(last).compile()),
    )
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
