"""Distance queries of planner.wholebody.collision checked against brute force over every pair with coal."""
import coal
import numpy as np
import pinocchio as pin
import pytest

from planner.characters import load_character
from planner.wholebody.collision import (
    KINDS,
    OBSTACLE,
    OTHER,
    SELF,
    CollisionScene,
    distance_jacobian,
    mat_obstacle,
    segment_distances,
)
from tests.helpers import brute_self, dist, world_bodies


def brute_fixed(ch, q, others, skip=()):
    """others: [(name, geometry, SE3)]; skip: body names of ch left out."""
    out = {}
    for na, a, Ma in world_bodies(ch, q):
        if na in skip:
            continue
        for nb, b, Mb in others:
            out[(na, nb)] = dist(a, Ma, b, Mb)
    return out


def random_posture(ch, rng, spread):
    q = ch.q_ref.copy()
    lo, hi = ch.model.lowerPositionLimit[7:], ch.model.upperPositionLimit[7:]
    q[7:] = np.clip(q[7:] + rng.normal(0.0, spread, ch.model.nq - 7), lo, hi)
    return q


@pytest.fixture(scope="module")
def mat():
    return mat_obstacle(1.5, 1.0, 0.02)


def test_mat_top_face_is_the_ground_plane(mat):
    ball = coal.Sphere(0.1)
    for z in (0.3, 0.12, 0.05):
        d = dist(ball, pin.SE3(np.eye(3), np.array([0.4, -0.2, z])), mat.geometry, mat.placement)
        assert d == pytest.approx(z - 0.1, abs=1e-6)
    with pytest.raises(ValueError, match="thickness"):
        mat_obstacle(1.0, 1.0, 0.0)


def test_segment_distances_match_dense_sampling():
    rng = np.random.default_rng(3)
    P = rng.normal(size=(4, 300, 3))
    P[1][:30] = P[0][:30]          # point against segment
    P[3][30:60] = P[2][30:60]      # segment against point
    P[3][60:90] = P[2][60:90] + (P[1][60:90] - P[0][60:90])  # parallel
    P[1][90:100] = P[0][90:100]    # point against point
    P[3][90:100] = P[2][90:100]
    P[3][100:120] = P[2][100:120] + 2.5 * (P[1][100:120] - P[0][100:120])  # parallel, longer
    s = np.linspace(0.0, 1.0, 201)
    got = segment_distances(*P)
    for i in range(300):
        A = P[0][i] + s[:, None] * (P[1][i] - P[0][i])
        B = P[2][i] + s[:, None] * (P[3][i] - P[2][i])
        # the exact distance is below any sampled distance, and close to the best sample
        diff = np.linalg.norm(A[:, None] - B[None], axis=2).min()
        assert got[i] <= diff + 1e-9
        # sampling every 1/200 of each segment misses the true closest points by at most that
        assert got[i] >= (diff - (np.linalg.norm(P[1][i] - P[0][i]) + np.linalg.norm(P[3][i] - P[2][i])) / 200
                          - 1e-9)


