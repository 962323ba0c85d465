"""The benchmark's attribution of kernel time to the parts of the loop (named scopes)."""

import pytest

pytest.importorskip("jax")


def test_profile_attributes_the_loop_to_its_named_parts():
    from afsmc_jax.bench.levers import profile_by_scope

    pr = profile_by_scope(B=16, n_steps=5)
    if pr is None:
        pytest.skip("jax.profiler trace not readable on this build")
    shares = pr["share_by_scope"]
    assert abs(sum(shares.values()) - 1.0) < 1e-9
    # every part of the closed loop shows up under its own scope, and the named parts hold most of the loop's
    # kernels (counted, not timed: a 16-sample, 5-step run's time shares are noise, and timing belongs in the bench)
    kernels = pr["kernels_by_scope"]
    assert sum(kernels.values()) == pr["kernels_per_step"]
    for part in ("fuzzy_basis", "controller", "plant", "metrics"):
        assert shares.get(part, 0.0) > 0.0, (part, shares)
        assert kernels.get(part, 0) > 0, (part, kernels)
    assert kernels.get("rest", 0) < 0.5 * pr["kernels_per_step"], kernels
