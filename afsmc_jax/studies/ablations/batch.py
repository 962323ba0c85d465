"""Scenarios of the ablations: one with some of its leaves replaced (:func:`with_leaves`), several stacked into a
batch-first batch (:func:`stack`) for ``afsmc_jax.simulate_batch``."""

from __future__ import annotations

import dataclasses


def stack(scs):
    """The scenarios ``scs`` (same structure) stacked leaf by leaf along a new leading batch axis."""
    import jax  # deferred: the package imports without JAX
    import jax.numpy as jnp

    return jax.tree_util.tree_map(lambda *x: jnp.stack([jnp.asarray(v) for v in x]), *scs)


def with_leaves(sc, **changes):
    """sc with leaves replaced, named with "__" for ".": gains__gamma=..., realism__sensor__seed=..."""
    import jax.numpy as jnp  # deferred: the package imports without JAX

    for path, v in changes.items():
        parts = path.split("__")
        objs = [sc]
        for p in parts[:-1]:
            objs.append(getattr(objs[-1], p))
        old = getattr(objs[-1], parts[-1])
        new = jnp.broadcast_to(jnp.asarray(v, jnp.asarray(old).dtype), jnp.shape(old))
        for obj, p in zip(reversed(objs), reversed(parts), strict=True):
            new = obj._replace(**{p: new}) if hasattr(obj, "_replace") else dataclasses.replace(obj, **{p: new})
        sc = new
    return sc
