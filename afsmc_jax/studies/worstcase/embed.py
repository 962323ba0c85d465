"""Points of the box -> a batched Scenario, differentiably.

The sweep builds its Scenario in NumPy (:func:`afsmc_jax.studies.sampling.scenario_batch`), which a gradient cannot
pass through. That map is an assignment, though: every entry of every Scenario leaf is either a nominal constant
or the value of exactly one sampled target (feeds, per-mode zeta, shared-then-indexed gains included). So it is
affine in the sampled values, leaf = base + sum_j x_j mask_j, and probing it once gives base and masks:
sample 0 with every target at 0, sample j + 1 with target j at 1 and the others at 0. :func:`scenario_at` then
evaluates the same map in jnp. Probing the sweep's own function, rather than writing the targets out again,
keeps the two from drifting apart: whatever target the sweep can sample, the search can move
(``tests/test_worstcase.py`` checks ``scenario_at`` against ``scenario_batch`` at random points).

Integer leaves (the sensor noise stream) are not sampled and come from the probe's sample 0: every point of a
search sees noise stream 0, so the worst case is taken over the box at one fixed noise realisation.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.studies.sampling import INDEX, scenario_batch


class ScenarioMap(NamedTuple):
    """base: a Scenario with a leading axis of 1 (the sampled entries 0); masks: the same tree with leaves
    (d, *leaf) (None for integer leaves). A pytree: pass it to compiled functions as an argument."""

    base: Any
    masks: Any


def _is_float(x) -> bool:
    return np.issubdtype(np.asarray(x).dtype, np.floating)


def scenario_map(spec, box) -> tuple[Any, ScenarioMap]:
    """(SimSetup of the sweep's nominal config, metrics only; ScenarioMap) for the targets of ``box``."""
    d = box.size
    fixed = {p.target: p.args["value"] for p in spec.params if p.dist == "fixed"}
    # targets that are not dimensions (fixed, or a grid of one value) keep one value everywhere
    for p in spec.params:
        if p.target not in box.names and p.target not in fixed:
            fixed[p.target] = p.values[0] if p.values else p.args["value"]
    values = {name: np.full(d + 1, v, np.float64) for name, v in fixed.items()}
    for j, name in enumerate(box.names):
        values[name] = np.where(np.arange(d + 1) == j + 1, 1.0, 0.0)
    values[INDEX] = np.zeros(d + 1, np.int64)
    setup, sc = scenario_batch(spec, values)

    def split(x):
        x = np.asarray(x)
        if not _is_float(x):
            return x[:1], None
        # equal entries have no mask: an infinite leaf (theta_max = inf without the projection) gives inf - inf
        with np.errstate(invalid="ignore"):  # inf - inf, in the branch that np.where drops
            mask = np.where(x[1:] == x[:1], 0.0, x[1:] - x[:1])
        if not np.all((mask == 0.0) | (mask == 1.0)):  # pragma: no cover - scenario_batch is an assignment
            raise AssertionError("scenario_batch is not an assignment of the sampled values")
        return x[:1], mask

    parts = jax.tree_util.tree_map(split, sc)
    is_pair = lambda t: isinstance(t, tuple) and len(t) == 2 and not hasattr(t, "_fields")  # noqa: E731
    base = jax.tree_util.tree_map(lambda t: t[0], parts, is_leaf=is_pair)
    masks = jax.tree_util.tree_map(lambda t: t[1], parts, is_leaf=is_pair)
    return setup, ScenarioMap(base, masks)


def scenario_at(smap: ScenarioMap, x, gains=None):
    """The batch-first Scenario (S, ...) at physical points x (S, d) (jnp; differentiable in x).

    ``gains``: a Gains of one sample (unbatched leaves) to use instead of the config's, e.g. a tuner's current
    gains; only when no gains.* target is sampled (:func:`check_gains`)."""
    x = jnp.asarray(x)
    S = x.shape[0]
    base = smap.base
    if gains is not None:
        base = base._replace(gains=jax.tree_util.tree_map(lambda g: jnp.asarray(g)[None], gains))

    def leaf(b, m):
        if b is None:  # Scenario.realism = None (the paper): nothing to batch
            return None
        b = jnp.asarray(b)
        full = jnp.broadcast_to(b, (S, *b.shape[1:]))
        if m is None:
            return full
        m = jnp.asarray(m, x.dtype)
        return (full + jnp.tensordot(x, m, axes=1)).astype(b.dtype)

    return jax.tree_util.tree_map(leaf, base, smap.masks, is_leaf=lambda t: t is None)


def check_gains(smap: ScenarioMap) -> None:
    """ValueError if a gains.* target is sampled: gains passed to :func:`scenario_at` would hide it."""
    if any(np.any(m) for m in jax.tree_util.tree_leaves(smap.masks.gains)):
        raise ValueError("the box samples gains.* targets; they cannot be combined with gains given by the caller")
