"""The benchmark's outputs from its results: ``bench.json``, ``BENCHMARKS.md``, ``REPORT.md``, ``throughput.png``."""

from __future__ import annotations

import os

from afsmc_jax.bench.diffrax_peer import text as diffrax_text
from afsmc_jax.bench.generated import table as generated_table
from afsmc_jax.bench.grad_memory import text as gradients_text
from afsmc_jax.bench.modes import text as modes_text
from afsmc_jax.bench.numba_peer import text as numba_text
from afsmc_jax.bench.simd_peer import text as simd_text
from afsmc_jax.bench.workload import DT
from afsmc_jax.runtime.fileio import write_json
from afsmc_jax.runtime.quoted import Quoted


def _grad_memory_text(res) -> str:
    gm = res.get("grad_memory")
    if not gm:
        return ""
    return (
        f"Gradient memory at the issue's size ({gm['B']} samples x {gm['n_steps']} steps = {gm['n_steps'] * DT:g} s, "
        f"reverse mode, {gm['remat']}; compiled, not run): XLA's buffers "
        f"{_fmt_mb(gm.get('xla_temp_plus_output_mb'))} (target <= 2 GB); compile {gm['compile_s']:.0f} s, peak RSS of "
        f"that process {gm['peak_rss_mb']:.0f} MB."
    )


def _lever_text(res, q) -> str:
    rows = res.get("levers") or []
    if not rows:
        return "(not measured)"
    base = rows[0]["sample_steps_per_s"]
    body = "\n".join(
        f"| {r['lever']} | {r['B']} | {r['sample_steps_per_s']:.3g} | "
        f"{q('lever_vs_xla_loop.' + r['lever'], r['sample_steps_per_s'] / base, '.2f')} | "
        f"{r['compile_s']:.1f} | {r['note']} |"
        for r in rows
    )
    return (
        "| lever | batch | sample-steps/s | vs the XLA loop | compile [s] | note |\n|---|---|---|---|---|---|\n"
        + body
        + "\n\n"
        f"{rows[0]['n_steps']} steps. The structured (Schur) solve against a generic one is "
        "the plain-JAX row above (batch first + `jnp.linalg.solve`) against the batch-first row here."
    )


def _profile_text(res) -> str:
    pr = res.get("profile")
    if not pr:
        return ""
    order = sorted(pr["share_by_scope"].items(), key=lambda kv: -kv[1])
    names = dict(
        fuzzy_basis="fuzzy basis xi(s) (30 Gaussians per stage)",
        controller="rest of the control law",
        plant="plant dynamics and Schur solve",
        metrics="in-scan metrics",
        status="divergence checks",
        rest="RK4 stage sums, state freezing, loop",
    )
    body = "\n".join(f"| {names.get(k, k)} | {100 * v:.0f} % |" for k, v in order)
    return (
        "Where the time goes in the XLA loop (XLA's per-kernel times from `jax.profiler`, summed by "
        f"`jax.named_scope`; B = {pr['B']}, "
        f"{pr['n_steps']} steps, {pr['dtype']}, {pr['kernels_per_step']} distinct kernels in the loop body):\n\n"
        "| part | share |\n|---|---|\n" + body
    )