@pytest.mark.parametrize("name", ["talos", "hyq"])
def test_minimum_and_near_pairs_match_brute_force(name, mat):
    ch = load_character(name)
    other = load_character("hyq" if name == "talos" else "talos")
    q_other = other.q_ref.copy()
    q_other[0] = 0.85
    q_other[3:7] = [0.0, 0.0, 1.0, 0.0]       # facing back, 85 cm ahead
    scene = CollisionScene(name, [mat], (other.name, q_other))
    ws = scene.workspace()
    contact = ch.reference_contacts
    exempt_names = {b for e in contact for b in ch.effector(e).bodies}
    other_bodies = [(f"{other.name}/{n}", g, M) for n, g, M in world_bodies(other, q_other)]
    rng = np.random.default_rng(11)
    margin = 0.04
    q = ch.q_ref.copy()
    for k in range(8):
        # a random walk, so the temporal-coherence bounds of the workspace are exercised
        q = random_posture(ch, rng, 0.15) if k % 3 == 0 else \
            pin.integrate(ch.model, q, np.r_[np.zeros(6), rng.normal(0, 0.05, ch.model.nv - 6)])
        scene.update(ws, q)
        res = scene.query(ws, margin, exempt=scene.exempt_mask(contact))
        truth = {SELF: brute_self(ch, q),
                 OBSTACLE: brute_fixed(ch, q, [(mat.name, mat.geometry, mat.placement)], skip=exempt_names),
                 OTHER: brute_fixed(ch, q, other_bodies)}
        for kind in KINDS:
            assert res.minimum[kind] == pytest.approx(min(truth[kind].values()), abs=1e-6), kind
            want = {pair for pair, d in truth[kind].items() if d < margin}
            got = {(p.body, p.other_body) for p in res.near if p.kind == kind}
            got |= {(b, a) for a, b in got} if kind == SELF else set()
            assert want <= got, (kind, want - got)
        for p in res.near:
            assert p.distance < margin
            assert np.linalg.norm(p.normal) == pytest.approx(1.0)
            # witness points: their gap along the normal is the signed distance
            assert float(p.normal @ (p.point - p.other_point)) == pytest.approx(p.distance, abs=1e-6)


@pytest.mark.parametrize("name, margin", [("talos", 0.03), ("hyq", 0.3)])   # hyq: legs 22 cm apart
def test_coherent_queries_under_base_motion_match_brute_force(name, margin, mat):
    """Successive queries reuse past distances minus how far bodies moved, in the world and
    (for self pairs) in the root body's frame. A walk that moves the base a lot, sometimes
    rigidly with every joint still, sometimes with the joints too, must still see every
    near pair and the exact minima: against the mat and the other character the whole-body
    motion counts, against itself it does not."""
    ch = load_character(name)
    other = load_character("hyq" if name == "talos" else "talos")
    q_other = other.q_ref.copy()
    q_other[0] = 0.7
    scene = CollisionScene(name, [mat], (other.name, q_other))
    ws = scene.workspace()
    other_bodies = [(f"{other.name}/{n}", g, M) for n, g, M in world_bodies(other, q_other)]
    rng = np.random.default_rng(5)
    q = random_posture(ch, rng, 0.1)
    seen = dict.fromkeys(KINDS, 0)
    for k in range(10):
        v = np.zeros(ch.model.nv)
        # toward the other character and down toward the mat, with a tilt
        v[:3] = [0.06, rng.normal(0, 0.02), -0.04]
        v[3:6] = rng.normal(0, 0.08, 3)
        if k % 2:
            v[6:] = rng.normal(0, 0.08, ch.model.nv - 6)
        q = pin.integrate(ch.model, q, v)
        scene.update(ws, q)
        res = scene.query(ws, margin, exempt=None, minimum=bool(k % 3))
        truth = {SELF: brute_self(ch, q),
                 OBSTACLE: brute_fixed(ch, q, [(mat.name, mat.geometry, mat.placement)]),
                 OTHER: brute_fixed(ch, q, other_bodies)}
        for kind in KINDS:
            if k % 3:
                assert res.minimum[kind] == pytest.approx(min(truth[kind].values()), abs=1e-6), kind
            want = {pair for pair, d in truth[kind].items() if d < margin}
            got = {(p.body, p.other_body) for p in res.near if p.kind == kind}
            got |= {(b, a) for a, b in got} if kind == SELF else set()
            assert want <= got, (k, kind, want - got)
            seen[kind] += len(want)
    # the walk did bring bodies within the margin of the mat and of each other
    assert seen[OBSTACLE] > 0 and seen[SELF] > 0, seen


