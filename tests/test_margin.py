"""``afsmc margin`` brackets the robustness margin where theory gives it (docs/margin.md).

* stability: the 2-mode loop loses stability at a_B* = 1 + A lam / k_max (k_max the stiffest modal stiffness, from
  core/model.modal_stiffness here, not from the margin code), so a box over a_B about 0.9 of half-range w has the
  margin (a_B* - 0.9) / w;
* performance: the AFSMC's settled error is e_theta2 = -(1 - a_B) B_2 / (A lam) (B_2 the gravity torque of joint
  2), so a bound c on max |e_theta2| over a settled window has the margin k* = (c / beta - (1 - a_B0)) / w in a_B,
  beta = max |B_2(z_d)| / (A lam) over the window;
* two factors, a_B and A: the stability boundary a_B = 1 + A lam / k_max is crossed first at the corner (a_B high,
  A low), at k* = (0.1 + A0 lam / k_max) / (w_B + w_A lam / k_max);
* two factors, a step force's height and start: the peak deflection over the metric window is largest for a step
  that starts inside the window, so the margin is set by an interior point (brute force over the start);

and refuses bad input before any compute, naming the key."""

from __future__ import annotations

import dataclasses
import json
import os

import jax
import numpy as np
import pytest
from helpers import MARGIN_TWO_FACTORS, synthetic_margin

from afsmc_jax.app import margin as cli
from afsmc_jax.core import model
from afsmc_jax.core.params import BoomParams

jax.config.update("jax_enable_x64", True)

P = BoomParams()
A0, LAM = 5.0e4, 100.0
AB_STAR = 1.0 + A0 * LAM / float(np.max(np.asarray(model.modal_stiffness(P))))


def _write(tmp_path, text: str) -> str:
    path = os.path.join(tmp_path, "m.toml")
    with open(path, "w") as fh:
        fh.write(text)
    return path


def _box(low: float, high: float, extra: str = "") -> str:
    return f"""
[sweep]
n = 4
[sample."estimate.a_B"]
dist = "uniform"
low = {low}
high = {high}
{extra}
"""


FAST = """
[margin]
samples = 8
certificate = 50
tolerance = 0.0005
gradient = false
"""


def _run(tmp_path, text, *specs, sets=()):
    out = os.path.join(tmp_path, "out")
    argv = ["--config", _write(tmp_path, text), "--out", out, "--quiet"]
    for s in specs:
        argv += ["--spec", s]
    for s in sets:
        argv += ["--set", s]
    rc = cli.main(argv)
    with open(os.path.join(out, "margin.json")) as fh:
        return rc, json.load(fh), out


@pytest.mark.slow  # ~22 s (two fused compiles); the search and its refusals run fast
def test_the_stability_margin_in_a_b_is_bracketed_within_1e_3(tmp_path):
    assert AB_STAR == pytest.approx(1.0045114, rel=1e-6)  # the paper's gains
    rc, m, out = _run(tmp_path, _box(0.85, 0.95, FAST), "stable")
    k_star = (AB_STAR - 0.9) / 0.05
    assert rc == 0 and not m["nominal_violated"]
    # both bounds within 1e-3 of k*. k_lo may sit just past it: "growing" is growth faster than GROWTH_THRESHOLD =
    # 0.25 1/s, which the loop reaches ~2e-5 past a_B* (0.7 1/s at +5e-5), i.e. 2e-4 of k* here
    assert abs(m["k_lo"] - k_star) <= 1e-3 * k_star and abs(m["k_hi"] - k_star) <= 1e-3 * k_star
    assert m["k_hi"] >= k_star, (m["k_lo"], k_star, m["k_hi"])
    c = m["critical"]
    assert c["point"]["estimate.a_B"] > AB_STAR and c["violates_fine"] == ["stable"]  # confirmed at dt / 4
    assert m["certificate"]["samples"] == 50 and m["certificate"]["k"] == m["k_lo"]
    assert m["certificate"]["violation_probability_bound"] == pytest.approx(np.log(20) / 50)
    for f in ("margin.md", "margin.png", "probes.csv"):
        assert os.path.getsize(os.path.join(out, f)) > 0
    with open(os.path.join(out, "margin.md")) as fh:
        assert f"{m['k_lo']:.6g} <= k* <= {m['k_hi']:.6g}" in fh.read()


