"""SimSetup in parts (core/setup.py): each field in one part, by its name or in its part, checked where it is set."""

import dataclasses

import numpy as np
import pytest
from conftest import make_scenario

import afsmc_jax as af
from afsmc_jax.core.controllers import ControllerSpec
from afsmc_jax.core.setup import PART_OF, PARTS, Adjoint, Bounds, SaveAt, SimSetup, Solver, System


def test_every_field_is_in_exactly_one_part_and_reads_through_by_its_name():
    names = [f.name for cls in PARTS.values() for f in dataclasses.fields(cls)]
    assert len(names) == len(set(names)) == len(PART_OF)
    setup = SimSetup(
        system=System(plant_model="full", controller=ControllerSpec(kind="smc_sat")),
        solver=Solver(method="heun", dt=5e-4, n_steps=37, control_every=2, unroll=3),
        save=SaveAt(save_every=0, transient=0.004, steady_start=0.01, residual_window=0.005, reach_tol=0.25),
        bounds=Bounds(max_deflection=0.5, max_rate=500.0),
        adjoint=Adjoint(checkpoint=6, reverse=True),
    )
    for name, part in PART_OF.items():
        assert getattr(setup, name) == getattr(getattr(setup, part), name), name
    assert (setup.dt, setup.n_steps, setup.method, setup.checkpoint, setup.max_rate) == (5e-4, 37, "heun", 6, 500.0)
    # on the class, a name is its part's default, as on a plain dataclass (studies/modes/report.py read one so)
    for name, part in PART_OF.items():
        assert getattr(SimSetup, name) == getattr(getattr(SimSetup(), part), name), name
    with pytest.raises(dataclasses.FrozenInstanceError):
        setup.dt = 1.0


def test_fields_by_name_and_parts_build_the_same_hashable_setup():
    flat = SimSetup(dt=2e-4, n_steps=50, save_every=0, transient=0.002, checkpoint=10, kernel="xla")
    parts = SimSetup(
        solver=Solver(dt=2e-4, n_steps=50, kernel="xla"),
        save=SaveAt(save_every=0, transient=0.002),
        adjoint=Adjoint(checkpoint=10),
    )
    assert flat == parts and hash(flat) == hash(parts)
    assert flat != SimSetup(dt=2e-4, n_steps=50, save_every=0, transient=0.002, checkpoint=11, kernel="xla")
    # a field given beside its part replaces the part's value; the other parts stay their defaults
    mixed = SimSetup(solver=Solver(dt=2e-4, n_steps=50), n_steps=80)
    assert (mixed.dt, mixed.n_steps) == (2e-4, 80) and mixed.save == SaveAt() and mixed.adjoint == Adjoint()


def test_replace_changes_one_part_and_leaves_the_others_the_same_objects():
    setup = SimSetup(dt=2e-4, n_steps=50, save_every=0)
    new = dataclasses.replace(setup, reverse=True)
    assert new.adjoint == Adjoint(reverse=True) and setup.adjoint == Adjoint()
    assert new.solver is setup.solver and new.save is setup.save and new.system is setup.system
    assert dataclasses.replace(setup, solver=Solver(dt=1e-3)).n_steps == Solver().n_steps


@pytest.mark.parametrize(
    "kwargs, error, words",
    [
        ({"dtt": 1e-3}, TypeError, "dtt"),
        ({"solver": SaveAt()}, TypeError, "SimSetup.solver must be a Solver"),
        ({"dt": 0.0}, ValueError, "sim.dt must be > 0"),
        ({"method": "rk5"}, ValueError, "sim.method"),
        ({"save_every": -1}, ValueError, "sim.save_every"),
        ({"plant_model": "exact"}, ValueError, "plant.model"),
        ({"chatter_cutoff": 600.0}, ValueError, "sim.chatter_cutoff"),  # across parts: dt's Nyquist frequency
    ],
)
def test_bad_fields_are_refused_with_their_name(kwargs, error, words):
    with pytest.raises(error, match=words):
        SimSetup(**kwargs)


def test_a_part_checks_its_own_fields_where_it_is_built():
    with pytest.raises(ValueError, match="sim.n_steps|sim.t_final"):
        Solver(n_steps=0)
    with pytest.raises(ValueError, match="sim.reach_tol"):
        SaveAt(reach_tol=0.0)


def test_the_parts_are_exported_and_a_run_built_from_parts_is_the_run_built_by_name():
    assert (af.System, af.Solver, af.SaveAt, af.Bounds, af.Adjoint) == (System, Solver, SaveAt, Bounds, Adjoint)
    sc = make_scenario()
    a = af.simulate(af.SimSetup(solver=af.Solver(dt=1e-3, n_steps=30, kernel="xla"), save=af.SaveAt(save_every=5)), sc)
    b = af.simulate(af.SimSetup(dt=1e-3, n_steps=30, kernel="xla", save_every=5), sc)
    np.testing.assert_array_equal(np.asarray(a.z), np.asarray(b.z))
    assert a.z.shape == (30 // 5 + 1, 6)