def test_contact_bodies_are_exempt_from_the_mat_only(mat):
    ch = load_character("hyq")
    q_other = ch.q_ref.copy()
    q_other[1] = 0.0
    scene = CollisionScene("hyq", [mat])
    ws = scene.workspace()
    q = ch.q_ref.copy()
    q[2] -= 0.02                                      # press the feet 2 cm into the mat
    scene.update(ws, q)
    everything = scene.query(ws, 0.0)
    assert everything.minimum[OBSTACLE] < -0.01      # foot spheres sink into the mat
    allowed = scene.query(ws, 0.0, exempt=scene.exempt_mask(ch.reference_contacts))
    assert allowed.minimum[OBSTACLE] > 0.05
    # the same feet are not exempt from another character
    scene2 = CollisionScene("hyq", [mat], ("hyq", q_other))
    ws2 = scene2.workspace()
    scene2.update(ws2, q)
    r = scene2.query(ws2, 0.0, exempt=scene2.exempt_mask(ch.reference_contacts))
    assert r.minimum[OTHER] < -0.1


def test_distance_jacobian_matches_finite_differences(mat):
    ch = load_character("talos")
    scene = CollisionScene("talos", [mat])
    ws = scene.workspace()
    rng = np.random.default_rng(5)
    q = random_posture(ch, rng, 0.2)
    data = ws.data
    pin.computeJointJacobians(ch.model, data, q)
    scene.update(ws)
    res = scene.query(ws, 0.08, exempt=scene.exempt_mask(ch.reference_contacts), minimum=False)
    checked = 0
    for p in res.near:
        if p.distance < 0.005:
            continue  # at contact or penetrating: witness points jump, no derivative
        row = distance_jacobian(ch.model, data, p)
        v = rng.normal(size=ch.model.nv)
        v /= np.linalg.norm(v)
        eps = 1e-5
        body = scene.body_indices([p.body])[0]
        ws2 = scene.workspace()
        scene.update(ws2, pin.integrate(ch.model, q, eps * v))
        plus = scene.query(ws2, 1.0, geoms=[body], minimum=True, kinds=(p.kind,))
        if p.kind == SELF:
            d_plus = [x.distance for x in plus.near if {x.body, x.other_body} == {p.body, p.other_body}][0]
        else:
            d_plus = [x.distance for x in plus.near if x.body == p.body and x.other_body == p.other_body][0]
        assert (d_plus - p.distance) / eps == pytest.approx(row @ v, abs=2e-3, rel=5e-2)
        checked += 1
    assert checked >= 3


def test_bad_other_is_a_clear_error(mat):
    with pytest.raises(ValueError, match="other"):
        CollisionScene("talos", [mat], ("hyq", np.zeros(3)))
    with pytest.raises(KeyError, match="unknown character"):
        CollisionScene("talos", [mat], ("robot_that_is_not_there", np.zeros(3)))


