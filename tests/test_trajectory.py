import numpy as np
import pytest

from planner.centroidal.contacts import Phase, point_contact, surface_contact
from planner.centroidal.polytopes import Polytope, intersection
from planner.centroidal.trajectory import Timing, plan, quasi_static, two_pac, windows
from planner.centroidal.transition import chain_transitions

equilibrium = pytest.importorskip("planner.centroidal.equilibrium")
from planner.centroidal.validation import validate  # noqa: E402

MASS = 60.0


def box(lo, hi):
    return Polytope(np.vstack([np.eye(3), -np.eye(3)]), np.concatenate([hi, -np.asarray(lo)]))


def kinematic(phase, half=0.45, zlo=0.35, zhi=0.65):
    """Per-contact boxes around each effector, intersected (equation (4))."""
    return intersection([box(c.translation + [-half, -half, zlo], c.translation + [half, half, zhi])
                         for c in phase.contacts])


QUADRUPED = {"lf": (0.3, 0.2), "rf": (0.3, -0.2), "lh": (-0.3, 0.2), "rh": (-0.3, -0.2)}
HUMANOID = {"lfoot": (0.0, 0.12), "rfoot": (0.0, -0.12), "lhand": (0.45, 0.25), "rhand": (0.45, -0.25)}


def contact(name, x, y, point):
    if point:
        return point_contact(name, np.eye(3), [x, y, 0.0], 0.6)
    return surface_contact(name, np.eye(3), [x, y, 0.0], 0.08, 0.04, 0.6)


def twister(rng, layout, point, n_phases=10, step=0.15):
    """Twister-like sequence: mostly moves of one limb (remove, then create elsewhere),
    sometimes a lone removal or creation of a spare limb."""
    ph = Phase(tuple(contact(n, x, y, point) for n, (x, y) in layout.items()))
    phases = [ph]
    while len(phases) < n_phases:
        e = str(rng.choice(list(layout)))
        if e in ph.effectors and len(ph) > 3:
            old = ph.contact(e)
            ph = ph.without(e)
            phases.append(ph)
            if rng.uniform() < 0.8 and len(phases) < n_phases:
                d = rng.uniform(-step, step, 2)
                ph = ph.with_contact(contact(e, old.translation[0] + d[0], old.translation[1] + d[1], point))
                phases.append(ph)
        elif e not in ph.effectors:
            x, y = layout[e]
            ph = ph.with_contact(contact(e, x, y, point))
            phases.append(ph)
    return phases


def start_com(phases):
    return np.r_[phases[0].points()[:, :2].mean(axis=0), 0.5]


CASES = [("quadruped", QUADRUPED, True), ("humanoid", HUMANOID, False)]


def sequences(layout, point, count, seed):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        phases = twister(rng, layout, point)
        out.append((phases, [kinematic(p) for p in phases]))
    return out


@pytest.mark.parametrize("name,layout,point", CASES)
def test_every_sampled_com_lies_in_the_kinematic_polytope_of_its_active_contacts(name, layout, point):
    for phases, K in sequences(layout, point, 6, 1):
        for mode in ("2pac", "quasi_static"):
            curve = plan(phases, start_com(phases), K, MASS, mode=mode, dynamics=False)
            t = curve.sample_times(200.0)
            c, idx = curve.position(t), curve.phase_index(t)
            for j in np.unique(idx):
                assert np.all(K[j].A @ c[idx == j].T <= K[j].b[:, None] + 1e-6), (mode, j)


@pytest.mark.parametrize("name,layout,point", CASES)
def test_every_control_point_lies_in_the_polytope_of_the_windows_fewest_contacts(name, layout, point):
    for phases, K in sequences(layout, point, 6, 2):
        curve = plan(phases, start_com(phases), K, MASS, dynamics=False)
        wins = windows(phases)
        assert len(wins) == len(curve.pieces)
        for (f, l), piece in zip(wins, curve.pieces):
            fewest = min(range(f, l + 1), key=lambda j: len(phases[j]))
            assert np.all(K[fewest].A @ piece.points.T <= K[fewest].b[:, None] + 1e-6)


@pytest.mark.parametrize("name,layout,point", CASES)
def test_sliding_window_trajectories_are_c2_at_every_junction(name, layout, point):
    moving = 0
    for phases, K in sequences(layout, point, 8, 3):
        curve = plan(phases, start_com(phases), K, MASS, dynamics=False)
        for a, b in zip(curve.pieces[:-1], curve.pieces[1:]):
            T = a.duration
            assert np.allclose(a(T), b(0.0), atol=1e-9)
            assert np.allclose(a.velocity(T), b.velocity(0.0), atol=1e-8)
            assert np.allclose(a.acceleration(T), b.acceleration(0.0), atol=1e-7)
            moving += np.linalg.norm(b.velocity(0.0)) > 1e-6
        # whole-curve check across junctions, by finite differences of the sampled positions
        t = np.linspace(0, curve.duration, 4001)
        c = curve.position(t)
        h = t[1] - t[0]
        acc_fd = (c[2:] - 2 * c[1:-1] + c[:-2]) / h ** 2
        assert np.max(np.abs(acc_fd - curve.acceleration(t[1:-1]))) < 1e-2
        assert np.allclose(curve.position(0.0), start_com(phases))
        assert np.allclose(curve.velocity(curve.duration), 0.0, atol=1e-9)
    assert moving > 0  # the window slides without stopping, at least somewhere