def _peers_table(res, q) -> str:
    """The project against its peers, all cores against all cores and one core against one core."""
    m = res["machine"]
    b = {d: _best(res, d)["sample_steps_per_s"] for d in ("float32", "float64")}
    one = {r["dtype"]: r["sample_steps_per_s"] for r in res.get("project_one_device") or []}
    npy = {r["dtype"]: r for r in res["numpy"]}
    pool = {r["dtype"]: r for r in res.get("numpy_pool") or []}
    nba = {r["dtype"]: r for r in res.get("numba") or [] if r is not None}
    simd = {r["dtype"]: r for r in res.get("simd") or [] if r is not None}

    def cell(x, ref, key):
        return f"{x:.3g} (project {q(key, ref / x, '.2g')}x)" if x and ref else "not measured"

    def row(label, vals, refs):
        cells = (cell(vals.get(d), refs.get(d), f"project_over.{label}.{d}") for d in ("float32", "float64"))
        return f"| {label} | " + " | ".join(cells) + " |"

    best_b = {d: _best(res, d)["B"] for d in b}
    lines = [
        f"| **all cores** ({m['cores']}): afsmc_jax, best batch, {len(m['devices'])} devices | "
        + " | ".join(f"{b[d]:.3g} (B={best_b[d]})" for d in ("float32", "float64"))
        + " |"
    ]
    if pool:
        w = next(iter(pool.values()))
        lines.append(
            row(
                f"NumPy twin, {w['workers']} processes (B={w['B']})",
                {d: r["sample_steps_per_s"] for d, r in pool.items()},
                b,
            )
        )
    if nba:
        r0 = next(iter(nba.values()))
        lines.append(
            row(
                f"Numba hand-fused kernel, {r0['threads']} threads (B={r0['B']})",
                {d: r["all_threads"]["sample_steps_per_s"] for d, r in nba.items()},
                b,
            )
        )
    if simd:
        r0 = next(iter(simd.values()))
        lines.append(
            row(
                f"C++ kernel fused and vectorised across samples, {r0['threads']} threads (B={r0['B']})",
                {d: r["all_threads"]["sample_steps_per_s"] for d, r in simd.items()},
                b,
            )
        )
    if one:
        lines.append(
            f"| **one core**: afsmc_jax, one device (B={res['project_one_device'][0]['B']}, chunks of "
            f"{res['project_one_device'][0]['chunk']}) | "
            + " | ".join(f"{one[d]:.3g}" for d in ("float32", "float64"))
            + " |"
        )
        lines.append(
            row(
                f"NumPy twin, batch on the last axis, one process (B={res['numpy'][0]['B']})",
                {d: r["sample_steps_per_s"] for d, r in npy.items()},
                one,
            )
        )
        if nba:
            lines.append(
                row(
                    "Numba hand-fused kernel, one thread",
                    {d: r["one_thread"]["sample_steps_per_s"] for d, r in nba.items()},
                    one,
                )
            )
        if simd:
            lines.append(
                row(
                    "C++ fused SIMD kernel, one thread",
                    {d: r["one_thread"]["sample_steps_per_s"] for d, r in simd.items()},
                    one,
                )
            )
    return "| | float32 | float64 |\n|---|---|---|\n" + "\n".join(lines)


def _best(res, dtype):
    rows = [r for r in res["project"] if r["dtype"] == dtype]
    return max(rows, key=lambda r: r["sample_steps_per_s"])


def _dt_text(res) -> str:
    acc = res.get("dt_accuracy") or {}
    return ", ".join(f"{100 * v:.2g} % ({k})" for k, v in acc.items()) or "not measured"


def _kinds_text(res) -> str:
    rows = res.get("kinds")
    if not rows:
        return "Not measured in this run."
    head = (
        f"Each kind at its default gains, `sim.kernel` as shown, {rows[0]['dtype']}, one device, one chunk of "
        f"{rows[0]['B']} samples (own a_B in [0.9, 1.0]), {rows[0]['n_steps']} steps; the backend that ran it "
        "(`auto`: the hand-written fused step for the AFSMC, the generated kernel for every other kind where a C++ "
        "compiler is found, else the XLA loop):\n\n"
        "| kind | sim.kernel | backend | sample-steps/s | vs the AFSMC on the XLA loop | compile [s] |\n"
        "|---|---|---|---|---|---|\n"
    )
    return head + "\n".join(
        f"| {r['kind']} | {r['kernel']} | {r['backend']} | {r['sample_steps_per_s']:.3g} | "
        f"{r['vs_afsmc_xla']:.2f} | {r['compile_s']:.1f} |"
        for r in rows
    )


def _generated_text(res) -> str:
    g = res.get("generated")
    if not g:
        return "Not measured in this run."
    r0 = g["rows"][0]
    return (
        f"`sim.kernel` per configuration, B = {r0['B']}, {r0['n_steps']} steps, chunks on every host device, "
        f"median of {r0['repeats']} alternating rounds (all cores for every system; the whole-run SIMD peer on the "
        "same batch in the same rounds, the paper's loop only), then the time to generate and compile each "
        "configuration's kernel in a fresh process, cold (empty cache) and warm (bench/generated.py):\n\n"
        + generated_table(g)
    )