@pytest.mark.parametrize("name", ["talos", "hyq"])
def test_bounded_kinds_are_lower_bounds_exact_within_the_margin(name, mat):
    """A query that leaves the mat and the other character `bounded` skips the calls that make
    their minima exact: what it reports must stay under the brute-force minimum, equal it
    when a pair is under the margin (and then say it is exact), and the near pairs and the
    self minimum must be those of a full query."""
    ch = load_character(name)
    other = load_character("hyq" if name == "talos" else "talos")
    q_other = other.q_ref.copy()
    q_other[0] = 1.1
    scene = CollisionScene(name, [mat], (other.name, q_other))
    ws, ws_full = scene.workspace(), scene.workspace()
    exempt = scene.exempt_mask(ch.reference_contacts)
    other_bodies = [(f"{other.name}/{n}", g, M) for n, g, M in world_bodies(other, q_other)]
    rng = np.random.default_rng(7)
    margin = 0.04
    q = random_posture(ch, rng, 0.1)
    q[2] += 0.1                          # from above the mat, away from the other character
    loose = exact_near = 0
    for k in range(10):
        v = np.zeros(ch.model.nv)
        v[:3] = [0.06, rng.normal(0, 0.02), -0.02]
        v[6:] = rng.normal(0, 0.06, ch.model.nv - 6)
        q = pin.integrate(ch.model, q, v)
        scene.update(ws, q)
        scene.update(ws_full, q)
        res = scene.query(ws, margin, exempt=exempt, bounded=(OBSTACLE, OTHER))
        full = scene.query(ws_full, margin, exempt=exempt)
        skip = {scene.names[i] for i in np.flatnonzero(exempt)}
        truth = {OBSTACLE: min(brute_fixed(ch, q, [(mat.name, mat.geometry, mat.placement)], skip).values()),
                 OTHER: min(brute_fixed(ch, q, other_bodies).values())}
        assert res.minimum[SELF] == pytest.approx(full.minimum[SELF], abs=1e-12)
        assert {(p.kind, p.body, p.other_body) for p in res.near} == \
            {(p.kind, p.body, p.other_body) for p in full.near}
        for kind, d in truth.items():
            assert res.minimum[kind] <= d + 1e-9, (k, kind)
            if d < margin:
                assert res.exact[kind] and res.minimum[kind] == pytest.approx(d, abs=1e-6), (k, kind)
                exact_near += 1
            elif not res.exact[kind]:
                assert res.minimum[kind] >= margin - 1e-12   # bounds of pairs left out
                loose += 1
    assert loose > 0 and exact_near > 0, (loose, exact_near)


def test_least_distance_over_frames_matches_brute_force(mat):
    """The least distance to the other character and to the mat over a run of frames (what
    a motion's record reports), searched at once over every frame's pairs, is the brute-force
    minimum over frames and pairs, at the frame that holds it; contact bodies exempt on the
    mat only."""
    ch = load_character("hyq")
    other = load_character("talos")
    q_other = other.q_ref.copy()
    q_other[0] = 0.9
    scene = CollisionScene("hyq", [mat], ("talos", q_other))
    ws = scene.workspace()
    other_bodies = [(f"talos/{n}", g, M) for n, g, M in world_bodies(other, q_other)]
    rng = np.random.default_rng(2)
    feet = scene.exempt_mask(ch.reference_contacts)
    skip = {scene.names[i] for i in np.flatnonzero(feet)}
    poses, exempts, truth = [], [], {OBSTACLE: [], OTHER: []}
    for k in range(12):
        q = random_posture(ch, rng, 0.15)
        q[0] += 0.04 * k                     # walking toward Talos
        q[2] -= 0.01 * (k % 3)               # pressed into the mat now and then
        scene.update(ws, q)
        poses.append(ws.body_poses.copy())
        exempt = feet if k % 2 else np.zeros_like(feet)
        exempts.append(exempt)
        truth[OBSTACLE].append(min(brute_fixed(ch, q, [(mat.name, mat.geometry, mat.placement)],
                                               skip=skip if k % 2 else ()).values()))
        truth[OTHER].append(min(brute_fixed(ch, q, other_bodies).values()))
    for kind in (OBSTACLE, OTHER):
        d, at, p = scene.least_distance(kind, poses, exempts)
        assert d == pytest.approx(min(truth[kind]), abs=1e-6), kind
        assert at == int(np.argmin(truth[kind])) and p is not None and p.kind == kind
        # nothing under a bound already known: (bound, -1, None)
        assert scene.least_distance(kind, poses, exempts, best=d - 1e-3) == (d - 1e-3, -1, None)