def test_a_spec_violated_at_the_nominal_point_has_margin_0(tmp_path, capsys):
    rc, m, _ = _run(tmp_path, _box(0.6, 0.8, FAST), "max_e_theta2 <= 1e-6", sets=["sim.t_final=0.2"])
    assert rc == 0 and m["nominal_violated"] and m["k_lo"] == 0.0 and m["k_hi"] == 0.0
    assert "violated at the nominal point" in m["verdict"] and "margin is 0" in capsys.readouterr().err


@pytest.mark.slow
def test_performance_margin_of_the_settled_offset(tmp_path):
    from afsmc_jax.core.reference import paper_reference

    c, aB0, w = 0.0035, 0.7, 0.1
    text = _box(0.6, 0.8, "[sim]\ntransient = 9.0\n[margin]\nsamples = 8\ncertificate = 50\ntolerance = 0.0005\n"
                "starts = 2\niterations = 2\n")  # fmt: skip
    from afsmc_jax.studies.margin import search

    before = search._vg_forward._cache_size() + search._vg_reverse._cache_size()  # other tests compile their own
    rc, m, _ = _run(tmp_path, text, f"max_e_theta2 <= {c}")
    B2 = max(abs(float(model.potential_forces(P, paper_reference(t)[0])[1])) for t in np.linspace(9.0, 10.0, 101))
    k_star = (c / (B2 / (A0 * LAM)) - (1 - aB0)) / w
    # the formula is first order (it leaves out the offset's own effect on B_2 and the last of the transient):
    # the bracket (width <= 5e-4 relative) lies within 0.5 % of it
    assert rc == 0 and (m["k_hi"] - m["k_lo"]) <= 5e-4 * m["k_hi"]
    assert abs(m["k_hi"] - k_star) <= 5e-3 * k_star, (m["k_lo"], m["k_hi"], k_star)
    assert m["critical"]["point"]["estimate.a_B"] < aB0  # the low side: the larger offset
    assert m["budget"]["gradient_points"] > 0
    compiled = search._vg_forward._cache_size() + search._vg_reverse._cache_size() - before
    assert compiled == 1, compiled  # one compiled gradient for every k


@pytest.mark.slow
def test_two_factors_the_margin_is_set_by_a_corner(tmp_path):
    extra = '[sample."gains.A"]\ndist = "uniform"\nlow = 40000.0\nhigh = 60000.0\n' + FAST
    rc, m, _ = _run(tmp_path, _box(0.85, 0.95, extra), "stable")
    r = LAM / float(np.max(np.asarray(model.modal_stiffness(P))))
    k_star = (0.1 + A0 * r) / (0.05 + 1.0e4 * r)
    assert abs(m["k_lo"] - k_star) <= 1e-3 * k_star and k_star <= m["k_hi"] <= k_star * (1 + 1e-3), (m, k_star)
    u = m["critical"]["unit"]
    assert u["estimate.a_B"] == pytest.approx(1.0) and u["gains.A"] == pytest.approx(-1.0)  # the corner


def test_a_violation_that_does_not_hold_at_dt_over_4_is_numerical_and_bounds_nothing(tmp_path):
    """docs/margin.md: a violation counts only if it holds again at dt / dt_check. Synthetic metric (the forward runs
    replaced): a_B itself at dt, a_B - 0.07 at dt / 4, against the bound 0.72, so points with 0.72 < a_B <= 0.79
    violate at dt only (numerical) and the margin is set by a_B = 0.79: k* = (0.79 - 0.7) / 0.1 = 0.9 (the numerical
    violations nearer the centre are counted, not taken)."""
    m, _, _ = synthetic_margin(
        tmp_path,
        "max_e_theta2 <= 0.72",
        lambda x: {"max_e_theta2": x[:, 0]},
        lambda x: {"max_e_theta2": x[:, 0] - 0.07},
    )
    assert m.violation["point"]["estimate.a_B"] > 0.79 and m.violation["values_fine"]["max_e_theta2"] > 0.72
    assert 0.9 <= m.k_hi <= 0.9 * (1 + 0.011) and 0.9 * (1 - 0.011) <= m.k_lo <= 0.9, (m.k_lo, m.k_hi)
    assert sum(p.unconfirmed for p in m.probes) > 0  # the numerical ones were seen and counted
    assert all(p.violation is None for p in m.probes if p.k < 0.9)


