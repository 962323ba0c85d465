"""REPORT.md of ``experiments/ablations.py`` from its results.json alone, and its figure (fuzzy_gamma.png).

Every number of the text is read from the data; the ones a sentence derives (a relative difference, a ratio) go
through a :class:`~afsmc_jax.runtime.quoted.Quoted`, written as quoted.json beside the report.
"""

from __future__ import annotations

import json

import numpy as np

from afsmc_jax.core.solution import STATUS_NAMES
from afsmc_jax.runtime.quoted import Quoted
from afsmc_jax.runtime.report import figure, num, table
from afsmc_jax.studies.ablations import LEVEL, LIMITS, N_BOOT, NAMES, TERMS


def _ci(d, spec=".3g") -> str:
    """A median with its interval: ``m [lo, hi]``; the median alone for a single sample; "n/a" for none."""
    if d is None:
        return "n/a"
    if d["lo"] is None:
        return num(d["median"], spec)
    return f"{num(d['median'], spec)} [{num(d['lo'], spec)}, {num(d['hi'], spec)}]"


def _row(study: dict, kind: str, **match) -> dict:
    """The row of ``study`` for controller ``kind`` whose entries equal ``match``."""
    for r in study["rows"]:
        if r["controller"] == kind and all(r.get(k) == v for k, v in match.items()):
            return r
    raise KeyError((kind, match))


