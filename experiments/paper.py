"""The paper's simulation (Section IV, Figs. 1-8) with SMC-sign beside the AFSMC -> results/paper/.

Same as ``afsmc reproduce``; kept here so every experiment has a script under experiments/.
Run: ``python experiments/paper.py [--out DIR]``.
"""

import sys

from afsmc_jax.app.reproduce import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
