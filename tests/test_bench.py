"""The benchmark's attribution of kernel time to the parts of the loop (named scopes)."""

import pytest

pytest.importorskip("jax")


def test_profile_attributes_the_loop_to_its_named_parts():
    from afsmc_jax.bench.levers import profile_by_scope

    pr = profile_by_scope(B=16, n_steps=5)
    if pr is None:
        pytest.skip("jax.profiler trace not readable on this build")
    shares = pr["share_by_scope"]
    assert abs(sum(shares.values()) - 1.0) < 1e-9
    # every part of the closed loop shows up under its own scope, and the named parts hold most of the loop's
    # kernels (counted, not timed: a 16-sample, 5-step run's time shares are noise, and timing belongs in the bench)
    kernels = pr["kernels_by_scope"]
    assert sum(kernels.values()) == pr["kernels_per_step"]
    for part in ("fuzzy_basis", "controller", "plant", "metrics"):
        assert shares.get(part, 0.0) > 0.0, (part, shares)
        assert kernels.get(part, 0) > 0, (part, kernels)
    assert kernels.get("rest", 0) < 0.5 * pr["kernels_per_step"], kernels


@pytest.mark.slow  # ~15 s: a bench table (the bench itself runs it)
def test_modes_table_solves_agree_and_the_loop_runs_at_each_n():
    from afsmc_jax.bench.modes import bench_loop, bench_solve, text

    # the structured solve and batched LU solve the same system (the timing itself belongs in the bench)
    for n in (1, 3):
        s = bench_solve(n, B=8, repeats=1, inner=2)
        assert s["dof"] == 2 + 2 * n and s["max_rel_diff"] < 1e-4, s
    r = bench_loop(3, B=4, n_steps=10, repeats=1)
    assert r["failed"] == 0 and r["dt"] < 1e-3 and r["sample_steps_per_s"] > 0
    md = text({"modes": {"loop": [r], "solve": [s]}})
    assert "| 3 | 8 |" in md and "LU / Schur" in md


def test_bench_rejects_bad_modes_before_compiling(capsys):
    from afsmc_jax.bench.cli import main

    for bad in ("0", "9", "two", ""):
        with pytest.raises(SystemExit) as exc:
            main(["--modes", bad, "--quick", "--out", "/nonexistent/never"])
        assert exc.value.code == 2
        assert "--modes" in capsys.readouterr().err


@pytest.mark.slow  # ~14 s: a bench peer, run by afsmc bench itself; its RK4 agreement with the loop is this check
def test_diffrax_peer_runs_the_same_closed_loop():
    pytest.importorskip("diffrax")
    import jax.numpy as jnp

    from afsmc_jax.bench.diffrax_peer import bench_diffrax, text

    r = bench_diffrax(4, 20, jnp.float64, repeats=1)
    # fixed-step RK4 in diffrax on the project's right-hand side is the project's own scheme: same final states
    assert r["rk4"]["max_rel_diff_vs_project"] < 1e-10, r
    assert r["rk4"]["steps_taken_max"] == 20
    assert r["tsit5"]["steps_taken_median"] >= 1 and r["tsit5"]["sample_steps_per_s"] > 0
    md = text({"diffrax": [r]})
    assert "Tsit5" in md and "project / diffrax" in md
    assert "not installed" in text({"diffrax": None})


def test_numpy_pool_deals_every_sample_to_a_worker():
    import numpy as np

    from afsmc_jax.bench.peers import bench_numpy_pool

    r = bench_numpy_pool(8, 3, np.float64, workers=3, repeats=1)
    assert r["workers"] == 3 and r["B"] == 8 and r["sample_steps_per_s"] > 0


def test_gradient_crossover_is_fitted_from_the_forward_rows():
    from afsmc_jax.bench.grad_memory import crossover, text

    def row(mode, ratio, tangents=None, ck=100):
        return dict(
            B=4, n_steps=100, mode=mode, checkpoint=ck, remat="every step", tangents=tangents, grad_over_forward=ratio,
            grad_s=1.0, forward_s=0.1, grad_compile_plus_first_s=1.0, xla_temp_plus_output_mb=1.0,
            estimated_store_mb=1.0, peak_rss_mb=10.0, finite=True,
        )  # fmt: skip

    rows = [row("forward", 1.0 + 2.0 * p, p, 0) for p in (1, 2, 4)] + [row("reverse", 9.0)]
    c = crossover(rows)
    assert abs(c["a"] - 1.0) < 1e-9 and abs(c["b"] - 2.0) < 1e-9 and abs(c["p_equal"] - 4.0) < 1e-9
    assert "equal at p = 4.0" in text({"gradients": rows})
    assert crossover(rows[-1:]) is None  # no forward rows: no fit
    cheap = rows[:3] + [row("reverse", 2.5)]  # reverse mode below forward mode's one tangent (3): no crossing at p >= 1
    assert abs(crossover(cheap)["p_equal"] - 0.75) < 1e-9
    words = text({"gradients": cheap})
    assert "equal at p" not in words and "the cheaper at every p >= 1 (the lines cross at p = 0.8)" in words


@pytest.mark.slow  # ~16 s: a bench table (the bench itself runs it)
def test_every_kind_runs_and_its_row_names_the_backend():
    """The kinds table: each kind with sim.kernel = "auto" says which backend ran it (the fused step covers the AFSMC
    only, core/backends.py), the last row is the AFSMC on the XLA loop, and every rate is against that one."""
    from afsmc_jax.bench.kinds import bench_kinds
    from afsmc_jax.bench.report import _kinds_text
    from afsmc_jax.native import fused

    rows = bench_kinds(8, 10, repeats=1, kinds=("afsmc", "pd"))
    assert [(r["kind"], r["kernel"]) for r in rows] == [("afsmc", "auto"), ("pd", "auto"), ("afsmc", "xla")]
    assert rows[0]["backend"] == ("fused" if fused.available() else "xla") and rows[1]["backend"] == "xla"
    assert rows[2]["backend"] == "xla" and rows[2]["vs_afsmc_xla"] == 1.0 and all(r["failed"] == 0 for r in rows)
    assert rows[1]["vs_afsmc_xla"] == rows[1]["sample_steps_per_s"] / rows[2]["sample_steps_per_s"]
    assert "| pd | auto | xla |" in _kinds_text({"kinds": rows})