def test_the_stable_spec_reads_the_sweeps_verdicts(tmp_path):
    """ "stable" is the sweep's verdicts (docs/margin.md): synthetic columns (the runs replaced) growing at 1 1/s
    with a deflection of 1e-3 m where a_B > 0.79, decaying elsewhere, settled everywhere: k* = 0.9, and the critical
    point violates "stable" by growth."""

    def cols(x):
        grow = x[:, 0] > 0.79
        n = len(x)
        q_end = {f"max_q_end_{q}": np.full(n, 1e-3) for q in ("q11", "q12", "q21", "q22")}
        return {"growth_rate_q": np.where(grow, 1.0, -1.0), **q_end, "t_reach_theta1": np.zeros(n),
                "t_reach_theta2": np.zeros(n)}  # fmt: skip

    m, _, _ = synthetic_margin(tmp_path, "stable", cols)
    assert 0.9 <= m.k_hi <= 0.9 * 1.011 and m.violation["point"]["estimate.a_B"] > 0.79
    assert m.violation["violates"] == ["stable"] and m.violation["status"] == "ok"  # a verdict, not a failure


def test_the_certificate_is_uniform_points_of_the_k_lo_box(tmp_path):
    """The certificate (docs/margin.md): N independent uniform points of the k_lo-box, none violating. Checked on the
    points run: N of them, every one inside the k_lo-box, and filling it (each coordinate's range near +-k_lo h)."""
    m, xs, _ = synthetic_margin(tmp_path, "max_e_theta2 <= 0.72", lambda x: {"max_e_theta2": x[:, 0]})
    n = m.certificate["samples"]
    cert = xs[-n:]  # the last points the search ran
    k = m.certificate["k"]
    y = (cert - [0.7, 0.9]) / [0.1, 0.1]
    assert np.all(np.abs(y) <= k * (1 + 1e-12))
    assert np.all(y.max(axis=0) > 0.8 * k) and np.all(y.min(axis=0) < -0.8 * k), (y.min(axis=0), y.max(axis=0), k)
    assert m.certificate["k"] == m.k_lo and n == 20


def test_the_ascent_finds_a_violation_the_corners_and_uniform_points_miss(tmp_path):
    """margin.gradient: at each k, projected gradient ascent of the metric over the k-box. A smooth bump J = exp(-r^2
    / 0.1^2) about (0.78, 0.93) against the bound 0.95 (the simulations replaced by J of the points): its violating
    disc (radius 0.1 sqrt(ln(1 / 0.95)) = 0.0226) first meets the k-box on the face a_B = 0.7 + 0.1 k at a_D = 0.93,
    an interior point of the face, at k* = (0.08 - 0.0226) / 0.1 = 0.574. No corner comes near it and uniform points
    hit its sliver rarely: the ascent must climb to it."""
    import jax.numpy as jnp

    def J(x):
        return jnp.exp(-((x[..., 0] - 0.78) ** 2 + (x[..., 1] - 0.93) ** 2) / 0.1**2)

    def cols(x):
        return {"max_e_theta2": np.asarray(J(jnp.asarray(x)))}

    k_star = (0.08 - 0.1 * np.sqrt(np.log(1 / 0.95))) / 0.1
    table = MARGIN_TWO_FACTORS.replace("gradient = false", "gradient = true\nstarts = 4\niterations = 30")
    m, _, _ = synthetic_margin(tmp_path, "max_e_theta2 <= 0.95", cols, loss=J, table=table)
    assert k_star <= m.k_hi <= k_star * 1.03, (m.k_hi, k_star)
    assert m.violation["unit"]["estimate.a_B"] == pytest.approx(1.0, abs=1e-6)  # on the face
    assert abs(m.violation["unit"]["estimate.a_D"]) < 0.8  # inside it
    assert m.budget["gradient_points"] > 0
    m_off, _, _ = synthetic_margin(tmp_path, "max_e_theta2 <= 0.95", cols)  # the same search without the ascent
    assert m_off.k_hi is None or m_off.k_hi > m.k_hi * 1.05, (m_off.k_hi, m.k_hi)  # here: none found up to k_max


INTERIOR = """
[sweep]
n = 4
[controller]
kind = "sta"
[sim]
t_final = 6.0
transient = 4.0
[disturbance]
kind = "step"
force = [0.0, 10000.0]
t_on = 5.0
[sample."disturbance.force[1]"]
dist = "uniform"
low = 0.0
high = 20000.0
[sample."disturbance.t_on"]
dist = "uniform"
low = 2.0
high = 8.0
[margin]
samples = 16
certificate = 50
tolerance = 0.001
"""


