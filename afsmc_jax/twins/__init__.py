"""The independent twins of the loop, outside production: the NumPy and SciPy re-implementations
(:mod:`~afsmc_jax.twins.numpy_reference`) that the tests hold the JAX loop to and the bench measures it against.
Only the bench and the tests import them (pyproject.toml's import contract)."""
