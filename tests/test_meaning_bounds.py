"""The divergence bounds (docs/sweep.md: a sample fails once |q| > sim.max_deflection or |zdot| > sim.max_rate),
each coordinate in turn, in both backends (the XLA loop and the fused native step): a state just beyond the bound
fails at the first step with status "bound exceeded"; just inside, it does not. One-step runs, so the state cannot
move far from where it starts: the controller is made weak (lam = A = 1; the paper's A = 5e4 on s = 12 m/s pulls
a modal rate back by 2 m/s in one step), and a step changes q by ~ omega^2 q dt^2 / 2 < 15 % of it here."""

from __future__ import annotations

import copy

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import afsmc_jax as af
from afsmc_jax import config as cfgmod
from afsmc_jax.config.schema import DEFAULTS
from afsmc_jax.core.solution import STATUS_BOUND, STATUS_OK

jax.config.update("jax_enable_x64", True)

Q_MAX, RATE_MAX, DT = 0.05, 10.0, 1e-4
Z0 = [2.0943951023931953, 0.52, 0.0, 0.0, 0.0, 0.0]


def _status(kernel: str, z0, zdot0):
    d = copy.deepcopy(DEFAULTS)
    d["controller"].update(lam=1.0, A=1.0)  # a weak controller: in one step it cannot pull a rate back inside
    d["sim"].update(t_final=DT, dt=DT, max_deflection=Q_MAX, max_rate=RATE_MAX, kernel=kernel, save_every=1)
    setup, sc = cfgmod.build_run(cfgmod.validate(d))  # the config refuses a start beyond a bound: set it here
    sc = sc._replace(z0=jnp.asarray(z0, sc.z0.dtype), zdot0=jnp.asarray(zdot0, sc.zdot0.dtype))
    sol = af.simulate(setup, sc)
    return int(sol.status), float(sol.t_fail)


@pytest.mark.parametrize("kernel", ["xla", "fused"])
def test_each_coordinate_beyond_its_bound_fails_at_the_first_step(kernel):
    for j in range(6):
        for factor, want in ((1.2, STATUS_BOUND), (0.8, STATUS_OK)):
            zdot0 = np.zeros(6)
            zdot0[j] = factor * RATE_MAX
            st, t_fail = _status(kernel, Z0, zdot0)
            assert st == want, (kernel, "zdot", j, factor, st)
            if want == STATUS_BOUND:
                assert t_fail == pytest.approx(DT), (kernel, j, t_fail)
        if j < 2:
            continue  # the angles have no deflection bound
        for factor, want in ((1.2, STATUS_BOUND), (0.8, STATUS_OK)):
            z0 = list(Z0)
            z0[j] = factor * Q_MAX
            st, t_fail = _status(kernel, z0, np.zeros(6))
            assert st == want, (kernel, "q", j, factor, st)
            if want == STATUS_BOUND:
                assert t_fail == pytest.approx(DT), (kernel, j, t_fail)


def test_the_angles_are_not_bounded_by_the_deflection_bound():
    z0 = list(Z0)
    z0[1] = 10 * Q_MAX + Z0[1]  # a large angle is no deflection
    assert _status("xla", z0, np.zeros(6))[0] == STATUS_OK