def write_report(res: dict, q=None) -> str:
    """The report from results.json alone; the numbers it derives for its sentences go through ``q`` (a Quoted,
    written as quoted.json beside the report)."""
    fz, nz, lm, sd = res["fuzzy"], res["noise"], res["limit"], res["seeds"]

    q = Quoted() if q is None else q

    L = []
    L.append("# Ablations and controls\n")
    L.append(
        f"Rerun: `python experiments/ablations.py` (code: `experiments/ablations.py`; every number below is read from "
        f"`results.json` by the script that writes this report; configs in `config.json`, versions and commit in "
        f"`versions.json`). The paper's scenario (Section IV), RK4, dt = 1 ms, float64. Steady window: t >= "
        f"{fz['window']:g} s, after the reaching phase (the AFSMC's |s2| stays within its 0.5 layer from "
        f"{num(_row(fz, 'afsmc', gamma=1.0)['t_reach_theta2'], '.2f')} s). Every metric is an in-scan reduction "
        f"over every step of the window; shares of the fuzzy term from u and k recorded at every step. Total wall time "
        f"{res['wall_s']:.0f} s.\n"
    )
    # 1
    L.append("## 1. The fuzzy term's contribution\n")
    L.append(
        f"{fz['t_final']:g} s runs. gamma = 0 keeps theta_k = 0, hence k = 0: the AFSMC without its fuzzy term, i.e. "
        "the equivalent control plus -A s. share k2 = rms(k2) / rms(u2) over the phase named.\n"
    )
    header = ["controller", "gamma", "status", "t_reach theta2 [s]", "RMS e_theta2 [rad]", "max e_theta2 [rad]"]
    header += ["RMS platform err [m]", "TV(u2) [N m/s]", "u2 power > 20 Hz", "share k2 reaching", "share k2 steady"]
    cols = [("t_reach_theta2", ".3f"), ("rms_e_theta2", ".3g"), ("max_e_theta2", ".3g"), ("rms_platform_norm", ".3g")]
    cols += [("tv_u2_per_s", ".3g"), ("hf_frac_u2", ".2g"), ("share_k2_reaching", ".2g"), ("share_k2_steady", ".2g")]
    rows = [
        [NAMES[r["controller"]], num(r["gamma"], "g") if r["gamma"] is not None else "-", STATUS_NAMES[r["status"]]]
        + [format(r[k], spec) for k, spec in cols]
        for r in fz["rows"]
    ]
    L += table(header, rows)
    p, z0, smcsat = _row(fz, "afsmc", gamma=1.0), _row(fz, "afsmc", gamma=0.0), _row(fz, "smc_sat")
    rel_fuzzy = (p["rms_e_theta2"] - z0["rms_e_theta2"]) / z0["rms_e_theta2"]
    L.append(
        f"\n**Reading.** At the paper's gamma = 1 the fuzzy term is {100 * p['share_k2_whole']:.2g} % of u2 over the "
        f"run ({100 * p['share_k2_reaching']:.2g} % in reaching, {100 * p['share_k2_steady']:.2g} % in the steady "
        f"window). Without it (gamma = 0) the steady RMS e_theta2 is {z0['rms_e_theta2']:.4g} rad against "
        f"{p['rms_e_theta2']:.4g} rad with it (a relative difference of "
        f"{q('fuzzy_rel_diff_rms_e_theta2_gamma1_vs_0', rel_fuzzy, '+.1e')}), "
        f"and the boundary-layer SMC reaches {smcsat['rms_e_theta2']:.3g} rad. So at the paper's gains the tracking "
        "and the absence of chattering are the work of the equivalent control and -A s; the fuzzy term starts to "
        "matter only when gamma is raised by decades (table), as the adaptive gain then integrates the steady "
        "offset of s that the gravity error a_B = 0.7 leaves.\n"
    )
    # 2
    L.append("## 2. Chattering under sensor noise and a 1 kHz digital implementation\n")
    L.append(
        f"{nz['t_final']:g} s runs, window t >= {nz['window']:g} s. Noise (the `sensors` setting of "
        f"docs/realism.md): {', '.join(nz['noise'])}. Noisy cases: medians over the noise seeds that stayed ok, "
        f"with {q('interval_level_pct', 100 * LEVEL, 'g')} % order-statistic intervals in brackets. std(u2) is the "
        "standard deviation of u2 over the window "
        "(running variance in the scan).\n"
    )
    header = ["controller", "condition", "seeds ok", "RMS e_theta2 [rad]", "TV(u2) [N m/s]", "u2 power > 20 Hz"]
    header += ["std(u2) [N m]"]
    rows = [
        [NAMES[r["controller"]], r["condition"], f"{r['n_ok']}/{r['n_seeds']}", _ci(r["rms_e_theta2"])]
        + [_ci(r["tv_u2_per_s"]), _ci(r["hf_frac_u2"], ".2g"), _ci(r["std_u2"])]
        for r in nz["rows"]
    ]
    L += table(header, rows)
    L.append(
        "\n**The noise's path through the control law.** The Jacobian of each term of u2 with respect to the "
        "measured (z, zdot), at the state the noiseless run reaches at "
        f"{next(iter(nz['paths'].values()))['state_time']:g} s, times the noise's standard deviation (the terms sum to "
        "the library's control law to the relative error given):\n"
    )
    rows = []
    for kind, pth in nz["paths"].items():
        vals = [f"{pth['std_u2_per_term'][t]:.3g}" for t in TERMS]
        lin = f"{pth['std_u2_linear_total']:.3g}" if pth["linearisable"] else "(sign: not linearisable)"
        rows.append([NAMES[kind], *vals, lin, num(pth.get("std_u2_measured_rise"), ".3g"), f"{pth['closure_rel']:.1e}"])
    header = ["controller", *(f"std via {t} [N m]" for t in TERMS), "linear total", "measured rise", "closure"]
    L += table(header, rows)
    pa = nz["paths"]["afsmc"]["std_u2_per_term_by_input"]
    L.append(
        f"\n**Reading.** For the AFSMC the rate noise enters mainly through D_hat zddot_r = -a_D D lam edot + ...: "
        f"{pa['D_hat zddot_r']['via zdot']:.3g} N m (a_D D22 lam sigma_zdot) against "
        f"{pa['-A s']['via zdot']:.3g} N m through -A s (A sigma_zdot; the angle noise adds "
        f"{pa['-A s']['via z']:.3g} N m there, A lam sigma_z) and "
        f"{nz['paths']['afsmc']['std_u2_per_term']['-k']:.3g} N m through the fuzzy term (the table's -k column), "
        "so the noise-driven chattering is "
        "the equivalent control's, not the switching term's. Every smooth controller shares that path; the SMC-sat "
        "adds K / phi times the noise in s while inside its layer, and the SMC-sign switches on the noise. "
        "The measured rise of std(u2) with the noise is the closed loop's, not just the direct feed-through, so it "
        "need not equal the linear total; it is of the same size where the table shows it.\n"
    )
    # 3
    L.append("## 3. The reaching torque under a torque limit\n")
    peak_over_gravity = _row(lm, "afsmc", limit_u2=None)["peak_u2"] / lm["gravity_torque_u2_at_start"]
    L.append(
        f"{lm['t_final']:g} s runs. The paper's u2 peaks at {_row(lm, 'afsmc', limit_u2=None)['peak_u2']:.3g} N m at "
        f"the start; the gravity torque on axis 2 there is {lm['gravity_torque_u2_at_start']:.3g} N m "
        f"({q('peak_u2_over_gravity', peak_over_gravity, '.0f')}x). "
        "Ideal actuators "
        "saturated at |u2| <= L, |u1| <= 2 L (the modal forces unlimited). peak |q| is over the whole run (in-scan); "
        "sat time = time u2 sits on its limit.\n"
    )
    header = ["controller", "L [N m]", "status", "t_reach theta2 [s]", "sat time [s]", "peak \\|q\\| [m]"]
    header += ["RMS e_theta2 [rad]", "max e_theta2 [rad]", "TV(u2) [N m/s]", "u2 power > 20 Hz"]
    cols = [("t_reach_theta2", ".3f"), ("sat_time_s", ".3f"), ("peak_q_whole", ".3g"), ("rms_e_theta2", ".3g")]
    cols += [("max_e_theta2", ".3g"), ("tv_u2_per_s", ".3g"), ("hf_frac_u2", ".2g")]
    rows = [
        [NAMES[r["controller"]], num(r["limit_u2"], ".3g") if r["limit_u2"] else "none", STATUS_NAMES[r["status"]]]
        + [format(r[k], spec) for k, spec in cols]
        for r in lm["rows"]
    ]
    L += table(header, rows)
    a_inf, a_low = _row(lm, "afsmc", limit_u2=None), _row(lm, "afsmc", limit_u2=LIMITS[-1])
    L.append(
        f"\n**Reading.** With |u2| <= {LIMITS[-1]:.3g} N m the AFSMC's reaching phase lasts "
        f"{a_low['t_reach_theta2']:.2f} s instead of {a_inf['t_reach_theta2']:.2f} s and the peak deflection is "
        f"{a_low['peak_q_whole']:.3g} m instead of {a_inf['peak_q_whole']:.3g} m (u2 sits on its limit for "
        f"{a_low['sat_time_s']:.2f} s). Over the steady window the RMS e_theta2 is {a_low['rms_e_theta2']:.3g} rad "
        f"against {a_inf['rms_e_theta2']:.3g} rad without a limit, and the chattering index "
        f"{a_low['hf_frac_u2']:.2g} against {a_inf['hf_frac_u2']:.2g}. The paper's "
        f"{q('peak_u2_over_gravity', peak_over_gravity, '.0f')}x-gravity reaching "
        "torque is not needed for its "
        f"tracking: a limit of {LIMITS[-1] / lm['gravity_torque_u2_at_start']:.2g}x the gravity torque costs little "
        "once the loop has reached the surface. "
        + (
            "Every run in the table stays ok."
            if all(r["status"] == 0 for r in lm["rows"])
            else "Not every run stays ok: see the status column."
        )
        + "\n"
    )
    # 4
    L.append("## 4. Several seeds: intervals on medians and quantiles\n")
    L.append(
        f"{sd['n_per_seed']} samples per seed, seeds {sd['seeds']}, box {json.dumps(sd['box'])} (uniform), "
        f"{sd['t_final']:g} s runs, window t >= {fz['window']:g} s; statistics over the samples that stayed ok, each "
        f"with a {q('interval_level_pct', 100 * LEVEL, 'g')} % bootstrap interval "
        f"({q('bootstrap_resamples', N_BOOT, 'g')} "
        "resamples).\n"
    )
    keys = ("max_e_theta2", "rms_platform_norm", "tv_u2_per_s", "residual_q")
    rows = []
    for r in sd["rows"]:
        cells = [f"{r[k]['median'][0]:.3g} [{r[k]['median'][1]:.3g}, {r[k]['median'][2]:.3g}]" for k in keys]
        cells += [f"{r[k]['q90'][0]:.3g} [{r[k]['q90'][1]:.3g}, {r[k]['q90'][2]:.3g}]" for k in keys]
        rows.append([NAMES[r["controller"]], r["seed"], f"{r['n_ok']}/{r['n']}", *cells])
    header = ["controller", "seed", "ok", *(f"median {k}" for k in keys), *(f"q90 {k}" for k in keys)]
    L += table(header, rows)
    bad = [k for k, v in sd["all_intervals_overlap"].items() if not v]
    L.append(
        "\n**Reading.** "
        + (
            "Every seed's interval overlaps every other's for every metric and statistic: the conclusions do not hang "
            "on a seed at this sample size."
            if not bad
            else f"The seeds' intervals do not all overlap for: {', '.join(bad)} (the rest do)."
        )
        + "\n"
    )
    return "\n".join(L) + "\n"


