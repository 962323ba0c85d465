"""The failure classifier (docs/sweep.md: a failed sample is rerun at dt / sweep.refine; failing again makes it
"physical", surviving "numerical") on a physical instability that fails late in the run: a_B = 1.0046, just past the
linearised boundary a_B* = 1 + A lam / k_max = 1.0045114 (k_max from core/model.modal_stiffness, independent of the
sweep), diverges slowly and leaves the deflection bound at ~4.4 s of a 6 s run. A rerun that covered less of the run
than the first, or compared the wrong times, would call it numerical."""

from __future__ import annotations

import numpy as np

from afsmc_jax.core import model
from afsmc_jax.core.params import BoomParams
from afsmc_jax.studies import sampling, sweep


def test_a_physical_instability_that_fails_late_is_physical(tmp_path):
    a_B = 1.0046
    assert a_B > 1 + 5.0e4 * 100.0 / float(np.max(np.asarray(model.modal_stiffness(BoomParams()))))
    cfg = tmp_path / "late.toml"
    cfg.write_text(
        f'[sim]\nt_final = 6.0\n[sweep]\nname = "late"\nchunk_size = 2\n'
        f'[sample."estimate.a_B"]\ndist = "grid"\nvalues = [0.9, {a_B}]\n'
    )
    t = sweep.run_sweep(sampling.load_sweep(str(cfg)), str(tmp_path / "o"), progress=None).table
    assert t["status"][0] == 0 and t["failure_kind"][0] == 0  # the stable one is fine
    assert t["status"][1] != 0 and t["t_fail"][1] > 0.6 * 6.0  # late
    assert t["failure_kind"][1] == 2  # physical
    assert abs(t["t_fail_fine"][1] - t["t_fail"][1]) < 0.01 * t["t_fail"][1]  # the finer run fails there too


def test_a_lost_scheduler_says_how_many_chunks_are_kept_and_why():
    """docs/distributed.md: a scheduler that goes away stops the run with the count of finished chunks (kept) and
    the error that ended it."""
    from afsmc_jax.studies.sweep.engine import DaskEngine

    eng = DaskEngine(scheduler="tcp://127.0.0.1:1")
    msg = str(eng._lost(OSError("connection refused"), 3))
    assert "3 chunk(s) of this run finished and are kept" in msg
    assert "OSError: connection refused" in msg and "tcp://127.0.0.1:1" in msg