@pytest.mark.parametrize("name", ["talos", "hyq"])
def test_queries_resumed_from_another_configuration_match_brute_force(name, mat):
    """A query may start from the bounds an earlier query left at another configuration
    (a polishing pass resumes the tracked frame's): interleaved with queries elsewhere, and
    after a query restricted to the mat at a new configuration, every near pair and the
    exact minima must still be found."""
    ch = load_character(name)
    scene = CollisionScene(name, [mat])
    ws = scene.workspace()
    rng = np.random.default_rng(11)
    home = random_posture(ch, rng, 0.1)
    scene.update(ws, home)
    scene.query(ws, 0.03)
    state = ws.coherence()
    assert state is not None
    kept = {kind: b.copy() for kind, b in state.bounds.items()}

    def check(q, res):
        on_mat = brute_fixed(ch, q, [(mat.name, mat.geometry, mat.placement)])
        for kind, dists in ((SELF, brute_self(ch, q)), (OBSTACLE, on_mat)):
            assert res.minimum[kind] == pytest.approx(min(dists.values()), abs=1e-6), kind
            want = {pair for pair, d in dists.items() if d < 0.03}
            got = {(p.body, p.other_body) for p in res.near if p.kind == kind}
            got |= {(b, a) for a, b in got} if kind == SELF else set()
            assert want <= got, (kind, want - got)

    for _ in range(6):
        q = pin.integrate(ch.model, home, rng.normal(0, 0.05, ch.model.nv))
        scene.update(ws, q)
        ws.resume(state)
        check(q, scene.query(ws, 0.03, minimum=True))
        # elsewhere, first for the mat alone: the self bounds of q are not the far posture's
        far = random_posture(ch, rng, 0.6)
        scene.update(ws, far)
        scene.query(ws, 0.03, kinds=(OBSTACLE,))
        check(far, scene.query(ws, 0.03, minimum=True))
    # the state resumed is still the one left at `home`: the queries since wrote elsewhere
    assert all(np.array_equal(state.bounds[kind], b) for kind, b in kept.items())


@pytest.mark.parametrize("name", ["talos", "hyq"])
def test_bounds_lowered_pair_by_pair_from_a_nearby_query_stay_under_brute_force(name, mat):
    """CollisionScene.lowered_bounds: a query's per-pair bounds at one configuration, each
    lowered by its own bodies' motion, bound every kind's least distance at configurations
    nearby (brute force over every pair with coal, the exempt bodies off the mat), and more
    tightly than the least distance lowered by the largest motion of any body."""
    from planner.wholebody.collision import body_displacements

    ch = load_character(name)
    other = load_character("hyq" if name == "talos" else "talos")
    q_other = other.q_ref.copy()
    q_other[0] = 0.9
    scene = CollisionScene(name, [mat], (other.name, q_other))
    exempt = scene.exempt_mask(ch.reference_contacts)
    skip = {scene.names[i] for i in np.flatnonzero(exempt)}
    other_bodies = [(f"{other.name}/{n}", g, M) for n, g, M in world_bodies(other, q_other)]
    rng = np.random.default_rng(5)
    ws = scene.workspace()
    tighter = 0
    for _ in range(4):
        home = random_posture(ch, rng, 0.1)
        scene.update(ws, home)
        res = scene.query(ws, 0.03, exempt=exempt)
        state, before = ws.coherence(), ws.body_poses.copy()
        for step in (0.005, 0.02, 0.05):
            q = pin.integrate(ch.model, home, rng.normal(0, step, ch.model.nv))
            scene.update(ws, q)
            got = scene.lowered_bounds(state, ws.body_poses, exempt)
            truth = {
                SELF: min(brute_self(ch, q).values()),
                OBSTACLE: min(brute_fixed(ch, q, [(mat.name, mat.geometry, mat.placement)], skip).values()),
                OTHER: min(brute_fixed(ch, q, other_bodies).values()),
            }
            for kind in KINDS:
                assert got[kind] <= truth[kind] + 1e-9, (kind, step, got[kind], truth[kind])
            worst = float(body_displacements(scene, before, ws.body_poses).max())
            tighter += got[SELF] > res.minimum[SELF] - 2.0 * worst + 1e-6
    assert tighter >= 6, tighter