def test_switch_times_are_ordered_and_within_the_motion():
    for phases, K in sequences(QUADRUPED, True, 5, 4):
        curve = plan(phases, start_com(phases), K, MASS, dynamics=False)
        s = curve.switch_times
        assert len(s) == len(phases) - 1
        assert np.all(np.diff(s) > 0) and s[0] >= 0 and s[-1] <= curve.duration + 1e-12


def test_quasi_static_polyline_stops_at_each_transition_and_passes_the_dynamic_check():
    checked = 0
    for phases, K in sequences(QUADRUPED, False, 4, 5) + sequences(HUMANOID, False, 3, 6):
        curve = plan(phases, start_com(phases), K, MASS, mode="quasi_static")
        if np.any(curve.slacks > 0):
            continue
        checked += 1
        ends = curve.starts[1:]
        assert np.allclose(curve.position(ends), curve.transition_points, atol=1e-9)
        assert np.allclose(curve.velocity(ends), 0.0, atol=1e-9)
        report = validate(curve, MASS, rate=200.0)
        assert report.ratio == 1.0, report.violations[:3]
    assert checked >= 4


def test_a_fast_quasi_static_time_law_is_caught_by_the_dynamic_check():
    # the validation must see something: without the stretching search, a 0.15 s
    # segment accelerates far too hard for the COM to stay supported
    rng = np.random.default_rng(7)
    phases = twister(rng, QUADRUPED, False)
    K = [kinematic(p) for p in phases]
    tr = chain_transitions(phases, start_com(phases), K, MASS, margin=2e-3)
    fast = quasi_static(phases, start_com(phases), tr, None,
                        Timing(com_speed=10.0, switch_time=0.0, min_duration=0.15))
    report = validate(fast, MASS)
    assert report.ratio < 1.0 and report.violations
    assert all(v.worst_margin < 0 for v in report.violations)


def test_a_quasi_static_segment_out_of_the_static_region_is_not_slowed_in_vain():
    """A segment whose path leaves the phase's static region fails at every pace: the
    stretching search stops at its first try (before, ten stretches to some 20,000
    samples), and the curve it returns still fails the validation."""
    phases = [Phase(tuple(contact(n, x, y, True) for n, (x, y) in QUADRUPED.items()))]
    far = np.array([0.9, 0.0, 0.5])  # 60 cm beyond the front feet
    calls = []

    def margins(phase, coms, accs):
        calls.append(len(coms))
        return equilibrium.dynamic_margins(phase, coms, accs, MASS)

    timing = Timing(com_speed=0.2, switch_time=0.0, min_duration=0.5)
    curve = quasi_static(phases, start_com(phases), [], far, timing, margins)
    # one try and the static check of its failing samples
    assert len(calls) == 2, calls
    unstretched = timing.duration(float(np.linalg.norm(far - start_com(phases))), 0.0, 1)
    assert curve.duration == pytest.approx(unstretched)
    # the independent check at rest: the end of the segment holds no static equilibrium
    rest = equilibrium.dynamic_margins(phases[0], far[None], np.zeros((1, 3)), MASS)
    assert rest[0] < 0
    assert validate(curve, MASS).ratio < 1.0


def test_speed_factor_scales_every_duration():
    phases, K = sequences(QUADRUPED, True, 1, 8)[0]
    slow = plan(phases, start_com(phases), K, MASS, dynamics=False)
    fast = plan(phases, start_com(phases), K, MASS, dynamics=False, timing=Timing(speed=2.0))
    assert fast.duration == pytest.approx(slow.duration / 2.0, rel=1e-9)


def test_dynamic_switch_selection_is_never_worse_than_kinematics_alone():
    # both choices are kinematically safe; consulting eq (1) may only help validity
    ratios = []
    for phases, K in sequences(HUMANOID, False, 6, 9):
        tr = chain_transitions(phases, start_com(phases), K, MASS)
        a = two_pac(phases, start_com(phases), K, tr)
        b = two_pac(phases, start_com(phases), K, tr,
                    margins=lambda p, c, acc: equilibrium.dynamic_margins(p, c, acc, MASS))
        ra, rb = validate(a, MASS).ratio, validate(b, MASS).ratio
        ratios.append((ra, rb))
    print(ratios)
    assert all(rb >= ra - 0.02 for ra, rb in ratios)


