"""``afsmc tune``: gradient-based tuning of the AFSMC gains with optax, differentiating through the simulation
(the command line is :mod:`afsmc_jax.app.tune`; the loss is :mod:`afsmc_jax.studies.objective`). Read in the
order data flows:

* :mod:`~afsmc_jax.studies.tune.spec` -- the tune config: [tune] options, checks, sample streams -> :class:`TuneSpec`;
* :mod:`~afsmc_jax.studies.tune.space` -- the tuned gains (:class:`ParamSpace`) and their bounded transforms;
* :mod:`~afsmc_jax.studies.tune.training` -- loss, gradient, optax optimiser and the loop (:func:`optimise`);
* :mod:`~afsmc_jax.studies.tune.bounds` -- the gains against their bounds, and the verdict (:func:`verdict`);
* :mod:`~afsmc_jax.studies.tune.report` -- tuned.toml, log, plots, held-out comparison; :func:`run` writes them.
"""

from afsmc_jax.studies.tune.bounds import POSITION_TOL, bound_table, verdict
from afsmc_jax.studies.tune.report import (
    COMPARE_METRICS,
    HELDOUT_RUNS,
    controller_table,
    heldout_comparison,
    plot_comparison,
    plot_loss,
    run,
    sweep_toml,
    tuned_toml,
    write_log,
)
from afsmc_jax.studies.tune.space import (
    COORDS,
    GROUP,
    GROUP_NAMES,
    SETS,
    ParamSpace,
    Tunable,
    apply_params,
    columns,
    expand_param,
    expanded,
    from_bounded,
    init_raw,
    physical,
    to_bounded,
)
from afsmc_jax.studies.tune.spec import (
    DEFAULT_BOUNDS,
    DEFAULT_PARAMS,
    SHARES,
    TUNABLE,
    USES,
    TuneSpec,
    apply_sets,
    load_tune,
    parse_tune,
    sample_spec,
)
from afsmc_jax.studies.tune.training import (
    Aux,
    TuneResult,
    batch,
    calibrate,
    config_hash,
    evaluate,
    loss_fn,
    make_optimizer,
    optimise,
    value_and_grad_forward,
    value_and_grad_reverse,
)

__all__ = [
    "config_hash",
    "POSITION_TOL",
    "bound_table",
    "verdict",
    "COMPARE_METRICS",
    "COORDS",
    "DEFAULT_BOUNDS",
    "DEFAULT_PARAMS",
    "GROUP",
    "GROUP_NAMES",
    "HELDOUT_RUNS",
    "SETS",
    "SHARES",
    "TUNABLE",
    "USES",
    "Aux",
    "ParamSpace",
    "TuneResult",
    "TuneSpec",
    "Tunable",
    "apply_params",
    "apply_sets",
    "batch",
    "calibrate",
    "columns",
    "controller_table",
    "evaluate",
    "expand_param",
    "expanded",
    "from_bounded",
    "heldout_comparison",
    "init_raw",
    "load_tune",
    "loss_fn",
    "make_optimizer",
    "optimise",
    "parse_tune",
    "physical",
    "plot_comparison",
    "plot_loss",
    "run",
    "sample_spec",
    "sweep_toml",
    "to_bounded",
    "tuned_toml",
    "value_and_grad_forward",
    "value_and_grad_reverse",
    "write_log",
]
