"""The divergence bounds (docs/sweep.md: a sample fails once |q| > sim.max_deflection or |zdot| > sim.max_rate),
each coordinate in turn, in both backends (the XLA loop and the fused native step): a state just beyond the bound
fails at the first step with status "bound exceeded"; just inside, it does not. One-step runs of dt = 1e-4 s, so the
state cannot move far from where it starts: the controller is made weak (lam = A = 1; the paper's A = 5e4 on
s = 12 m/s pulls a modal rate back by 2 m/s in 1 ms), and a step changes q by ~ omega^2 q dt^2 / 2, far below the
20 % margins used. One batch per backend: every case is a sample."""

from __future__ import annotations

import copy

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from afsmc_jax import config as cfgmod
from afsmc_jax.config.schema import DEFAULTS
from afsmc_jax.core.batch import simulate_batch
from afsmc_jax.core.solution import STATUS_BOUND, STATUS_OK

jax.config.update("jax_enable_x64", True)

Q_MAX, RATE_MAX, DT = 0.05, 10.0, 1e-4
Z0 = np.array([2.0943951023931953, 0.52, 0.0, 0.0, 0.0, 0.0])


def _cases():
    """(z0 (B, 6), zdot0 (B, 6), expected status (B,), label)."""
    z0, zdot0, want, label = [], [], [], []
    for j in range(6):
        for factor, st in ((1.2, STATUS_BOUND), (0.8, STATUS_OK)):
            r = np.zeros(6)
            r[j] = factor * RATE_MAX
            z0.append(Z0), zdot0.append(r), want.append(st), label.append(f"zdot[{j}] x {factor}")
            if j >= 2:  # the angles have no deflection bound
                q = Z0.copy()
                q[j] = factor * Q_MAX
                z0.append(q), zdot0.append(np.zeros(6)), want.append(st), label.append(f"q[{j}] x {factor}")
    big = Z0.copy()
    big[1] += 10 * Q_MAX  # a large angle is no deflection
    z0.append(big), zdot0.append(np.zeros(6)), want.append(STATUS_OK), label.append("theta2 + 0.5")
    return np.array(z0), np.array(zdot0), np.array(want), label


@pytest.mark.parametrize("kernel", ["xla", "fused"])
def test_each_coordinate_beyond_its_bound_fails_at_the_first_step(kernel):
    d = copy.deepcopy(DEFAULTS)
    d["controller"].update(lam=1.0, A=1.0)  # a weak controller: in one step it cannot pull a rate back inside
    d["sim"].update(t_final=DT, dt=DT, max_deflection=Q_MAX, max_rate=RATE_MAX, kernel=kernel, save_every=1)
    setup, sc = cfgmod.build_run(cfgmod.validate(d))  # the config refuses a start beyond a bound: set it here
    z0, zdot0, want, label = _cases()
    B = len(want)
    batch = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(jnp.asarray(x), (B, *jnp.shape(x))), sc)
    batch = batch._replace(z0=jnp.asarray(z0, sc.z0.dtype), zdot0=jnp.asarray(zdot0, sc.zdot0.dtype))
    sol = simulate_batch(setup, batch)
    status, t_fail = np.asarray(sol.status), np.asarray(sol.t_fail)
    bad = [(lab, int(s), int(w)) for lab, s, w in zip(label, status, want, strict=True) if s != w]
    assert not bad, (kernel, bad)
    np.testing.assert_allclose(t_fail[want == STATUS_BOUND], DT)
