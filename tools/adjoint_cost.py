"""The fused step's call against its adjoint's call, per step, one device: ``python tools/adjoint_cost.py B BITS``.

B samples of the bench workload, 1000 steps of each call in a ``lax.scan`` (the state and the cotangent carried), the
second of two runs timed; BITS 64 or 32. Prints microseconds per step and sample-steps per second of each.
(docs/performance.md, "Gradients": where the time of a reverse-mode gradient goes.)
"""

import sys
import time

import jax
import jax.numpy as jnp

B = int(sys.argv[1]) if len(sys.argv) > 1 else 256
BITS = sys.argv[2] if len(sys.argv) > 2 else "64"
jax.config.update("jax_enable_x64", BITS == "64")

from afsmc_jax.bench.workload import DT, workload  # noqa: E402
from afsmc_jax.core import simulate  # noqa: E402
from afsmc_jax.core.batch import to_batch_last  # noqa: E402
from afsmc_jax.core.simulate import SimSetup  # noqa: E402
from afsmc_jax.native import fused  # noqa: E402

N = 1000


def main() -> int:
    if not fused.available():
        print(f"fused kernel: {fused.description()}")
        return 1
    dtype = jnp.float64 if BITS == "64" else jnp.float32
    sc = to_batch_last(workload(B, dtype))
    setup = SimSetup(dt=DT, n_steps=N, save_every=0)
    P, G = fused.coefficients(setup, sc)
    theta0, _ = simulate._start(simulate._loop_pieces(setup, sc), sc)
    x = (sc.z0, sc.zdot0, theta0)
    st = jnp.zeros((B,), jnp.int32)
    tf = jnp.full((B,), jnp.inf, dtype)
    ts = jnp.arange(N, dtype=dtype) * DT

    @jax.jit
    def step(x):
        return jax.lax.scan(lambda c, t: (fused._call(P, G, t, *c, st, tf)[0], None), x, ts)[0]

    @jax.jit
    def adjoint(x):
        def body(c, t):
            _, bx, _ = fused._adjoint_call(P, G, t, *x, st, tf, *c, tf * 0, x[0] * 0 + 1, x[0])
            return bx, None

        return jax.lax.scan(body, x, ts)[0]

    for name, f in (("step", step), ("adjoint", adjoint)):
        jax.block_until_ready(f(x))
        t0 = time.perf_counter()
        jax.block_until_ready(f(x))
        dt = time.perf_counter() - t0
        print(f"{name:8s} float{BITS} B={B}: {dt / N * 1e6:.1f} us/step, {B * N / dt:.3g} sample-steps/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
