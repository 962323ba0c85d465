"""Mutation testing of the physics and control core: does a chosen test selection catch plausible bugs?

Each mutant is one named textual change to one file of ``afsmc_jax/core/`` (a flipped sign, a wrong constant, a
missing term, a wrong integrator stage, ...). For each, the package is copied to a temporary directory, the change
is applied to the COPY (the real files are never touched), and the test selection runs against the copy
(``PYTHONPATH`` and the working directory point at it, so ``import afsmc_jax`` finds the mutant first). A mutant is
*killed* when the selection fails and *survives* when it passes. The score is killed / all.

    .venv/bin/python tools/mutate.py                      # every mutant, the default test selection
    .venv/bin/python tools/mutate.py --list               # the mutants
    .venv/bin/python tools/mutate.py adaptive_law_sign rk4_stage --tests tests/test_lyapunov.py

Not part of CI (it reruns the selection once per mutant). docs/testing.md has the last score, its command and time.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from typing import NamedTuple

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# The fast selection the mutants are judged by: the fuzzy basis's textbook check and the physics and behaviour tests
# of issue #17 (about 50 s when nothing fails; -x stops a killed mutant at its first failure).
DEFAULT_TESTS = [
    "tests/test_fuzzy.py",
    "tests/test_lyapunov.py",
    "tests/test_convergence_order.py",
    "tests/test_controller_properties.py",
    "tests/test_option_behaviour.py",
    # the paper's loop runs the fused step by default (sim.kernel = "auto"): the closed-loop tests above see the
    # native kernel, and this one holds the XLA loop's step (model.py, controllers.py, fuzzy.py, integrators.py) to it
    "tests/test_fused.py",
]


class Mutant(NamedTuple):
    name: str
    path: str  # relative to afsmc_jax/
    old: str  # must occur exactly once in the file
    new: str
    why: str
    tests: tuple[str, ...] = ()  # its own selection (modules beyond the core loop), else --tests / DEFAULT_TESTS


MUTANTS = [
    Mutant(
        "adaptive_law_sign",
        "core/controllers.py",
        "return k, gains.gamma[:, None] * s[:, None] * xi",
        "return k, -gains.gamma[:, None] * s[:, None] * xi",
        "theta' = -gamma s xi",
    ),
    Mutant(
        "modal_stiffness_n2",
        "core/model.py",
        "            8 * p.EI1 * pi4 / p.l1**3,",
        "            2 * p.EI1 * pi4 / p.l1**3,",
        "K12 scaled with n^2 instead of n^4",
    ),
    Mutant(
        "rk4_stage",
        "core/integrators.py",
        "k4, _ = f(t + dt, _axpy(x, dt, k3))",
        "k4, _ = f(t + dt, _axpy(x, dt, k2))",
        "RK4's last stage from k2 (order 3)",
    ),
    Mutant(
        "rk4_weights",
        "core/integrators.py",
        "dt / 6 * (a + 2 * b + 2 * c + d)",
        "dt / 6 * (a + 2 * b + c + 2 * d)",
        "RK4 weights 1, 2, 1, 2",
    ),
    Mutant(
        "printed_C_as_consistent",
        "core/model.py",
        'if variant == "paper":\n        # The printed C',
        'if variant in ("paper", "consistent"):\n        # The printed C',
        "the consistent variant uses the printed C",
    ),
    Mutant(
        "christoffel_dh_sign",
        "core/model.py",
        "dh = -2 * p.m2 * p.l1 / _PI * s  # d hc / d phi",
        "dh = 2 * p.m2 * p.l1 / _PI * s  # d hc / d phi",
        "consistent C: wrong sign of d hc / d phi",
    ),
    Mutant(
        "equivalent_control_no_C",
        "core/controllers.py",
        "est.a_C * Cv + est.a_B * B",
        "0.0 * Cv + est.a_B * B",
        "C_hat zdot_r missing from the equivalent control",
    ),
    Mutant(
        "equivalent_control_no_aD",
        "core/controllers.py",
        "return est.a_D * Dz + est.a_C * Cv + est.a_B * B",
        "return Dz + est.a_C * Cv + est.a_B * B",
        "D_hat = D instead of a_D D",
    ),
    Mutant(
        "fuzzy_not_normalised",
        "core/fuzzy.py",
        "return mu / jnp.sum(mu, axis=1, keepdims=True)",
        "return mu",
        "xi not normalised",
    ),
    Mutant(
        "fuzzy_abs_not_square",
        "core/fuzzy.py",
        "logits = -jnp.square((sc - centers) / widths)",
        "logits = -jnp.abs((sc - centers) / widths)",
        "Laplace instead of Gaussian sets",
    ),
    Mutant(
        "smc_sign_flipped",
        "core/controllers.py",
        "return gains.K * jnp.sign(s), jnp.zeros_like(theta)",
        "return -gains.K * jnp.sign(s), jnp.zeros_like(theta)",
        "k = -K sgn(s)",
    ),
    Mutant(
        "smc_sat_layer",
        "core/controllers.py",
        "jnp.clip(s / gains.phi, -1.0, 1.0)",
        "jnp.clip(s * gains.phi, -1.0, 1.0)",
        "sat(s phi) instead of sat(s / phi)",
    ),
    Mutant(
        "fsmc_unscaled",
        "core/controllers.py",
        "theta_fixed = gains.K[:, None] * gains.centers / scale",
        "theta_fixed = gains.K[:, None] * gains.centers",
        "fixed fuzzy consequents not scaled to K",
    ),
    Mutant(
        "full_sag_sign",
        "core/model.py",
        "bq = bq + 2 / _PI * p.g * jnp.stack",
        "bq = bq - 2 / _PI * p.g * jnp.stack",
        "gravity on the deflections with the wrong sign",
    ),
    Mutant(
        "leakage_sign",
        "core/controllers.py",
        "theta_dot = theta_dot - opts.sigma[:, None] * theta",
        "theta_dot = theta_dot + opts.sigma[:, None] * theta",
        "sigma-modification with the wrong sign",
    ),
    Mutant(
        "deadzone_inverted",
        "core/controllers.py",
        "(jnp.abs(s) < opts.deadzone)[:, None]",
        "(jnp.abs(s) > opts.deadzone)[:, None]",
        "adaptation only inside the dead zone",
    ),
    Mutant(
        "projection_rate_inward",
        "core/controllers.py",
        "out = ((theta >= tmax) & (theta_dot > 0))",
        "out = ((theta >= tmax) & (theta_dot < 0))",
        "projection removes the inward rate on the upper face",
    ),
    Mutant(
        "qdot_feedback_sign",
        "core/controllers.py",
        "fb = opts.qdot_gain * est.a_D * dynamics.joint_coupling(",
        "fb = -opts.qdot_gain * est.a_D * dynamics.joint_coupling(",
        "deflection-rate feedback with the wrong sign",
    ),
    Mutant(
        "payload_time_ignored",
        "core/realism.py",
        "jnp.where(t >= r.payload_time, r.payload_step, 0.0)",
        "jnp.where(t >= 0.0, r.payload_step, 0.0)",
        "payload on from t = 0",
    ),
    Mutant(
        "step_disturbance_always_on",
        "core/disturbance.py",
        "return jnp.where(on, dp.force, 0.0)",
        "return dp.force",
        "step disturbance on from t = 0",
    ),
    Mutant(
        "noise_std_swapped",
        "core/options.py",
        "return z + sp.noise_z * n[0], zdot + sp.noise_zdot * n[1], n",
        "return z + sp.noise_zdot * n[0], zdot + sp.noise_z * n[1], n",
        "noise std of z and zdot swapped",
    ),
    Mutant(
        "step_estimate_ignores_options",
        "core/stability.py",
        "    J = closed_loop_jacobian(setup, sc)\n",
        "    J = closed_loop_jacobian(type(setup)(**{**setup.__dict__, 'realism': type(setup.realism)()}), sc)\n",
        "the step-size estimate linearises the loop without its options (lag)",
    ),
    Mutant(
        "no_freeze_on_failure",
        "core/simulate.py",
        "    keep = status == STATUS_OK\n",
        "    keep = status >= 0\n",
        "a failed sample is not frozen",
    ),
    Mutant(
        "theta_not_projected_after_step",
        "core/simulate.py",
        "return (z1, zd1, lp.project(th1)), ode1, opt.update(state, i), out, held",
        "return (z1, zd1, th1), ode1, opt.update(state, i), out, held",
        "the projection's clip after each step is missing",
    ),
    # beyond the core loop: the n-mode model, the split step, the metrics, the sampling transforms, the objective
    Mutant(
        "nmode_stiffness_j2",
        "core/nmode.py",
        "    j4 = _j(n) ** 4 * _PI**4\n",
        "    j4 = _j(n) ** 2 * _PI**4\n",
        "the n-mode stiffness K_ij grows as j^2 instead of j^4",
        ("tests/test_nmode.py",),
    ),
    Mutant(
        "nmode_schur_sign",
        "core/nmode.py",
        "    s01 = g12 - iM2 * jnp.sum(hc * a2, axis=0)\n",
        "    s01 = g12 + iM2 * jnp.sum(hc * a2, axis=0)\n",
        "a sign of the Schur complement's off-diagonal entry",
        ("tests/test_nmode.py",),
    ),
    Mutant(
        "spillover_u_on_every_mode",
        "core/controllers.py",
        "        return out._replace(u=jnp.zeros_like(z).at[idx].set(out.u))\n",
        "        return out._replace(u=jnp.zeros_like(z).at[idx].set(out.u).at[idx[-1] + 1 :].add(1.0))\n",
        "the unmodelled modes of a spillover run get an input",
        ("tests/test_nmode_loop.py",),
    ),
    Mutant(
        "split_rotation_sign",
        "core/simulate.py",
        "        zdot = zdot.at[idx].set(c * v - w * s_ * q)\n",
        "        zdot = zdot.at[idx].set(c * v + w * s_ * q)\n",
        "the split step's exact flow rotates the wrong way",
        ("tests/test_nmode_loop.py",),
    ),
    Mutant(
        "rms_platform_no_sqrt",
        "core/metrics.py",
        '        "rms_platform_norm": np.sqrt(np.sum(np.asarray(met.sum_pe2), axis=-1) / n),\n',
        '        "rms_platform_norm": np.sum(np.asarray(met.sum_pe2), axis=-1) / n,\n',
        "the RMS platform error is a mean square",
        ("tests/test_metrics.py",),
    ),
    Mutant(
        "log_uniform_linear",
        "studies/sampling/design.py",
        "        return np.exp(lo + (hi - lo) * u)\n",
        "        return np.exp(lo) + (np.exp(hi) - np.exp(lo)) * u\n",
        "log-uniform draws uniform in the value, not in its log",
        ("tests/test_sampling.py",),
    ),
    Mutant(
        "failure_cost_sign",
        "studies/objective.py",
        "    return obj.penalty * (1.0 + (t_final - tf) / t_final)\n",
        "    return obj.penalty * (1.0 - (t_final - tf) / t_final)\n",
        "an earlier failure costs less, not more",
        ("tests/test_tune.py::test_failed_samples_never_give_nan_gradients",),
    ),
    Mutant(
        "coriolis_rows_swapped",
        "core/model.py",
        "        zdot, v = _rows(zdot), _rows(v)\n",
        "        zdot, v = _rows(v), _rows(zdot)\n",
        "C(z, v) zdot for C(z, zdot) v (the rows split once per function)",
        ("tests/test_model.py",),
    ),
    Mutant(
        "checkpoint_budget_flipped",
        "core/simulate.py",
        "    if setup.n_steps * step_state_bytes(setup, sc) * samples <= budget:\n",
        "    if setup.n_steps * step_state_bytes(setup, sc) * samples > budget:\n",
        "auto checkpointing stores every step exactly when it does not fit",
        ("tests/test_tune.py::test_auto_mode_and_checkpoint_are_chosen_by_cost",),
    ),
    Mutant(
        "forward_max_strict",
        "studies/tune/spec.py",
        '        opts["mode"] = "forward" if n_raw <= forward_max_tangents(setup, sc0) else "reverse"\n',
        '        opts["mode"] = "forward" if n_raw < forward_max_tangents(setup, sc0) else "reverse"\n',
        "mode auto takes reverse mode at the crossover itself",
        ("tests/test_tune.py::test_auto_mode_and_checkpoint_are_chosen_by_cost",),
    ),
    # the fused step (native/): its constants built in JAX, its C++ right-hand side, its RK4 stages and tile edges
    Mutant(
        "fused_damping_factor",
        "native/fused.py",
        "damping = 2 * p.zeta * omega * M",
        "damping = p.zeta * omega * M",
        "c_n = 2 zeta_n omega_n M_n (+ Rayleigh) in the kernel's constants",
        ("tests/test_fused.py",),
    ),
    Mutant(
        "fused_plant_as_model",
        "native/fused.py",
        "q, e = sc.model, sc.estimate",
        "q, e = sc.plant, sc.estimate",
        "the controller's constants come from its model, not from the plant",
        ("tests/test_fused.py",),
    ),
    Mutant(
        "kernel_coriolis_sign",
        "native/closed_loop.h",
        "r1 = r1 + ((p[PKC] * w0 + h * w4) * w0) * sn;",
        "r1 = r1 - ((p[PKC] * w0 + h * w4) * w0) * sn;",
        "C(z, zdot) zdot, row 1: + (kc w0 + h w4) w0 sin(phi)",
        ("tests/test_fused.py", "tests/test_simd_peer.py"),
    ),
    Mutant(
        "kernel_stage4_time",
        "native/fused_step.cpp",
        "rhs<T, V>(rate * t_end, xs, p, g, k, aux, false);",
        "rhs<T, V>(rate * t_half, xs, p, g, k, aux, false);",
        "RK4's fourth stage is at t + dt",
        ("tests/test_fused.py",),
    ),
    Mutant(
        "kernel_tail_lane",
        "native/fused_step.cpp",
        "for (int l = 0; l < nb; ++l) dst[l] = v[l];",
        "for (int l = 0; l < nb; ++l) dst[l] = v[0];",
        "a partial tile stores each lane's own result",
        ("tests/test_fused.py",),
    ),
    # the fused step's adjoint (native/adjoint.h, fused_step.cpp's adjoint): a term of the right-hand side's VJP, the
    # RK4 weights backwards, the clip's derivative, the freeze
    Mutant(
        "adjoint_coriolis_term",
        "native/adjoint.h",
        "bw[0] += bA1 * B1 + bB1 * p[PKC];",
        "bw[0] += bA1 * B1;",
        "d/dw0 of (kc w0 + h w4) w0 sin(phi) has both factors' terms",
        ("tests/test_fused_adjoint.py",),
    ),
    Mutant(
        "adjoint_rk4_weight",
        "native/fused_step.cpp",
        "ck[j] = (c[j] + c[j]) + bs[j] * dt;",
        "ck[j] = c[j] + bs[j] * dt;",
        "k3 enters x_{n+1} with weight dt/3, so its cotangent is 2 c (c = dt/6 of the new state's)",
        ("tests/test_fused_adjoint.py",),
    ),
    Mutant(
        "adjoint_clip_bound",
        "native/adjoint.h",
        "bp[HI + i] += vsel(hi, bsc, zero);",
        "bp[LO + i] += vsel(hi, bsc, zero);",
        "a sliding variable clipped at the upper bound sends its cotangent to that bound (equivalent to rounding: a"
        " clipped s is 1e4 widths out, where the basis is one-hot and its derivative in s is zero)",
        ("tests/test_fused_adjoint.py",),
    ),
    Mutant(
        "adjoint_frozen_lane",
        "native/fused_step.cpp",
        "for (int j = 0; j < N_P; ++j) bp[j] += keep ? bq[j] : zero;",
        "for (int j = 0; j < N_P; ++j) bp[j] += bq[j];",
        "a lane that fails in the step keeps none of stages 2-4 (a NaN times zero would spread through a shared gain)",
        ("tests/test_fused_adjoint.py",),
    ),
    # the generator of the native kernels (issue 30): each mutant is a bug of the emitter, not of the physics
    Mutant(
        "gen_primitive_mapped_wrong",
        "native/codegen.py",
        """"sin": lambda a, o: f"vsin({a})",""",
        """"sin": lambda a, o: f"vcos({a})",""",
        "a primitive emitted as another (sin as cos)",
        ("tests/test_generated.py",),
    ),
    Mutant(
        "gen_operands_swapped",
        "native/codegen.py",
        """"sub": lambda a, b, o: f"{a} - {b}",""",
        """"sub": lambda a, b, o: f"{b} - {a}",""",
        "the operands of a non-commutative primitive swapped",
        ("tests/test_generated.py",),
    ),
    Mutant(
        "gen_lane_mask_dropped",
        "native/codegen.py",
        '''return f"sel({pk}, {ck[1]}, {ck[0]})"''',
        """return ck[1]""",
        "select_n's lane mask dropped (every lane takes the true case)",
        ("tests/test_generated.py",),
    ),
    Mutant(
        "gen_loop_bound_off_by_one",
        "native/generated.py",
        "for (int64_t it = 0; it < K; ++it)",
        "for (int64_t it = 0; it <= K; ++it)",
        "the kernel's loop of steps one step too long",
        ("tests/test_generated.py",),
    ),
]


def apply(mutant: Mutant, pkg: str) -> None:
    path = os.path.join(pkg, mutant.path)
    with open(path) as fh:
        text = fh.read()
    n = text.count(mutant.old)
    if n != 1:
        raise SystemExit(f"mutant {mutant.name}: the original text occurs {n} times in afsmc_jax/{mutant.path}")
    with open(path, "w") as fh:
        fh.write(text.replace(mutant.old, mutant.new))


def run_one(mutant: Mutant, tests: list[str], timeout: float) -> tuple[str, float, str]:
    """('killed' | 'survived' | 'timeout' | 'error', seconds, last line of pytest's output). 'error': a test file
    could not be collected (an import that fails for the copy as for the original), so no test ran and the mutant
    counts as neither killed nor survived."""
    with tempfile.TemporaryDirectory(prefix=f"mutant-{mutant.name}-") as tmp:
        pkg = os.path.join(tmp, "afsmc_jax")
        shutil.copytree(os.path.join(ROOT, "afsmc_jax"), pkg, ignore=shutil.ignore_patterns("__pycache__"))
        apply(mutant, pkg)
        env = dict(os.environ, PYTHONPATH=tmp + os.pathsep + os.environ.get("PYTHONPATH", ""))
        check = subprocess.run(
            [sys.executable, "-c", "import afsmc_jax; print(afsmc_jax.__file__)"],
            cwd=tmp,
            env=env,
            capture_output=True,
            text=True,
        )
        if not check.stdout.strip().startswith(tmp):
            raise SystemExit(f"the copy is not the package imported: {check.stdout} {check.stderr}")
        cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-m", "not slow"]
        cmd += [os.path.join(ROOT, t) for t in tests]
        t0 = time.perf_counter()
        try:
            out = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            return "timeout", time.perf_counter() - t0, ""
        wall = time.perf_counter() - t0
        lines = [ln for ln in out.stdout.splitlines() if ln.strip()]
        last = lines[-1] if lines else out.stderr[-200:]
        failed = [ln.split(" - ")[0] for ln in lines if ln.startswith("FAILED") or ln.startswith("ERROR")]
        if out.returncode == 0:
            return "survived", wall, last
        if "error during collection" in out.stdout or "errors during collection" in out.stdout:
            return "error", wall, (failed[0] if failed else last)
        return "killed", wall, (failed[0] if failed else last)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("names", nargs="*", help="mutants to run (default: all)")
    ap.add_argument("--tests", nargs="+", default=DEFAULT_TESTS, help="test files / node ids, relative to the repo")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per mutant (a timeout counts as killed)")
    ap.add_argument("--list", action="store_true")
    args = ap.parse_args(argv)
    if args.list:
        for m in MUTANTS:
            print(f"{m.name:32s} afsmc_jax/{m.path:22s} {m.why}")
        return 0
    chosen = [m for m in MUTANTS if not args.names or m.name in args.names]
    unknown = set(args.names) - {m.name for m in MUTANTS}
    if unknown:
        raise SystemExit(f"unknown mutants: {sorted(unknown)}")
    t_all = time.perf_counter()
    results = []
    for m in chosen:
        verdict, wall, detail = run_one(m, list(m.tests) or args.tests, args.timeout)
        results.append((m, verdict, wall, detail))
        print(f"{verdict:9s} {wall:6.1f} s  {m.name:32s} {detail}", flush=True)
    killed = sum(v in ("killed", "timeout") for _, v, _, _ in results)
    scored = sum(v != "error" for _, v, _, _ in results)
    total = time.perf_counter() - t_all
    print(f"\nscore: {killed}/{scored} killed ({100 * killed / max(scored, 1):.0f} %) in {total:.0f} s")
    for m, v, _, detail in results:
        if v == "error":
            print(f"  not scored (collection error, no test ran): {m.name}: {detail}")
    for m, v, _, _ in results:
        if v == "survived":
            print(f"  survived: {m.name} (afsmc_jax/{m.path}): {m.why}")
    return 1 if scored < len(results) else 0


if __name__ == "__main__":
    sys.exit(main())
