"""REPORT.md of ``experiments/modes.py`` from its results.json alone: the tables of each study and the conclusions,
each with the numbers that decide it. The numbers a sentence derives go through a
:class:`~afsmc_jax.runtime.quoted.Quoted` (quoted.json beside the report).
"""

from __future__ import annotations

from afsmc_jax.core.setup import SaveAt
from afsmc_jax.runtime.quoted import Quoted
from afsmc_jax.runtime.report import num, table

ACCURATE = 1e-2  # a step "holds" if the run holds and every error against the reference is within this


def _worst(r) -> float:
    return max(r["err_platform"], r["err_e_theta2"], r["err_max_q"])


def _accurate(r) -> bool:
    return r["status"] == 0 and _worst(r) <= ACCURATE


def _status(r) -> str:
    return "ok" if r["status"] == 0 else "failed"


def _pair(x, spec: str) -> str:
    """A pair of deflections [m] in mm: ``w1, w2``."""
    return f"{1e3 * x[0]:{spec}}, {1e3 * x[1]:{spec}}"


def write_report(d: dict, q=None) -> str:
    """The report from results.json; the numbers it derives go through ``q`` (a Quoted: quoted.json beside it)."""
    q = Quoted() if q is None else q
    a = d["args"]
    big = max(r["n"] for r in d["scenario"])
    ref = next(r for r in d["scenario"] if r["n"] == big)
    header = ["n", "ω_max [rad/s]", "RK4 limit on that mode [ms]", "closed loop's stable dt [ms]"]
    header += ["same, a_B = 0 [ms]", "2-mode controller [ms]", "predicted a_B*"]
    rows = [
        [t["n"], f"{t['omega_max']:.4g}", f"{1e3 * t['rk4_modal_limit']:.3g}", f"{1e3 * t['dt_stable']:.3g}"]
        + [f"{1e3 * t['dt_stable_aB0']:.3g}", f"{1e3 * t['dt_stable_2mode_controller']:.3g}", f"{t['aB_star']:.7f}"]
        for t in d["theory"]
    ]
    lines = [
        "# How many modes are enough",
        "",
        f"`python experiments/modes.py {' '.join(a['argv'])}` ({d['wall_s'] / 60:.0f} min on this machine). "
        "The paper's scenario (AFSMC at the paper's gains and estimates, RK4, float64) with n assumed modes per "
        "beam in the plant and, unless stated, in the controller.",
        "",
        "## Theory per n",
        "",
        *table(header, rows),
        "",
        "The closed loop's stable RK4 step (core/stability.py, linearised at the start) with the paper's estimates "
        "(a_B = 0.7), with no stiffness feed-forward (a_B = 0), and with the paper's 2-mode controller on this "
        "plant (the modes above 2 uncontrolled).",
    ]
    header = ["n", "dt [ms]", "status", "RMS platform error [m]", "RMS e_θ2 [rad]", "peak midspan w1, w2 [mm]"]
    header += ["final w1, w2 [mm]", f"u2 power above {q('chatter_cutoff_hz', SaveAt.chatter_cutoff, 'g')} Hz"]
    rows = [
        [r["n"], f"{1e3 * r['dt']:.3g}", _status(r), f"{r['rms_platform_norm']:.4g}", f"{r['rms_e_theta2']:.4g}"]
        + [_pair(r["peak_midspan"], ".4g"), _pair(r["final_midspan"], ".3g"), f"{r['hf_frac_u2']:.3g}"]
        for r in d["scenario"]
    ]
    lines += ["", f"## The paper's scenario with n modes (steady window t >= {a['window_start']} s)", ""]
    lines += [*table(header, rows), "", f"Relative difference from n = {big}:", ""]
    for r in d["scenario"]:
        if r["n"] == big:
            continue

        def rel(k, i=None, r=r):
            return abs((r[k] if i is None else r[k][i]) / (ref[k] if i is None else ref[k][i]) - 1)

        n = r["n"]
        lines.append(
            f"- n = {n}: platform {q(f'rel_diff_pct.n{n}.platform', 100 * rel('rms_platform_norm'), '.2g')} %, "
            f"e_θ2 {q(f'rel_diff_pct.n{n}.e_theta2', 100 * rel('rms_e_theta2'), '.2g')} %, "
            f"peak w2 {q(f'rel_diff_pct.n{n}.peak_w2', 100 * rel('peak_midspan', 1), '.2g')} %"
        )
    header = ["plant n", "controller n", "predicted a_B*", "measured", "error / margin", "grid step"]
    rows = [
        [b["n"], b["controller_modes"], f"{b['aB_star']:.7f}", num(b["measured"], ".7f", "–")]
        + [num(b["error_over_margin"], "+.3f", "–"), f"{b['resolution']:.2g}"]
        for b in d["boundary"]
    ]
    lines += ["", "## The a_B boundary, measured and predicted", "", *table(header, rows)]
    header = ["plant n", "actuated", "status", "RMS platform error [m]", "RMS e_θ2 [rad]", "peak w1, w2 [mm]"]
    header += ["final w1, w2 [mm]"]
    rows = [
        [r["n"], r["actuated"], _status(r), f"{r['rms_platform_norm']:.4g}", f"{r['rms_e_theta2']:.4g}"]
        + [_pair(r["peak_midspan"], ".4g"), _pair(r["final_midspan"], ".3g")]
        for r in d["spillover"]
    ]
    lines += ["", "## Spillover: the paper's 2-mode controller on plants with more modes", ""]
    lines += table(header, rows)
    if d.get("step"):
        header = ["plant n", "method", "dt [ms]", "linearised limit [ms]", "status", "RMS platform error"]
        header += ["max e_θ2", "max abs q (worst coordinate)", "wall [s]"]
        rows = [
            [st["n"], r["method"], f"{1e3 * r['dt']:.3g}", f"{1e3 * r['dt_estimate']:.3g}", _status(r)]
            + (
                [f"{r['err_platform']:.1e}", f"{r['err_e_theta2']:.1e}", f"{r['err_max_q']:.1e}"]
                if r["status"] == 0
                else ["–"] * 3
            )
            + [f"{r['wall_s']:.2f}"]
            for st in d["step"]
            for r in st["rows"]
        ]
        lines += [
            "",
            "## The step for spillover runs: RK4 against a split step",
            "",
            "The 2-mode controller on plants of more modes: the unmodelled modes are open-loop, so their stiffness "
            "sets RK4's step. `rk4_split` (Strang splitting: the unmodelled modes' undamped stiffness integrated "
            "exactly, the rest by RK4; order 2) against RK4 at its stable step; errors against RK4 at that step "
            "/ 8, over t >= the window start; wall time of a compiled call.",
            "",
            *table(header, rows),
        ]
    lines += ["", "## Which conclusions hold as n grows", "", *_conclusions(d, q)]
    return "\n".join(lines) + "\n"