def test_goal_outside_the_kinematic_polytope_is_refused():
    phases, K = sequences(QUADRUPED, True, 1, 10)[0]
    goals = [None] * len(phases)
    goals[2] = np.array([5.0, 5.0, 5.0])
    with pytest.raises(ValueError):
        plan(phases, start_com(phases), K, MASS, goals=goals, dynamics=False)


def test_windows_pair_a_removal_with_the_following_creation():
    ph = Phase(tuple(contact(n, x, y, True) for n, (x, y) in QUADRUPED.items()))
    a = ph.without("lf")
    b = a.with_contact(contact("lf", 0.4, 0.2, True))
    c = b.without("rh")
    d = c.with_contact(contact("rh", -0.2, -0.2, True))
    assert windows([ph, a, b, c, d]) == [(0, 2), (2, 4)]
    assert windows([ph, a, a.without("rf")]) == [(0, 1), (1, 2)]
    assert windows([a, b, c]) == [(0, 1), (1, 2)]


# ---------------------------------------------------------------------------
# time law from the whole-body configuration distance (section 6.4.2)

def _one_move():
    """One removal then creation of a quadruped foot: one 2PAC window."""
    ph = Phase(tuple(contact(n, x, y, True) for n, (x, y) in QUADRUPED.items()))
    lifted = ph.without("lf")
    placed = lifted.with_contact(contact("lf", 0.35, 0.2, True))
    phases = [ph, lifted, placed]
    return phases, [kinematic(p) for p in phases]


def test_configuration_time_is_the_slowest_joint_at_its_share_of_its_velocity_limit():
    pin = pytest.importorskip("pinocchio")
    from planner.centroidal.trajectory import configuration_time
    from planner.characters import load_character

    model = load_character("talos").model
    q0 = load_character("talos").q_ref.copy()
    q1 = q0.copy()
    moves = {"arm_left_1_joint": 0.8, "leg_right_4_joint": -0.5, "torso_1_joint": 0.1}
    for name, d in moves.items():
        q1[model.joints[model.getJointId(name)].idx_q] += d
    share = 0.5
    # by hand, from the velocity limits the URDF gives these joints
    expected = max(abs(d) / (share * model.velocityLimit[model.joints[model.getJointId(n)].idx_v])
                   for n, d in moves.items())
    assert expected == pytest.approx(0.8 / (0.5 * 2.7), rel=1e-2)   # the shoulder is the slowest
    assert configuration_time(model, q0, q1, joint_share=share) == pytest.approx(expected, rel=1e-9)
    # the floating base: 0.12 m at 0.3 m/s beats every joint above
    q2 = q1.copy()
    q2[0] += 0.12
    assert configuration_time(model, q0, q2, joint_share=share, base_speed=0.3) == \
        pytest.approx(max(expected, 0.4), rel=1e-9)
    # a quarter turn of the base about z at 1 rad/s
    q3 = q0.copy()
    q3[3:7] = (pin.Quaternion(pin.utils.rpyToMatrix(0, 0, np.pi / 2)) * pin.Quaternion(q0[3:7])).coeffs()
    assert configuration_time(model, q0, q3, base_turn_speed=1.0) == pytest.approx(np.pi / 2, rel=1e-6)
    assert configuration_time(model, q0, q0) == 0.0
    with pytest.raises(ValueError, match="joint_share"):
        configuration_time(model, q0, q1, joint_share=0.0)


def test_a_move_whose_joints_travel_far_lasts_as_long_as_the_joints_need():
    phases, K = _one_move()
    c0 = start_com(phases)
    short = plan(phases, c0, K, MASS, dynamics=False)
    # joints that need 4 s (e.g. 2 rad at half of 1 rad/s) make the move last 4 s, at the
    # user's speed factor too; a short joint time changes nothing (the longer time wins)
    far = plan(phases, c0, K, MASS, dynamics=False, timing=Timing(configuration_time=4.0))
    assert short.duration < 4.0
    assert far.duration == pytest.approx(4.0, rel=1e-9)
    fast = plan(phases, c0, K, MASS, dynamics=False, timing=Timing(configuration_time=4.0, speed=2.0))
    assert fast.duration == pytest.approx(2.0, rel=1e-9)
    near = plan(phases, c0, K, MASS, dynamics=False, timing=Timing(configuration_time=0.1))
    assert near.duration == pytest.approx(short.duration, rel=1e-12)
    # the slower curve is the same path: its COM speed drops in proportion
    t = np.linspace(0.0, 1.0, 51)
    assert np.allclose(far.position(t * far.duration), short.position(t * short.duration), atol=1e-9)
    vmax = lambda c: np.max(np.linalg.norm(c.velocity(c.sample_times(200.0)), axis=1))
    assert vmax(far) == pytest.approx(vmax(short) * short.duration / far.duration, rel=1e-2)
