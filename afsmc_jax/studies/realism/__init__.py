"""Beyond the paper (``experiments/realism.py``): the paper's scenario with joint-only actuation, actuator limits,
sensor noise and sampling, an ablation of the combined setting, the parameter drift of the adaptive law under
persistent disturbance, and the robustness sweep of the idealised against the joint-only realistic setting: what its
runs and its report share.

* this module -- the cases (named settings of :data:`afsmc_jax.core.realism.SETTINGS`), the ablation's groups and
  variants, the drift study's disturbance and adaptive laws, the sweeps, and the finer step of the reruns;
* :mod:`~afsmc_jax.studies.realism.report` -- REPORT.md from results.json alone, and the figures.
"""

from __future__ import annotations

CASES = {
    "paper (ideal, all 6 actuated)": "paper",
    "joints only": "joints",
    "joints + deflection-rate feedback": "joints_qdot",
    "actuator lag + limits": "actuators",
    "sampled 1 ms + noise + 1-sample delay": "sensors",
    "joints+feedback, actuators, sensors": "realistic",
    "the same with a 1 ms actuator lag": "realistic_1ms",
}

# Ablation of the combined setting ("realistic"): one option removed (or changed) at a time. Each group is one
# compiled batch (its static options); the variants change leaves (values) only. A lag of 1 ms stands in for
# "no lag" (the lag actuator needs tau >= dt), u_max = inf for "no torque limit".
ABLATION = [
    # (group label, config overrides on top of "realistic", [(variant label, {leaf: value})])
    (
        "all options (joints + K_qd, 10 ms lag + u_max, sampled 1 ms + noise + delay 1)",
        {},
        [
            ("all options", {}),
            ("K_qd = 0", {"control.qdot_gain": 0.0}),
            ("K_qd = 30", {"control.qdot_gain": 30.0}),
            ("K_qd = 100", {"control.qdot_gain": 100.0}),
            ("no noise", {"sensor.noise_z": 0.0, "sensor.noise_zdot": 0.0}),
            ("no torque limit", {"actuator.u_max": float("inf")}),
            ("lag 1 ms", {"actuator.tau": 1e-3}),
            ("lag 2 ms", {"actuator.tau": 2e-3}),
            ("lag 5 ms", {"actuator.tau": 5e-3}),
            ("lag 1 ms, K_qd = 0", {"actuator.tau": 1e-3, "control.qdot_gain": 0.0}),
        ],
    ),
    (
        "no delay (sampled 1 ms + noise)",
        {"sensor": {"delay": 0}},
        [
            ("K_qd = 300", {}),
            ("K_qd = 0", {"control.qdot_gain": 0.0}),
        ],
    ),
    (
        "continuous controller (no sampling, no delay; noise)",
        {"sim": {"control_period": 0.0}, "sensor": {"delay": 0}},
        [
            ("K_qd = 300", {}),
            ("K_qd = 0", {"control.qdot_gain": 0.0}),
        ],
    ),
    (
        "ideal actuator (sampled 1 ms + noise + delay 1)",
        {"actuator": {"kind": "ideal", "u_max": 0.0, "tau": 0.0}},
        [
            ("K_qd = 300", {}),
            ("K_qd = 0", {"control.qdot_gain": 0.0}),
        ],
    ),
    (
        "all six axes actuated (10 ms lag + u_max, sensors)",
        {"controller": {"actuated": "all", "qdot_feedback": 0.0}},
        [
            ("all actuated", {}),
        ],
    ),
]

# Persistent disturbance for the drift demonstration: random wind at the platform + measurement noise.
DRIFT_BASE = {
    "disturbance": {"kind": "wind", "force": [0.0, -2000.0], "wind_std": [3000.0, 3000.0], "wind_cutoff": 2.0},
    "sensor": {
        "noise_z": [1e-4, 1e-4, 1e-5, 1e-5, 1e-5, 1e-5],
        "noise_zdot": [2e-2, 2e-2, 1e-3, 1e-3, 1e-3, 1e-3],
        "seed": 1,
    },
    # one compiled batch: every modification switched on, each variant sets its values (neutral = off)
    "controller": {"adaptation": ["sigma", "deadzone", "projection"], "theta_max": 1e30},
}
# (label, adaptation gain gamma, {leaf: value}); neutral values (sigma 0, no bound, no dead zone) = the plain law
DRIFT = [
    ("gamma = 1 (paper), plain law", 1.0, {}),
    ("gamma = 1, sigma = 0.05 /s", 1.0, {"control.sigma": 0.05}),
    ("gamma = 1, sigma = 0.5 /s", 1.0, {"control.sigma": 0.5}),
    ("gamma = 1, projection |theta| <= 10", 1.0, {"control.theta_max": 10.0}),
    ("gamma = 1, dead zone |s| < 1", 1.0, {"control.deadzone": 1.0}),
    ("gamma = 1e4, plain law", 1e4, {}),
    ("gamma = 1e4, sigma = 0.05 /s", 1e4, {"control.sigma": 0.05}),
    ("gamma = 1e4, sigma = 0.5 /s", 1e4, {"control.sigma": 0.5}),
    ("gamma = 1e4, projection |theta| <= 5e4", 1e4, {"control.theta_max": 5e4}),
    ("gamma = 1e4, dead zone |s| < 0.2", 1e4, {"control.deadzone": 0.2}),
    (
        "gamma = 1, no wind, no noise (the paper's scenario)",
        1.0,
        {"disturbance.force": 0.0, "disturbance.wind_std": 0.0, "sensor.noise_z": 0.0, "sensor.noise_zdot": 0.0},
    ),
    (
        "gamma = 1e4, no wind, no noise",
        1e4,
        {"disturbance.force": 0.0, "disturbance.wind_std": 0.0, "sensor.noise_z": 0.0, "sensor.noise_zdot": 0.0},
    ),
    ("gamma = 1, noise only (no wind)", 1.0, {"disturbance.force": 0.0, "disturbance.wind_std": 0.0}),
    ("gamma = 1e4, noise only (no wind)", 1e4, {"disturbance.force": 0.0, "disturbance.wind_std": 0.0}),
]
SWEEPS = {
    "paper (ideal, all 6 actuated)": "realism_paper_uncertainty",
    "joints + limits + sensors (realistic_1ms)": "realism_joints_uncertainty",
}

FINE = 4  # each case is rerun at dt / FINE (metrics only): a result that holds only at dt = 1 ms is flagged
