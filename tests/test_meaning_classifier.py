"""The failure classifier (docs/sweep.md: a failed sample is rerun at dt / sweep.refine; failing again makes it
"physical", surviving "numerical") on a physical instability that fails late in the run: a_B = 1.0046, just past the
linearised boundary a_B* = 1 + A lam / k_max = 1.0045114 (k_max from core/model.modal_stiffness, independent of the
sweep), diverges slowly and leaves the deflection bound at ~4.4 s of a 6 s run. A rerun that covered less of the run
than the first, or compared the wrong times, would call it numerical."""

from __future__ import annotations

import numpy as np
import pytest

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


def test_a_scheduler_lost_mid_run_stops_with_the_chunks_that_finished(monkeypatch, tmp_path):
    """The same, where it happens: the map over chunks yields two chunks, then the connection fails (a client and
    its futures written down here: no cluster); the error counts the two and names the failure."""
    import types

    import distributed

    from afsmc_jax.studies.sweep.engine import DaskEngine, EngineError

    class Future:
        def __init__(self, c):
            self.c = c

        def result(self):
            return {"chunk": self.c}

        def release(self):
            pass

    class Client:
        status = "running"

        def scatter(self, spec, **kw):
            return spec

        def submit(self, fn, spec, lo, hi, *args, key):
            return Future(lo)

    def as_completed(futures):
        fs = list(futures)
        yield fs[0]
        yield fs[1]
        raise OSError("connection closed by the scheduler")

    monkeypatch.setattr(distributed, "as_completed", as_completed)
    eng = DaskEngine(client=Client())
    got = []
    with pytest.raises(EngineError) as err:
        for c, data in eng.map(types.SimpleNamespace(raw={"n": 8}), [(0, 0, 2), (1, 2, 4), (2, 4, 6), (3, 6, 8)], 2, 2):
            got.append((c, data["chunk"]))
    assert got == [(0, 0), (1, 2)]
    msg = str(err.value)
    assert "2 chunk(s) of this run finished and are kept" in msg, msg
    assert "the Dask scheduler is gone (OSError: connection closed by the scheduler)" in msg, msg
