"""Throughput benchmark of the batched closed loop against NumPy, scipy and plain JAX -> results/bench/.

Same as ``afsmc bench``. Run: ``python experiments/bench.py [--quick] [--out DIR]``.
"""

import sys

from afsmc_jax.bench.cli import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