def _startup_text(res) -> str:
    st = res.get("startup")
    if not st:
        return "Not measured in this run."
    rows = [
        f"| {label} | {st[k]['cold_s']:.3g} s | {st[k]['warm_median_s']:.3g} s "
        f"({', '.join(f'{t:.3g}' for t in st[k]['warm_s'])}) |"
        for k, label in (("warm_start", "with the warm start (core/warm.py)"), ("xla_cache_only", "XLA cache only"))
    ]
    where = ""  # a run recorded before the bench gave the processes the user's environment: nothing said
    if "xla_flags" in st:
        flags = f"XLA_FLAGS `{st['xla_flags']}`" if st["xla_flags"] else "no XLA_FLAGS"
        where = f", in the user's environment ({flags}), not the bench's own host device per core"
    return (
        f"`{st['command']}`, each run a fresh process, an empty cache directory first, then {st['repeats']} more on "
        f"it (AFSMC_WARM=off: the XLA cache alone, what the project had before the warm start){where}:\n\n"
        "| | cold | warm, median (each) |\n|---|---|---|\n" + "\n".join(rows)
    )


def _fmt_mb(x):
    return "n/a" if x is None else f"{x:.3g} MB"


def write_outputs(res, out):
    q = Quoted()  # the numbers the text derives (ratios, fractions): quoted.json beside the report
    os.makedirs(out, exist_ok=True)
    import matplotlib  # deferred: an optional or heavy dependency, loaded on use

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred: an optional or heavy dependency, loaded on use

    fig, ax = plt.subplots(figsize=(6.5, 4))
    for dtype, c in (("float32", "C0"), ("float64", "C1")):
        rows = [r for r in res["project"] if r["dtype"] == dtype]
        ax.loglog(
            [r["B"] for r in rows], [r["sample_steps_per_s"] for r in rows], "o-", color=c, label=f"afsmc_jax {dtype}"
        )
    for r, ls in zip(res["numpy"], ("--", ":"), strict=True):
        ax.axhline(r["sample_steps_per_s"], color="C2", ls=ls, label=f"NumPy reference {r['dtype']} (B={r['B']})")
    for r, ls in zip(res["plain_jax"], ("--", ":"), strict=True):
        ax.axhline(r["sample_steps_per_s"], color="C3", ls=ls, label=f"plain JAX vmap+solve {r['dtype']} (B={r['B']})")
    for r, ls in zip(res.get("numba") or [], ("--", ":"), strict=False):
        ax.axhline(
            r["all_threads"]["sample_steps_per_s"],
            color="C5",
            ls=ls,
            label=f"Numba kernel {r['dtype']}, {r['threads']} threads (B={r['B']})",
        )
    for r, ls in zip(res.get("simd") or [], ("--", ":"), strict=False):
        ax.axhline(
            r["all_threads"]["sample_steps_per_s"],
            color="C6",
            ls=ls,
            label=f"C++ fused SIMD kernel {r['dtype']}, {r['threads']} threads (B={r['B']})",
        )
    ax.axhline(res["scipy"]["equivalent_sample_steps_per_s"], color="C4", label="scipy solve_ivp RK45 (per sample)")
    ax.set(xlabel="batch size", ylabel="sample-steps / s", title="Closed-loop throughput (this machine)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(out, "throughput.png"), dpi=110)
    plt.close(fig)

    pj32 = res["plain_jax"][0]["sample_steps_per_s"]
    pj64 = res["plain_jax"][1]["sample_steps_per_s"]
    sp = res["scipy"]["equivalent_sample_steps_per_s"]
    rf = res["roofline"]
    rows = "\n".join(
        f"| {r['dtype']} | {r['B']} | {r['n_steps']} | {r['chunk']} | {r['devices']} | {r['sample_steps_per_s']:.3g} | "
        f"{r['compile_s']:.1f} | {r['failed']} |"
        for r in res["project"]
    )
    big = [r for r in res["project"] if r["B"] >= 1024]
    flat = {
        d: min(r["sample_steps_per_s"] for r in big if r["dtype"] == d) / _best(res, d)["sample_steps_per_s"]
        for d in ("float32", "float64")
        if any(r["dtype"] == d for r in big)
    }
    span = f"{min(r['B'] for r in big)}-{max(r['B'] for r in big)}" if big else "of 1024 and more (none in this run)"
    m = res["machine"]
    no_accelerator = (
        "No accelerator was lent to the session that ran this benchmark, so there are no GPU figures. "
        "Nothing in the hot path is CPU-specific (chunks are dealt to whatever `jax.devices()` lists), "
        "but it has not been run on a GPU."
    )
    # a backslash at the end of a line of the template joins it to the next (the report's lines are longer)
    text = f"""# Benchmark: batched closed-loop throughput

Rerun: `{res.get("command", "afsmc bench")}` (code: `afsmc_jax/bench/main.py`; raw numbers and machine in \
`bench.json`). Machine: {m["cpu"]},
{m["cores"]} cores, SIMD {", ".join(m["simd"])}; jax {m["jax"]}, {len(m["devices"])} host devices. Workload: \
{res["workload"]}.
The project's rows run {res.get("kernel", "the XLA loop")}.
Medians over repeats, compile reported apart, `block_until_ready`.

| dtype | batch | steps | chunk | devices | sample-steps/s | compile [s] | diverged |
|---|---|---|---|---|---|---|---|
{rows}

## Against the alternatives (same workload, same run)

Each ratio compares equal hardware: all cores against all cores, one core against one core.

{_peers_table(res, q)}

Beside them (as the first thing a user might write, not equal hardware): plain JAX, `vmap` + `jnp.linalg.solve`
(B={res["plain_jax"][0]["B"]}, one device): {pj32:.3g} float32, {pj64:.3g} float64 sample-steps/s; scipy `solve_ivp`
RK45 rtol 1e-6 on one sample: {sp:.3g} equivalent sample-steps/s ({res["scipy"]["s_per_sample"]:.3g} s per sample
per {res["scipy"]["t_final"]} s).

{numba_text(res.get("numba"))}

{simd_text(res.get("simd"))}

{diffrax_text(res, q)}

Throughput over batch sizes {span}, worst as a fraction of best: \
{", ".join(f"{k} {q('batch_flatness.' + k, v, '.2f')}" for k, v in flat.items()) or "not measured"}.

## Gradients

{gradients_text(res, q)}

Operation count: XLA's cost analysis of the XLA loop's step counts {rf["flops_per_sample_step"]:.0f} flops and \
{rf["transcendentals_per_sample_step"]:.0f} transcendentals per sample-step. That is the XLA loop's count, not the \
fused step's (its native call is opaque to XLA, and it computes the step with other operations), so no fraction \
of peak is derived from it for the default rows; the FMA-bound ceiling XLA reaches on all devices is \
{rf["fma_peak_flops_f32"] / 1e9:.3g} GFLOP/s (float32) and {rf["fma_peak_flops_f64"] / 1e9:.3g} GFLOP/s (float64).

{_grad_memory_text(res)}

## Levers (one at a time; one device, one compiled chunk, float32, same run)

{_lever_text(res, q)}

{_profile_text(res)}

{modes_text(res, q)}

## Accuracy kept

RK4 at dt = 1 ms against dt = 0.1 ms (paper scenario, metrics over 1-3 s): RMS and peak tracking error, peak
deflection and RMS u agree within 1 % in float64 and float32 \
(`tests/test_simulate.py::test_default_dt_agrees_with_a_tenth_of_it`);
largest relative difference in this run: {_dt_text(res)}. float32 against float64: `test_float32_matches_float64` \
(RMS angle error within 1 %) and
the line below.

## Every controller kind

{_kinds_text(res)}

## The generated kernel

{_generated_text(res)}

## Start-up of `afsmc simulate`

{_startup_text(res)}

## Accelerators

{res.get("accelerator") or no_accelerator}

## Devices and bit-identity

Chunks spread over {len(m["devices"])} host devices vs one device (same chunk size), bit-identical: \
{res["sharding_bit_identical"]}
(`chunks_over_devices` is what `simulate_batch(devices=...)` does; `spmd_named_sharding`, one chunk split with a
NamedSharding, is shown for comparison).
float32 vs float64 on the same {res["f32_vs_f64"]["samples"]} samples: status agrees on \
{res["f32_vs_f64"]["status_agree"]},
max relative difference of RMS angle error over samples ok in both {res["f32_vs_f64"]["max_rel_diff_rms_e_theta"]:.2g}.

![throughput](throughput.png)
"""
    with open(os.path.join(out, "BENCHMARKS.md"), "w") as fh:
        fh.write(text)
    with open(os.path.join(out, "REPORT.md"), "w") as fh:
        fh.write(text.replace("# Benchmark: batched closed-loop throughput", "# Performance benchmark"))

    write_json(os.path.join(out, "bench.json"), res, default=str)
    q.write(out)
    print(f"wrote {out}/bench.json, quoted.json, BENCHMARKS.md, throughput.png")