def _conclusions(d: dict, q) -> list[str]:
    """Each conclusion of the paper or of the project, with the numbers above that decide it (from results.json)."""
    sc = {r["n"]: r for r in d["scenario"]}
    big = max(sc)
    ref = sc[big]
    th = {t["n"]: t for t in d["theory"]}
    own = {b["n"]: b for b in d["boundary"] if b["controller_modes"] == b["n"]}
    spill_b = [b for b in d["boundary"] if b["controller_modes"] == 2 and b["n"] != 2]
    out = []

    def rel(r, k, i=None):
        a, b = (r[k], ref[k]) if i is None else (r[k][i], ref[k][i])
        return abs(a / b - 1)

    if 2 in sc and big != 2:
        r2 = sc[2]
        worst = max(rel(r2, "rms_platform_norm"), rel(r2, "rms_e_theta2"), rel(r2, "peak_midspan", 1))
        out.append(
            f"- **Tracking and deflection (the paper's Figs. 2-5): hold.** Two modes against {big}: platform error "
            f"{100 * rel(r2, 'rms_platform_norm'):.2g} %, e_θ2 {100 * rel(r2, 'rms_e_theta2'):.2g} %, peak midspan "
            f"w2 {100 * rel(r2, 'peak_midspan', 1):.2g} % (largest {100 * worst:.2g} %). The higher modes carry "
            "little of the response to a smooth reference; the rigid motion and the first mode decide it."
        )
        hf = [r["hf_frac_u2"] for r in sc.values()]
        span = f"{min(hf):.2g}" if f"{min(hf):.2g}" == f"{max(hf):.2g}" else f"{min(hf):.2g} to {max(hf):.2g}"
        out.append(
            f"- **No chattering (the paper's claim for the AFSMC): holds.** u2's power above "
            f"{q('chatter_cutoff_hz', SaveAt.chatter_cutoff, 'g')} Hz is {span} of its "
            f"total for every n = {min(sc)} .. {big}: the stiffer modes added do not bring the switching back."
        )
    if len(own) > 1:
        errs = [abs(b["error_over_margin"]) for b in own.values() if b["error_over_margin"] is not None]
        margins = ", ".join(
            f"{q(f'margin_aB_star_minus_1.n{n}', b['aB_star'] - 1, '.2g')} (n = {n})" for n, b in sorted(own.items())
        )
        out.append(
            "- **The a_B boundary a_B* = 1 + A λ / k_max (the project's headline robustness result): the formula "
            f"holds at every n, its value does not.** Measured against predicted within {max(errs):.2g} of the "
            f"margin at every n (grid step included). The margin a_B* - 1 is {margins}: it falls as 1/n⁴ with the "
            "stiffest mode kept, for a controller that models every mode of the plant with the same per-axis gains. "
            "The number 1.0045 is a property of the 2-mode model, not of the beam."
        )
    if spill_b:
        b2 = own.get(2)
        rows = ", ".join(
            f"plant n = {b['n']}: {num(b['measured'], '.7f', '–')}" for b in sorted(spill_b, key=lambda b: b["n"])
        )
        ref2 = f" (2-mode plant: {num(b2['measured'], '.7f', '–')})" if b2 else ""
        out.append(
            "- **Spillover: the boundary belongs to the controller's model, not to the plant's truncation.** The "
            f"paper's 2-mode controller on plants with more modes turns unstable at {rows}{ref2}, the 2-mode "
            "prediction: the unmodelled modes get no feed-forward of the stiffness estimate, so their net stiffness "
            "stays their own k > 0. A reviewer's truncation question has two answers: with the paper's controller "
            "the boundary is real and stays; a controller that models more modes has a thinner one."
        )
    sp = {(r["n"], r["actuated"]): r for r in d["spillover"]}
    pairs = [(n, sp[(n, "all")], sp[(n, "joints")]) for n in sorted({k[0] for k in sp}) if (n, "all") in sp]
    pairs = [(n, a, j) for n, a, j in pairs if j is not None]
    if pairs:
        rows = "; ".join(
            f"plant n = {n}: peak w2 {1e3 * a['peak_midspan'][1]:.3g} against {1e3 * j['peak_midspan'][1]:.3g} mm, "
            f"final {1e3 * a['final_midspan'][1]:.2g} against {1e3 * j['final_midspan'][1]:.2g} mm, platform error "
            f"{a['rms_platform_norm']:.4g} against {j['rms_platform_norm']:.4g} m"
            for n, a, j in pairs
        )
        lower = all(j["peak_midspan"][1] < a["peak_midspan"][1] for _, a, j in pairs)
        out.append(
            "- **Actuating the beams' modal axes (the paper's u on q) against the joints only, 2-mode controller:** "
            f"{rows} (all axes against joints only). "
            + (
                "The modal inputs are not what keeps the beams still: with the paper's estimates they leave the "
                "larger deflection, at every n, for the same tracking."
                if lower
                else "The modal inputs lower the deflection."
            )
        )
    bad = [n for n, t in sorted(th.items()) if t["dt_stable"] < 1e-3]
    ok = [n for n, t in sorted(th.items()) if t["dt_stable"] >= 1e-3]
    t_big = th[max(th)]
    held = f"holds for the closed loop up to n = {max(ok)}" if ok else "holds at no n"
    head = f"{held}, not from n = {min(bad)}" if bad else f"{held} (every n here)"
    out.append(
        f"- **The paper's step, dt = 1 ms: {head}.** The closed loop's stable RK4 step "
        "is larger than the RK4 limit of the stiffest mode alone because the controller's feed-forward cancels a_B "
        "of the elastic stiffness: without it (a_B = 0) the step falls to that limit "
        f"({1e3 * t_big['dt_stable_aB0']:.3g} against {1e3 * t_big['rk4_modal_limit']:.3g} ms at n = {t_big['n']}), "
        "and so does it with the 2-mode controller, whose unmodelled modes are open-loop "
        f"({1e3 * t_big['dt_stable_2mode_controller']:.3g} ms). Either way it falls about as 1/n², so runs with "
        "more modes need the smaller steps used here (the split step below is the measured alternative)."
    )
    for st in d.get("step") or []:
        rk = st["rows"][0]
        split = st["rows"][1:]
        good = [r for r in split if _accurate(r)]
        off = [r for r in split if r["status"] == 0 and not _accurate(r)]
        failed = [r for r in split if r["status"] != 0]
        best = max(good, key=lambda r: r["dt"]) if good else None
        out.append(
            f"- **The split step, plant n = {st['n']} under the 2-mode controller:** RK4 at {1e3 * rk['dt']:.3g} ms "
            + (f"(platform error off by {rk['err_platform']:.1e}); " if rk["status"] == 0 else "failed; ")
            + (
                f"rk4_split was accurate (every error within {ACCURATE:.0%} of the reference) up to "
                f"{1e3 * best['dt']:.3g} ms ({best['dt'] / rk['dt']:.2g}x RK4's step; largest error {_worst(best):.1e})"
                if best
                else f"rk4_split was accurate (within {ACCURATE:.0%}) at none of the steps tried"
            )
            + (
                "; it ran but was off at "
                + ", ".join(f"{1e3 * r['dt']:.3g} ms (largest error {_worst(r):.1e})" for r in off)
                if off
                else ""
            )
            + ("; it failed at " + ", ".join(f"{1e3 * r['dt']:.3g}" for r in failed) + " ms" if failed else "")
            + (
                ". The exact rotation removes the modes' own stiffness, but beyond about twice RK4's step the "
                "splitting loses either stability or accuracy (splittings of fast oscillations resonate once omega dt "
                "passes about pi), so RK4 at the stable step stays the scheme of the config."
                if failed or off
                else ". It was accurate at every step tried."
            )
        )
    return out
