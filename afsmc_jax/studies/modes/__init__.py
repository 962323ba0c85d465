"""How many modes are enough (``experiments/modes.py``): the paper's scenario and its a_B boundary with n modes per
beam. :mod:`~afsmc_jax.studies.modes.report` writes its REPORT.md from results.json alone."""
