"""The outputs of an analysis, written into a directory (each file atomically):

* ``sensitivity.json``: the whole result of :func:`~afsmc_jax.studies.sensitivity.analysis.analyze` (indices with
  their intervals per output, the failure policy, the convergence, provenance, versions);
* ``sensitivity.csv``: one row per (output, statistic, factor[, factor2]): value, interval half-width and ends;
* ``sensitivity_indices.png`` (bars with intervals) and ``sensitivity_convergence.png`` (indices against N).

:func:`analyze_sweep` is the whole step for a finished Sobol' / Morris sweep directory: load, analyse, write.
"""

from __future__ import annotations

import csv
import difflib
import io
import math
import os
import time

from afsmc_jax.runtime import fileio

JSON = "sensitivity.json"
CSV = "sensitivity.csv"
BARS = "sensitivity_indices.png"
CONVERGENCE = "sensitivity_convergence.png"
FILES = (JSON, CSV, BARS, CONVERGENCE)
# metrics analysed when none are chosen (those the sweep has): steady tracking, vibration, chattering, control
DEFAULT_METRICS = (
    "max_e_theta2",
    "rms_e_theta2",
    "max_platform_norm",
    "max_q_q11",
    "max_q_end_q11",
    "tv_u_per_s_theta2",
    "hf_frac_u_theta2",
    "rms_u_theta2",
)
CSV_COLUMNS = (
    "output",
    "kind",
    "statistic",
    "factor",
    "factor2",
    "value",
    "conf_half_width",
    "low",
    "high",
    "n_base",
    "n_blocks_used",
    "failure_policy",
)


def choose_metrics(available, requested=None) -> list[str]:
    """``requested`` (checked, with a close-match hint) or the :data:`DEFAULT_METRICS` that are ``available``."""
    available = list(available)
    if requested is None:
        return [m for m in DEFAULT_METRICS if m in available]
    for m in requested:
        if m not in available:
            hint = difflib.get_close_matches(m, available, n=1)
            tip = f" (did you mean '{hint[0]}'?)" if hint else ""
            raise KeyError(f"unknown metric column {m!r}{tip}; columns: {', '.join(available)}")
    return list(requested)


def _rows(result: dict):
    sobol = result["method"] == "sobol"
    factors = result["factors"]
    for name, out in result["outputs"].items():
        ind = out.get("indices")
        if not ind:
            continue
        base = dict(
            output=name,
            kind=out["kind"],
            n_base=result["n_base"],
            n_blocks_used=out["n_blocks_used"],
            failure_policy=out["failure_policy"],
        )
        pairs = (
            (("S1", "S1_conf"), ("ST", "ST_conf"))
            if sobol
            else (("mu_star", "mu_star_conf"), ("mu", None), ("sigma", None))
        )
        for stat, conf in pairs:
            for j, f in enumerate(factors):
                v = ind[stat][j]
                c = ind[conf][j] if conf else None
                yield _row(base, stat, f, "", v, c)
        if sobol and "S2" in ind:
            for j, f in enumerate(factors):
                for k in range(j + 1, len(factors)):
                    yield _row(base, "S2", f, factors[k], ind["S2"][j][k], ind["S2_conf"][j][k])


def _row(base, stat, f, f2, v, c):
    ok = v is not None and c is not None
    return {
        **base,
        "statistic": stat,
        "factor": f,
        "factor2": f2,
        "value": v,
        "conf_half_width": c,
        "low": v - c if ok else None,
        "high": v + c if ok else None,
    }


def _fmt(x) -> str:
    if x is None:
        return ""
    if isinstance(x, float):
        return repr(x) if math.isfinite(x) else ""
    return str(x)


def write_outputs(result: dict, out: str) -> list[str]:
    """Write :data:`FILES` into the directory ``out`` (created if needed); returns their paths."""
    # deferred: afsmc sensitivity --help reads this module without JAX
    from afsmc_jax.studies.sensitivity.plots import plot_convergence, plot_indices

    os.makedirs(out, exist_ok=True)
    fileio.write_json(os.path.join(out, JSON), result)
    sio = io.StringIO()
    w = csv.DictWriter(sio, fieldnames=CSV_COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in _rows(result):
        w.writerow({k: _fmt(r[k]) for k in CSV_COLUMNS})
    fileio.atomic_write(os.path.join(out, CSV), lambda fh: fh.write(sio.getvalue().encode()))
    fileio.atomic_write(os.path.join(out, BARS), lambda fh: plot_indices(result, fh))
    fileio.atomic_write(os.path.join(out, CONVERGENCE), lambda fh: plot_convergence(result, fh))
    return [os.path.join(out, f) for f in FILES]


def analyze_sweep(
    out: str,
    metrics=None,
    *,
    policy: str = "complete",
    num_resamples: int = 1000,
    conf_level: float = 0.95,
    seed: int = 0,
    convergence: bool = True,
    write: bool = True,
) -> dict:
    """Analyse the finished Sobol' / Morris sweep in ``out`` and write :data:`FILES` there (the step to run at the
    end of such a sweep). ``metrics``: metric columns (default: :data:`DEFAULT_METRICS` present in the sweep);
    raises :class:`~afsmc_jax.studies.sensitivity.load.SweepDataError` (not such a sweep) or KeyError (a metric)."""
    # deferred: afsmc sensitivity --help reads this module without JAX
    from afsmc_jax.runtime.provenance import versions
    from afsmc_jax.studies.sensitivity.analysis import analyze
    from afsmc_jax.studies.sensitivity.load import load_sweep_data

    t0 = time.perf_counter()
    data = load_sweep_data(out)
    chosen = choose_metrics(data.metrics, metrics)
    result = analyze(
        data,
        chosen,
        policy=policy,
        num_resamples=num_resamples,
        conf_level=conf_level,
        seed=seed,
        convergence=convergence,
    )
    result["analysis_wall_s"] = time.perf_counter() - t0
    result["versions"] = versions()
    if write:
        write_outputs(result, out)
    return result