def plot_fuzzy(path: str, res: dict) -> None:
    """The AFSMC's steady RMS e_theta2 and the fuzzy term's share of u2 against gamma (fuzzy_gamma.png)."""
    fz = res["fuzzy"]
    rows = [r for r in fz["rows"] if r["controller"] == "afsmc"]
    g = np.array([max(r["gamma"], 1e-4) for r in rows])
    with figure(path, 1, 2, figsize=(10, 3.8), dpi=120) as (fig, ax):
        ax[0].semilogx(g, [r["rms_e_theta2"] for r in rows], "o-", label="AFSMC")
        ax[0].axhline(_row(fz, "smc_sat")["rms_e_theta2"], color="C1", ls="--", label="SMC (boundary layer)")
        ax[0].set(xlabel="gamma (gamma = 0 drawn at 1e-4)", ylabel="steady RMS e_theta2 [rad]")
        ax[0].legend(fontsize=8)
        ax[1].loglog(g, [max(r["share_k2_steady"], 1e-12) for r in rows], "o-", label="steady window")
        ax[1].loglog(g, [max(r["share_k2_reaching"], 1e-12) for r in rows], "s-", label="reaching phase")
        ax[1].set(xlabel="gamma (gamma = 0 drawn at 1e-4)", ylabel="rms(k2) / rms(u2) [-]")
        ax[1].legend(fontsize=8)
        for a in ax:
            a.grid(alpha=0.3)
