"""afsmc_jax: a JAX batch simulator for robustness studies of sliding-mode control of a flexible folding boom.

Importing the package enables float64 in JAX (``jax_enable_x64``): the paper's gains (A = 5e4) multiply a
sliding variable of order 50 while the tracking errors of interest are ~1e-5 rad, so the default runs are
float64. Pass float32 inputs to run in float32; nothing is silently promoted.
"""

import jax

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
