"""Every Solution field of ten configurations, written to an .npz, or two such files compared bit for bit: the check
that a refactor of the loop leaves the numbers alone.

    python tools/solution_fingerprint.py dump before.npz      # at the old commit
    python tools/solution_fingerprint.py dump after.npz       # at the new one
    python tools/solution_fingerprint.py compare before.npz after.npz

The configurations: the paper (fused step and XLA loop), SMC-sat, a sampled FSMC, the realism options (lag,
saturation, noise, delay), 3 modes, joints only, Heun with wind, and two metrics-only runs with the gradient of the
tracking error in lam (one nested-checkpointed through the XLA loop, one through the fused step). 2 s each.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np

CONFIGS = {
    "paper_fused": [],
    "paper_xla": ["sim.kernel=xla"],
    "smc_sat": ["controller.kind=smc_sat"],
    "fsmc_sampled": ["controller.kind=fsmc", "sim.control_period=0.001"],
    "realism": [
        "actuator.kind=lag",
        "actuator.tau=0.005",
        "actuator.u_max=3e5",
        "sensor.noise_z=1e-5",
        "sim.control_period=0.001",
        "sensor.delay=1",
    ],
    "modes3": ["plant.modes=3", "sim.dt=5e-4"],
    "joints": ["controller.actuated=joints", "controller.kind=smc"],
    "heun_wind": ["sim.method=heun", "disturbance.kind=wind", "disturbance.wind_std=[100.0,100.0]"],
}
GRADIENTS = {"xla_metrics_nested": (["sim.kernel=xla"], 37), "fused_metrics": ([], 0)}


def _leaves(prefix, sol, out):
    import jax

    for k, v in sol._asdict().items():
        for p, leaf in jax.tree_util.tree_leaves_with_path(v):
            out[f"{prefix}/{k}{jax.tree_util.keystr(p)}"] = np.asarray(leaf)


def dump(path: str) -> None:
    import jax

    import afsmc_jax as af

    out = {}
    for name, sets in CONFIGS.items():
        setup, sc = af.build_run(af.load_config(None, [*sets, "sim.t_final=2.0"]))
        _leaves(name, af.simulate(setup, sc), out)
    for name, (sets, ckpt) in GRADIENTS.items():
        setup, sc = af.build_run(af.load_config(None, [*sets, "sim.t_final=2.0"]))
        setup = dataclasses.replace(setup, save_every=0, checkpoint=ckpt)
        _leaves(name, af.simulate(setup, sc), out)

        def loss(lam, setup=setup, sc=sc):
            return af.run(setup, sc._replace(gains=dataclasses.replace(sc.gains, lam=lam))).metrics.sum_e2.sum()

        out[f"{name}/grad"] = np.asarray(jax.grad(loss)(sc.gains.lam))
    np.savez(path, **out)
    print(f"{len(out)} arrays -> {path}")


def compare(a_path: str, b_path: str) -> int:
    a, b = np.load(a_path), np.load(b_path)
    if set(a.files) != set(b.files):
        print("different fields:", sorted(set(a.files) ^ set(b.files)))
        return 1
    bad = [k for k in a.files if a[k].dtype != b[k].dtype or not np.array_equal(a[k], b[k], equal_nan=True)]
    print(f"{len(a.files)} fields, {len(bad)} differ" + (f": {bad}" if bad else " (bit for bit)"))
    return 1 if bad else 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "dump":
        dump(sys.argv[2])
    elif len(sys.argv) == 4 and sys.argv[1] == "compare":
        sys.exit(compare(sys.argv[2], sys.argv[3]))
    else:
        sys.exit(__doc__)
