"""2PAC over random Twister-like sequences of 10 phases on the real characters' constraints."""
import numpy as np
import pinocchio as pin
import pytest

from planner.centroidal.contacts import point_contact, surface_contact
from planner.centroidal.equilibrium import support_region
from planner.centroidal.kinematics import phase_polytope, reference_phase
from planner.centroidal.trajectory import plan
from planner.centroidal.transition import TransitionInfeasible
from planner.characters import load_character


def _moved(character, contact, rng, step):
    """The same effector put down again, displaced on the floor (a Twister move)."""
    spec = character.effector(contact.effector)
    pos = contact.translation + np.r_[rng.uniform(-step, step, 2), 0.0]
    if spec.is_surface:
        return surface_contact(spec.name, contact.rotation, pos, *spec.half_size, spec.friction)
    return point_contact(spec.name, contact.rotation, pos, spec.friction)


def _twister_sequence(name, rng, n_phases=10, step=0.12):
    """Lift one effector, put it down displaced, repeat: a removal then a creation each turn.

    Each phase is kept only if its support region has some area, as a contact planner
    would require: the sequence is built independently of the trajectory code.
    """
    character = load_character(name)
    phases = [reference_phase(name)]
    while len(phases) < n_phases:
        cur = phases[-1]
        c = cur.contacts[rng.integers(len(cur))]
        lifted = cur.without(c.effector)
        placed = lifted.with_contact(_moved(character, c, rng, step))
        if len(phases) + 1 == n_phases:
            candidates = [lifted]
        else:
            candidates = [lifted, placed]
        if any(len(support_region(p, character.mass).vertices) < 3 for p in candidates):
            continue
        phases.extend(candidates)
    return tuple(phases[:n_phases])


@pytest.mark.parametrize("name", ["talos", "hyq"])
def test_random_ten_phase_twister_sequences_give_c2_trajectories_inside_their_polytopes(name):
    character = load_character(name)
    data = character.model.createData()
    c0 = pin.centerOfMass(character.model, data, character.q_ref).copy()
    rng = np.random.default_rng(7)
    done = 0
    for _ in range(40):
        phases = _twister_sequence(name, rng)
        K = [phase_polytope(name, p) for p in phases]
        try:
            curve = plan(phases, c0, K, character.mass)
        except TransitionInfeasible:
            continue
        done += 1
        # C2 at every junction between pieces, checked on the pieces themselves.
        for a, b in zip(curve.pieces[:-1], curve.pieces[1:]):
            T = a.duration
            assert np.allclose(a(T), b(0.0), atol=1e-9)
            assert np.allclose(a.velocity(T), b.velocity(0.0), atol=1e-7)
            assert np.allclose(a.acceleration(T), b.acceleration(0.0), atol=1e-6)
        # ...and by finite differences of the concatenated curve across the junctions.
        h = 1e-4
        for tj in curve.starts[1:-1]:
            left = (curve.position(tj) - curve.position(tj - h)) / h
            right = (curve.position(tj + h) - curve.position(tj)) / h
            assert np.allclose(left, right, atol=1e-2)
        # The paper's guarantee: the sampled COM lies in the kinematic polytope of the
        # contacts active at that instant.
        t = curve.sample_times(200.0)
        com = curve.position(t)
        idx = curve.phase_index(t)
        for k, (p, j) in enumerate(zip(com, idx)):
            assert K[min(j, len(K) - 1)].violation(p) <= 1e-6, (k, j)
        # Starts at rest where the character stands, ends at rest.
        assert np.allclose(curve.position(0.0), c0, atol=1e-9)
        assert np.allclose(curve.velocity(curve.duration), 0.0, atol=1e-8)
        if done == 5:
            break
    assert done >= 3, "too few feasible random sequences to test"