@pytest.mark.slow  # ~50 s (the search, then ~100 plain runs of the brute force)
def test_two_factors_the_margin_is_set_by_an_interior_point(tmp_path):
    """A step force F at the platform (y) from t_on, against super-twisting control, whose integral state removes the
    step's offset: the deflection q21 peaks after t_on and decays within ~0.5 s. The spec bounds peak |q21| over the
    metric window [4, 6] s, so a step counts in full only if it starts within the window: an earlier one has decayed
    by then, a later one never starts. The box's t_on range (5 +- 3 k) outgrows that plateau on both sides, so at
    the margin every corner holds (t_on at an end) and only points with t_on inside violate: the margin is set by an
    interior point of the k-box, which the search must find. The reference, without the margin code: plain forward
    runs of the loop over a grid of t_on, F*(t_on) = the least F with peak |q21| = c (interpolated between two
    forces), k* = (min F* - 10^4) / 10^4. Within the plateau peak |q21| varies by ~0.3 % (the ramp of the reference
    and the step's alignment with the time grid); t_on has no gradient (a switch), so the search finds the plateau by
    its uniform points and ascent starts, not its best point: the bracket lies within 1 % of the brute force."""
    import afsmc_jax as af

    c = 1.0e-3
    rc, m, _ = _run(tmp_path, INTERIOR, f"max_q_q21 <= {c}")
    assert rc == 0 and not m["nominal_violated"]
    crit = m["critical"]
    assert crit["unit"]["disturbance.force[1]"] == pytest.approx(1.0)  # F at its face
    t_on = crit["point"]["disturbance.t_on"]
    assert abs(crit["unit"]["disturbance.t_on"]) < 0.95 and 4.0 - 0.05 <= t_on <= 6.0  # t_on inside
    assert crit["violates_fine"] == [f"max_q_q21 <= {c}"]

    def peak(F, ton):
        cfg = af.load_config(None, ['controller.kind="sta"', "sim.t_final=6.0", "sim.transient=4.0",
                                    'disturbance.kind="step"', f"disturbance.force=[0.0, {F}]",
                                    f"disturbance.t_on={ton}"])  # fmt: skip
        return float(af.simulate(*af.build_run(cfg)).metrics.max_q[2])

    tons = np.linspace(3.8, 6.1, 47)
    fa, fb = 16000.0, 17200.0
    qa, qb = np.array([peak(fa, t) for t in tons]), np.array([peak(fb, t) for t in tons])
    f_star = fa + (c - qa) * (fb - fa) / np.maximum(qb - qa, 1e-30)
    f_star = np.where(qb - qa > 1e-6 * c, f_star, np.inf)  # outside the plateau F hardly moves the peak
    j = int(np.argmin(f_star))
    k_star = (f_star[j] - 1.0e4) / 1.0e4
    assert 4.0 - 0.05 <= tons[j] < 6.0 and 0.5 < k_star < 0.8, (tons[j], k_star)
    assert abs(m["k_hi"] - k_star) <= 1e-2 * k_star and abs(m["k_lo"] - k_star) <= 1e-2 * k_star, (m, k_star)
    # the corners of the k_hi-box hold: nothing at t_on = 5 - 3 k (decayed) or 5 + 3 k (after the run)
    k = m["k_hi"]
    for ton in (5.0 - 3.0 * k, 5.0 + 3.0 * k):
        assert peak(1.0e4 * (1 + k), ton) < 0.9 * c


