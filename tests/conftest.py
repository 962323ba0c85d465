import os
import tempfile

import jax.numpy as jnp
import numpy as np
import pytest

# The command-line entry points use a persistent XLA cache (afsmc_jax/runtime/compile_cache.py); the tests keep it
# in a directory of their own, shared by their subprocesses, not in the user's ~/.cache.
os.environ.setdefault("AFSMC_CACHE_DIR", tempfile.mkdtemp(prefix="afsmc-test-xla-"))
# sim.kernel = "auto" skips the generated kernel here (a C++ build of ~10 s per configuration, for runs of a few
# steps); tests/test_generated.py runs it on every configuration by name (sim.kernel = "generated")
os.environ.setdefault("AFSMC_GENERATED", "off")

import afsmc_jax  # noqa: F401  (enables float64 before any array is built)
from afsmc_jax.core.params import BoomParams, Estimate, Gains, as_dtype
from afsmc_jax.core.reference import paper_initial_state
from afsmc_jax.core.simulate import Scenario


def make_scenario(dtype=jnp.float64, plant=None, gains=None, estimate=None, z0=None):
    p = plant or BoomParams()
    z0_, zd0 = paper_initial_state(dtype)
    return Scenario(
        plant=as_dtype(p, dtype),
        model=as_dtype(p, dtype),
        gains=as_dtype(gains or Gains.create(), dtype),
        estimate=as_dtype(estimate or Estimate(), dtype),
        z0=jnp.asarray(z0 if z0 is not None else z0_, dtype),
        zdot0=zd0,
    )


def random_states(n, seed=0, q_scale=0.05):
    rng = np.random.default_rng(seed)
    z = np.concatenate([rng.uniform(0, np.pi, (n, 2)), rng.uniform(-q_scale, q_scale, (n, 4))], axis=1)
    zdot = rng.normal(size=(n, 6))
    return z, zdot


@pytest.fixture
def scenario():
    return make_scenario()