@pytest.mark.parametrize(
    ("text", "specs", "sets", "key"),
    [
        (_box(0.85, 0.95), ["max_e_theta3 <= 0.01"], [], "max_e_theta2"),  # unknown metric: the close match
        (_box(0.85, 0.95), ["stable"], ["margin.tolerance=0.0"], "margin.tolerance"),
        (_box(0.85, 0.95), ["stable"], ["margin.tolerance=-1.0"], "margin.tolerance"),
        ('[sweep]\nn = 4\n[sample."estimate.a_B"]\ndist = "fixed"\nvalue = 0.9\n', ["stable"], [], "sample"),
        (_box(0.85, 0.95), [], [], "--spec"),
        (_box(0.85, 0.95), ["max_e_theta2 >= 0.01"], [], "--spec"),
        (_box(0.85, 0.95), ["max_e_theta2 <= abc"], [], "--spec"),
        (_box(0.85, 0.95), ["stable"], ["margin.k_max=0.0"], "margin.k_max"),
        (_box(0.85, 0.95), ["stable"], ["margin.bogus=1"], "margin.bogus"),
    ],
)
def test_bad_input_exits_2_naming_the_key_before_any_compute(tmp_path, capsys, text, specs, sets, key):
    out = os.path.join(tmp_path, "out")
    argv = ["--config", _write(tmp_path, text), "--out", out]
    for s in specs:
        argv += ["--spec", s]
    for s in sets:
        argv += ["--set", s]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert key in err and "Traceback" not in err, err
    assert not os.path.exists(out)


@pytest.mark.slow  # ~30 s (both gradient modes)
def test_the_ascents_gradient_in_the_k_box_is_the_finite_difference_of_its_metric(tmp_path):
    """What the margin's ascent climbs, in both gradient modes: J(u) over the unit cube of the k-box (k an argument,
    x = centre + k h (2u - 1)) is the spec's metric of a plain forward run at those physical points, and dJ/du is
    its central difference; at two k, one compiled function per mode for both."""
    import jax.numpy as jnp

    from afsmc_jax.studies.margin import load_margin, search

    extra = '[sim]\nt_final = 0.1\n[sample."estimate.a_D"]\ndist = "uniform"\nlow = 0.8\nhigh = 1.0\n'
    # rms u2 over 0.1 s moves with a_B and a_D (gravity compensation, inertia); max |e_theta2| would not (it is the
    # initial error 0.52 rad at every point)
    ms = load_margin(_write(tmp_path, _box(0.6, 0.8, extra + FAST)), specs=["rms_u_theta2 <= 1e9"])
    s = search.Search(ms, progress=None)
    obj = search.ascent_objective(ms.conditions[0], set(s._names()))  # FAST has the ascent off: built here
    u = jnp.array([[0.3, 0.7], [0.8, 0.2]])
    h = 1e-6
    for vg in (search._vg_forward, search._vg_reverse):
        before = vg._cache_size()  # other tests of the process compile their own
        for k in (0.5, 2.0):
            kj = jnp.asarray(k)
            J, _, g = vg(s.pb.setup, obj, s.kb, kj, u, s.pb.smap)
            x = np.asarray(search.physical(s.kb, k, u))
            np.testing.assert_allclose(x[:, 0], 0.7 + k * 0.1 * (2 * np.asarray(u[:, 0]) - 1), rtol=1e-12)
            ref = s.ev(x)["columns"]["rms_u_theta2"]
            np.testing.assert_allclose(J, ref, rtol=1e-9)
            assert abs(ref[0] - ref[1]) > 1e-3 * abs(ref[0])  # the two points differ: J depends on where it is taken
            for j in range(2):
                e = jnp.zeros_like(u).at[:, j].set(h)
                Jp = vg(s.pb.setup, obj, s.kb, kj, u + e, s.pb.smap)[0]
                Jm = vg(s.pb.setup, obj, s.kb, kj, u - e, s.pb.smap)[0]
                np.testing.assert_allclose(g[:, j], (Jp - Jm) / (2 * h), rtol=1e-4, atol=1e-12)
        assert vg._cache_size() == before + 1
    # the ascent stage (margin.gradient on): points of the k-box whose metric is at least their starts'
    from afsmc_jax.studies.worstcase.ascent import lhs_starts

    k = 1.5
    x = search.ascend_at(dataclasses.replace(ms, options={**ms.options, "starts": 2, "iterations": 3}), s.pb, obj,
                         s.kb, k, seed=0)  # fmt: skip
    assert x.shape == (2, 2) and np.all(search.radius(s.kb, x) <= k + 1e-9)
    x0 = np.asarray(search.physical(s.kb, k, lhs_starts(0, ms.box.names, 2)))
    got, start = s.ev(x)["columns"]["rms_u_theta2"], s.ev(x0)["columns"]["rms_u_theta2"]
    assert np.all(got >= start * (1 - 1e-12)) and np.any(got > start * (1 + 1e-6))
    s.objectives = [obj]  # the whole stage: corners, uniform points, then the ascent's points
    p = search.Search.probe(s, k)
    assert p.points == 4 + 8 + 4 and p.violation is None
