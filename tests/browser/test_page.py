"""A real headless Chromium plays the game page: one game session reused across the checks
(they run in file order), screenshots kept in test-artifacts/ (git-ignored)."""
from __future__ import annotations

import math
import os
import shutil
import statistics
import tempfile
from pathlib import Path

import httpx
import pytest

from server.process import LiveServer

CHROMIUM = "/usr/bin/chromium"
ARTIFACTS = Path(__file__).resolve().parent.parent.parent / "test-artifacts"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
SPINS = 6   # timed spins of the latency figures (Talos and HyQ alternate)

pytestmark = pytest.mark.skipif(not os.path.exists(CHROMIUM),
                                reason=f"Debian's chromium is not installed at {CHROMIUM} "
                                       "(apt-get install chromium; .ci/run does it)")


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with LiveServer(tmp_path_factory.mktemp("db") / "browser.sqlite") as srv:
        yield srv


@pytest.fixture(scope="module")
def playwright():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        yield pw


@pytest.fixture(scope="module")
def browser(playwright):
    ARTIFACTS.mkdir(exist_ok=True)
    profile = tempfile.mkdtemp(prefix="twister-chromium-")
    ctx = playwright.chromium.launch_persistent_context(
        profile, executable_path=CHROMIUM, headless=True, args=ARGS,
        viewport={"width": 1280, "height": 800})
    try:
        yield ctx
    finally:
        ctx.close()
        shutil.rmtree(profile, ignore_errors=True)


@pytest.fixture(scope="module")
def second_browser(playwright):
    """Another person's browser: its own Chromium, storage and cookies (none of the first's)."""
    other = playwright.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
    try:
        yield other.new_context(viewport={"width": 1280, "height": 800})
    finally:
        other.close()


def _watch_errors(page) -> list:
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    # the page and the viewer satisfy the server's content security policy
    page.on("console", lambda m: "Content Security Policy" in m.text and errors.append(m.text))
    return errors


def _create(page, server, seed: int, lift: bool = False):
    page.goto(server.url + "/", wait_until="load")
    page.wait_for_function("() => document.querySelectorAll('#player0 option').length >= 2", timeout=60000)
    # the game's defaults preselected
    assert page.is_checked("#lift_spins") is False and page.input_value("#speed") == "1"
    assert page.input_value("#spacing") == "0.36"
    page.select_option("#player0", "talos")
    page.select_option("#player1", "hyq")
    page.fill("#seed", str(seed))
    if lift:
        page.check("#lift_spins")
    page.click("#create")
    page.wait_for_url("**/games/*", timeout=60000)
    page.wait_for_function("() => window.twister && window.twister.stats.scene", timeout=60000)


@pytest.fixture(scope="module")
def session(server, browser):
    """One game page (Talos vs HyQ, seed 1) that the checks below share."""
    page = browser.new_page()
    errors = _watch_errors(page)
    _create(page, server, 1)
    yield page, errors
    page.close()


def _joint_matrix(page, path):
    return page.evaluate("""(path) => {
        const node = window.twister.viewer.scene_tree.find(path.split('/').filter(Boolean));
        if (!node.object) return null;
        node.object.updateMatrix();   // its transform as set, not as last rendered
        return Array.from(node.object.matrix.elements); }""", path)


def test_page_basics_viewport_favicon_docs_offline(server, browser, session):
    page, errors = session
    assert page.get_attribute("meta[name=viewport]", "content").startswith("width=device-width")
    assert httpx.get(server.url + "/favicon.ico").status_code == 200
    # /docs: Swagger UI from this server only (any other host is refused and recorded)
    docs = browser.new_page()
    outside = []
    docs.route("**/*", lambda route: (route.continue_() if route.request.url.startswith(server.url)
                                      else (outside.append(route.request.url), route.abort())))
    docs.goto(server.url + "/docs", wait_until="load")
    docs.wait_for_selector(".swagger-ui .info .title", timeout=30000)
    assert "twister" in docs.inner_text(".swagger-ui .info .title")
    assert docs.locator(".opblock").count() > 5   # the operations are listed
    docs.close()
    assert not outside, outside
    # Meshcat's own controls are inside the 3D view, not over the panel
    gui = page.evaluate("""() => { const g = document.querySelector('.dg.main');
        return g ? g.parentElement.id : null; }""")
    assert gui == "view"
    assert not errors, errors


def test_start_page_options_reach_the_game(server, browser):
    page = browser.new_page()
    page.goto(server.url + "/", wait_until="load")
    page.wait_for_function("() => document.querySelectorAll('#player0 option').length >= 2", timeout=60000)
    page.check("#lift_spins")
    page.select_option("#spacing", "0.42")
    page.select_option("#speed", "1.5")
    page.fill("#seed", "7")
    page.click("#create")
    page.wait_for_url("**/games/*", timeout=60000)
    gid = page.evaluate("location.pathname.split('/').pop()")
    st = httpx.get(f"{server.url}/api/games/{gid}", timeout=60).json()["state"]
    assert st["seed"] == 7 and st["options"]["lift_spins"] is True
    assert st["options"]["spacing"] == 0.42 and st["options"]["speed"] == 1.5
    # the lift variant: Talos may lift either foot, not a hand in the air (it says why)
    page.wait_for_function("() => window.twister.dots && window.twister.dots.turn === 0", timeout=60000)
    shown = _lift_buttons(page)
    assert shown == {"left_foot": [False, None], "right_foot": [False, None],
                     "left_hand": [True, "it is not on the mat"], "right_hand": [True, "it is not on the mat"]}
    # a lift button plays that lift
    with page.expect_request(lambda r: r.method == "POST" and r.url.endswith("/moves")) as req:
        page.click("#lift-left_foot")
    assert req.value.post_data_json == {"effector": "left_foot", "action": "lift", "turn": 0}
    page.wait_for_function("() => !window.twister.computing && (window.twister.moves.length"
                           " || window.twister.lastError)", timeout=120000, polling=100)
    moves = page.evaluate("window.twister.moves")
    if moves:
        assert moves[0]["spin"] == {"effector": "left_foot", "colour": None, "action": "lift", "explicit": True}
    else:   # the planner found no lift: refused with its reason, the game unchanged
        assert page.evaluate("window.twister.lastError.error") == "infeasible"
    page.close()


def _lift_buttons(page) -> dict:
    """{limb: [disabled, accessible description]} of the page's lift buttons."""
    return page.evaluate("""() => Object.fromEntries([...document.querySelectorAll('#lifts button')].map((b) => {
        const d = b.getAttribute('aria-describedby');
        return [b.dataset.effector, [b.disabled, d ? document.getElementById(d).textContent : null]]; }))""")


def _open_as_creator(page, server, g):
    """The game page of `g` (made through the API), in a browser that holds its token."""
    page.goto(server.url + "/", wait_until="load")
    page.evaluate(f"localStorage.setItem('twister.token.{g['id']}', {g['token']!r})")
    page.goto(f"{server.url}/games/{g['id']}", wait_until="load")
    page.wait_for_function("() => window.twister && window.twister.stats.scene", timeout=60000)


def test_lift_buttons_say_why_a_limb_cannot_be_lifted(server, browser, session):
    # a margin deeper than one sole offers: neither of Talos's feet may be lifted, by rule
    g = httpx.post(f"{server.url}/api/games", json={"seed": 1, "lift_spins": True, "lift_margin": 0.07},
                   timeout=60).json()
    page = browser.new_page()
    errors = _watch_errors(page)
    _open_as_creator(page, server, g)
    page.wait_for_function("() => window.twister.dots && window.twister.dots.turn === 0", timeout=60000)
    api = httpx.get(f"{server.url}/api/games/{g['id']}/dots", timeout=60).json()["lifts"]
    shown = _lift_buttons(page)
    assert shown == {limb: [True, why] for limb, why in api.items()}, (shown, api)
    assert "7 cm needed" in shown["left_foot"][1]
    assert page.is_visible("#lift-why-left_foot")   # for every reader, not only screen readers
    page.locator("#lift-box").screenshot(path=str(ARTIFACTS / "browser-lifts.png"))
    page.close()
    # without the lift variant there is nothing to lift
    assert session[0].is_hidden("#lift-box")
    assert not errors, errors


def _dot_box(page, dot):
    return page.locator(f"button[data-dot='{dot}']").bounding_box()


def _screen_x(page, dot):
    """Where the 3D mat's dot is drawn in the viewer's canvas (x, normalised -1..1)."""
    return page.evaluate("""(dot) => {
        const v = window.twister.viewer, node = v.scene_tree.find(['twister', 'mat', 'dots', dot]);
        v.camera.updateMatrixWorld(true);
        const p = new MeshCat.THREE.Vector3().setFromMatrixPosition(node.object.matrixWorld);
        return p.project(v.camera).x; }""", dot)


def _rendered(page) -> None:
    """Wait until the viewer has drawn twice (the camera's controls settle in a render)."""
    page.evaluate("new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)))")


def _screen_px(page, dot):
    """The page coordinates where the 3D mat's dot is drawn."""
    return page.evaluate("""(dot) => {
        const v = window.twister.viewer, node = v.scene_tree.find(['twister', 'mat', 'dots', dot]);
        v.camera.updateMatrixWorld(true);
        const p = new MeshCat.THREE.Vector3().setFromMatrixPosition(node.object.matrixWorld).project(v.camera);
        const r = v.renderer.domElement.getBoundingClientRect();
        return [r.left + (p.x + 1) / 2 * r.width, r.top + (1 - p.y) / 2 * r.height]; }""", dot)


def test_picker_matches_the_3d_mat_from_the_players_side_and_marks_dots(server, session):
    page, errors = session
    page.wait_for_function("() => window.twister.dots && window.twister.dots.turn === 0", timeout=60000)
    # Talos (player 0) stands on yellow-0 (right foot) and blue-0 (left foot), facing +x
    assert _dot_box(page, "blue-0")["x"] < _dot_box(page, "yellow-0")["x"]
    assert _dot_box(page, "blue-5")["y"] < _dot_box(page, "blue-0")["y"]   # far rows on top
    # the same in 3D, seen from behind Talos (the camera preset)
    page.click("[data-camera=p0]")
    _rendered(page)
    assert _screen_x(page, "blue-0") < _screen_x(page, "yellow-0")
    assert _screen_x(page, "green-3") < _screen_x(page, "red-3")
    # occupied dots show the limb and the player before anything is selected
    for dot, short, cls in (("blue-0", "LF", "p0"), ("yellow-0", "RF", "p0")):
        b = page.locator(f"button[data-dot='{dot}']")
        assert b.inner_text() == short and cls in b.get_attribute("class")
        assert "Talos's" in b.get_attribute("aria-label")
    # with a limb chosen: blocked and unreachable dots are marked as the API says, before a click
    page.check("input[name=effector][value=left_foot]")
    gid = page.evaluate("location.pathname.split('/').pop()")
    api = httpx.get(f"{server.url}/api/games/{gid}/dots", timeout=60).json()
    shown = page.evaluate("""() => Object.fromEntries([...document.querySelectorAll('#mat button')]
        .map((b) => [b.dataset.dot, [b.dataset.status, b.disabled]]))""")
    for dot, info in api["dots"].items():
        reason = api["reach"]["left_foot"][dot]
        want = ("taken" if info["occupied"] else "blocked" if info["blocked"]
                else "unreachable" if reason else "free")
        assert shown[dot][0] == want, (dot, shown[dot], info, reason)
        assert shown[dot][1] == (want in ("taken", "blocked"))
    statuses = {s for s, _ in shown.values()}
    assert {"taken", "blocked", "unreachable", "free"} <= statuses, statuses
    page.locator("aside").screenshot(path=str(ARTIFACTS / "browser-picker.png"))
    page.keyboard.press("0")   # no limb selected again
    assert not errors, errors


CONTRAST = """() => {
  const lum = (c) => { const v = c.map((x) => { x /= 255; return x <= 0.03928 ? x / 12.92 : ((x + 0.055) / 1.055) ** 2.4; });
                       return 0.2126 * v[0] + 0.7152 * v[1] + 0.0722 * v[2]; };
  const rgba = (s) => (s.match(/[\\d.]+/g) || []).map(Number);
  const bg = (el) => { for (let e = el; e; e = e.parentElement) {
      const cs = getComputedStyle(e), c = rgba(cs.backgroundColor);
      if (cs.backgroundImage !== 'none' && c.length === 4 && c[3] === 0) continue;
      if (c.length === 3 || c[3] > 0.5) return c.slice(0, 3); }
    return [255, 255, 255]; };
  const out = [];
  const walker = document.createTreeWalker(document.body, NodeFilter.SHOW_TEXT);
  for (let n = walker.nextNode(); n; n = walker.nextNode()) {
    const el = n.parentElement;
    if (!n.textContent.trim() || !el.offsetParent || el.closest('button:disabled, #meshcat-pane, .dg')) continue;
    const fg = rgba(getComputedStyle(el).color).slice(0, 3), b = bg(el);
    const [hi, lo] = [lum(fg), lum(b)].sort((x, y) => y - x);
    const ratio = (hi + 0.05) / (lo + 0.05);
    if (ratio < 4.5) out.push([n.textContent.trim().slice(0, 40), ratio.toFixed(2), String(fg), String(b)]);
  }
  return out; }"""


def test_view_presets_fit_both_players_and_overlays_toggle(session):
    page, errors = session
    page.click("[data-camera=fit]")
    _rendered(page)
    # every corner of both players' bounding box is in the picture
    corners = page.evaluate("""() => {
        const v = window.twister.viewer, T = MeshCat.THREE;
        const box = new T.Box3().setFromObject(viewNode('/twister/players').object);
        v.camera.updateMatrixWorld(true);
        const out = [];
        for (const x of [box.min.x, box.max.x]) for (const y of [box.min.y, box.max.y]) for (const z of [box.min.z, box.max.z]) {
            const p = new T.Vector3(x, y, z).project(v.camera); out.push([p.x, p.y]); }
        return out; }""")
    assert all(abs(x) <= 1 and abs(y) <= 1 for x, y in corners), corners
    assert page.get_attribute("[data-camera=fit]", "aria-pressed") == "true"
    # follow: the orbit centre is on the player to move
    page.click("[data-camera=follow]")
    centre = page.evaluate("VIEW.last.centre")
    q = page.evaluate("window.twister.state.players[window.twister.state.to_move].q")
    assert abs(centre[0] - q[0]) < 1e-6 and abs(centre[1] - q[1]) < 1e-6
    page.click("[data-camera=fit]")
    # see-through robots and Meshcat's own controls, inside the view
    page.check("#overlay-seethrough")
    assert page.evaluate("""() => { let ok = true; viewNode('/twister/players').object.traverse((o) => {
        if (o.material && !(o.material.transparent && o.material.opacity <= 0.35)) ok = false; }); return ok; }""")
    page.uncheck("#overlay-seethrough")
    page.check("#overlay-meshcat")
    assert page.is_visible("#view > .dg.main")
    page.uncheck("#overlay-meshcat")
    assert page.is_hidden("#view > .dg.main")
    assert not errors, errors


def test_text_contrast_is_at_least_4_5(session):
    page, _ = session
    low = page.evaluate(CONTRAST)
    assert not low, low


def test_every_control_has_a_name_for_screen_readers(session):
    page, _ = session
    page.check("input[name=effector][value=left_foot]")   # the picker's dots enabled
    nameless = page.evaluate("""() => [...document.querySelectorAll('aside button, aside input, aside select, aside a, aside summary')]
        .filter((e) => e.offsetParent && !e.closest('.dg'))
        .filter((e) => !((e.getAttribute('aria-label') || '').trim() || e.getAttribute('aria-labelledby')
            || (e.tagName !== 'INPUT' && e.tagName !== 'SELECT' && e.textContent.trim())
            || e.closest('label') || (e.id && document.querySelector(`label[for='${e.id}']`))))
        .map((e) => e.outerHTML.slice(0, 80))""")
    page.keyboard.press("0")
    assert not nameless, nameless


def _spin_and_wait(page, k: int, focus_replay: bool) -> dict:
    shown = page.evaluate("window.twister.stats.spinnerShown || 0")
    if focus_replay:
        page.focus("#moves button")   # Space must spin, not press the focused Replay button
        page.keyboard.press("Space")
    else:
        page.locator("body").press("Space")
    # the spinner is put up at the press (a spin the server computed ahead may already be
    # answered, and the spinner down again, before a poll would see it)
    page.wait_for_function(f"() => (window.twister.stats.spinnerShown || 0) > {shown}", timeout=5000)
    # polled on a timer: requestAnimationFrame comes about once a second in this browser
    page.wait_for_function(f"() => window.twister.moves.length >= {k + 1} && !window.twister.computing",
                           timeout=120000, polling=50)
    return page.evaluate(f"window.twister.moves[{k}]")


def _pct(values, q):
    values = sorted(values)
    return values[min(len(values) - 1, int(round(q * (len(values) - 1))))]


def test_spins_banner_space_and_latency(server, session):
    """Space spins (also with a Replay button focused), a spinner covers the planning, a large
    banner names the result, the motion starts as soon as it arrives; the figures printed:
    ui.spin_to_motion.p50/.p95 and ui.idle_after_result (ms)."""
    page, errors = session
    joint = "/twister/players/0/leg_left_4_joint"
    before = _joint_matrix(page, joint)
    replays = page.evaluate("window.twister.timeline.plays")
    played = 0
    for k in range(SPINS):
        page.select_option("#style", "groovy" if k == 1 else "nearest")   # a style, once
        move = _spin_and_wait(page, k, focus_replay=k > 0)
        assert move["style"] == ("groovy" if k == 1 else "nearest")
        # the banner the page put up for this move (read from the page's log of them: while
        # the move plays, the software-rendered frames can hold the page past the banner's 6 s)
        shown = page.evaluate(f"(window.twister.stats.banners || []).filter((b) => b.turn === {move['turn']})")
        assert len(shown) == 1 and shown[0]["visible"], shown
        banner = shown[0]["text"]
        name = {"talos": "Talos", "hyq": "HyQ"}[move["character"]]
        assert name in banner
        if move["outcome"] == "fell":
            assert "fell" in banner
            break
        if move["dot"]:
            assert move["dot"].replace("-", " ") in banner
        if move["outcome"] == "respun":
            assert "Spun again: " in banner and move["respun_because"]["reason"] in banner
        played += 1
        if move["dot"]:   # the drawn dot stands out while the move plays
            page.wait_for_function(f"() => window.twister.stats.playbacksDone >= {played} || "
                                   f"window.twister.stats.playing", timeout=60000, polling=50)
            lit = page.evaluate(f"""() => [window.twister.stats.playing, VIEW.highlighted,
                viewNode('/twister/mat/dots/{move["dot"]}').object.scale.y, VIEW.limb,
                (() => {{ let c = 0; if (VIEW.limb) viewNode(VIEW.limb).object.traverse((o) => {{
                    if (o.material && o.material.emissive && o.material.emissive.getHex()) c++; }}); return c; }})()]""")
            joint = {"left_foot": "leg_left_6_joint", "right_foot": "leg_right_6_joint",
                     "left_hand": "arm_left_7_joint", "right_hand": "arm_right_7_joint",
                     "lf_foot": "lf_kfe_joint", "rf_foot": "rf_kfe_joint", "lh_foot": "lh_kfe_joint",
                     "rh_foot": "rh_kfe_joint"}[move["spin"]["effector"]]
            # the dot raised, the moving limb (its end's link) glowing
            assert not lit[0] or (lit[1:4] == [move["dot"], 6, f"/twister/players/{move['player']}/{joint}"]
                                  and lit[4] >= 1), lit
        page.wait_for_function(f"() => window.twister.stats.playbacksDone >= {played}", timeout=60000)
        assert page.evaluate("VIEW.highlighted") is None and page.evaluate("VIEW.limb") is None
        if k == 0:
            page.screenshot(path=str(ARTIFACTS / "browser-game-after-turn.png"))
            # HyQ to move, facing -x: from behind him red (-y) is on the left, row 0 on top
            page.wait_for_function("() => window.twister.state.to_move === 1", timeout=60000)
            assert _dot_box(page, "red-0")["x"] < _dot_box(page, "green-0")["x"]
            assert _dot_box(page, "red-0")["y"] < _dot_box(page, "red-5")["y"]

    assert page.evaluate("window.twister.timeline.plays") == replays   # no replay ran
    # a move played live to every viewer (move 0 again, replayed by the API) is paused where
    # it is, then the page goes back to live
    gid = page.evaluate("location.pathname.split('/').pop()")
    token = page.evaluate(f"localStorage.getItem('twister.token.{gid}')")
    httpx.post(f"{server.url}/api/games/{gid}/moves/0/replay", timeout=60,
               headers={"Authorization": f"Bearer {token}"}).raise_for_status()
    page.wait_for_function("() => window.twister.stats.playing", timeout=60000, polling=50)
    page.click("#tl-pause-live")
    page.wait_for_function("() => window.twister.timeline.holding", timeout=60000, polling=50)
    assert page.evaluate("window.twister.timeline.clip.turn") == 0 and page.is_visible("#timeline")
    page.click("#tl-live")
    page.wait_for_function("() => !window.twister.timeline.holding", timeout=10000)
    page.wait_for_function("() => !window.twister.stats.playing", timeout=60000, polling=50)
    after = _joint_matrix(page, joint)
    assert after != before  # the pose the viewer shows moved
    # the balance regions of the last move hide and show with their toggle
    shown = """() => { const m = viewNode('/twister/move'); const out = [];
        for (const [k, ph] of Object.entries(m.children)) if (k.startsWith('phase') && ph.children.support)
            out.push(ph.children.support.object.visible); return out; }"""
    if page.evaluate(shown):
        assert all(page.evaluate(shown))
        page.uncheck("#overlay-support")
        assert not any(page.evaluate(shown))
        page.check("#overlay-support")
    spins = page.evaluate("window.twister.metrics.spins")
    assert len(spins) == played and played >= 2, spins
    to_motion = [s["frame"] - s["pressed"] for s in spins]
    idle = [s["frame"] - s["result"] for s in spins]
    figures = {"ui.spin_to_motion.p50": statistics.median(to_motion),
               "ui.spin_to_motion.p95": _pct(to_motion, 0.95),
               "ui.idle_after_result.p50": statistics.median(idle),
               "ui.idle_after_result.p95": _pct(idle, 0.95), "spins": len(spins)}
    # the server computes each next spin while the last move plays (server/prefetch.py): the
    # spins with the default style take it; the "groovy" one is computed at the press
    figures["prefetch"] = httpx.get(f"{server.url}/api/stats", timeout=30).json()["prefetch"]
    print("\nspins:", [{k: round(v) for k, v in s.items() if k not in ("turn",) and v} for s in spins])
    print("\nbrowser figures:", {k: (round(v, 1) if isinstance(v, float) else v) for k, v in figures.items()})
    (ARTIFACTS / "browser-figures.txt").write_text(repr(figures) + "\n")
    # The motion starts as soon as the result is there: no whole render of the robots (a long
    # task of about a second in the headless Chromium's software renderer) runs between the
    # result and the first frame of its motion, for most spins. The idle times themselves
    # are printed above (target 100 ms); a time is not asserted here (machines are shared).
    tasks = page.evaluate("window.twister.metrics.longTasks || []")
    renders = [d for _t, d in tasks if d >= 200]
    print("render (ms, median long task):", round(statistics.median(renders)) if renders else None)
    # (the render that draws the first frame runs the frame's callback: it starts before
    # that frame's time and ends after it; a render the page waited for ends before it)
    waited = [s for s in spins if any(s["result"] < t and t + d < s["frame"] for t, d in tasks if d >= 200)]
    assert 2 * len(waited) < len(spins), (waited, tasks)
    text = page.text_content("aside")
    assert "timings (ms)" in text
    # the page offers the move's export; its link answers with the glTF binary
    href = page.get_attribute("#moves tr[data-turn='0'] a.export", "href")
    assert href.endswith("/moves/0/motion.glb")
    assert httpx.get(server.url + href, timeout=120).content[:4] == b"glTF"
    assert not errors, errors


def _drawn_at(matrix, q, joint="leg_left_4_joint") -> bool:
    """The viewer's node of Talos's joint is where Pinocchio puts it at configuration q."""
    import numpy as np
    import pinocchio as pin

    from planner.characters import load_character

    model = load_character("talos").model
    data = model.createData()
    pin.forwardKinematics(model, data, np.asarray(q, float))
    want = data.oMi[model.getJointId(joint)].homogeneous
    got = np.asarray(matrix, float).reshape(4, 4).T     # three.js: column-major
    return bool(np.allclose(got, want, atol=1e-6))


def _scrub(page, k: int) -> None:
    """Drag the timeline's slider to frame k (the input events a drag makes)."""
    page.eval_on_selector("#tl-scrub", """(el, k) => { el.value = String(k);
        el.dispatchEvent(new Event('input', {bubbles: true})); }""", k)


def test_timeline_deep_link_scrub_step_speed_and_back_to_live(server, browser, session):
    page, errors = session
    gid = page.evaluate("location.pathname.split('/').pop()")
    if not page.evaluate("window.twister.moves.length"):   # run alone: play move 0 by the API
        token = page.evaluate(f"localStorage.getItem('twister.token.{gid}')")
        httpx.post(f"{server.url}/api/games/{gid}/moves", timeout=120,
                   headers={"Authorization": f"Bearer {token}"}).raise_for_status()
    motion = httpx.get(f"{server.url}/api/games/{gid}/moves/0/motion", timeout=60).json()
    if not motion["q"]:
        pytest.skip("move 0 has no frames")
    rate, n = motion["rate"], len(motion["q"])
    joint = "/twister/players/0/leg_left_4_joint"
    tl = browser.new_page()
    errs = _watch_errors(tl)
    # the deep link opens move 0 held at t = 1 s
    tl.goto(f"{server.url}/games/{gid}?turn=0&t=1", wait_until="load")
    tl.wait_for_function("() => window.twister.timeline.clip && window.twister.stats.scene", timeout=60000)
    tl.wait_for_timeout(300)
    assert tl.evaluate("window.twister.timeline.frame") == round(1.0 * rate)
    # both robots are drawn (their meshes came with the scene while the move was held)
    meshes = tl.evaluate("""() => [0, 1].map((i) => { let c = 0;
        viewNode(`/twister/players/${i}`).object.traverse((o) => { if (o.isMesh) c++; }); return c; })""")
    assert min(meshes) > 10, meshes
    assert tl.is_visible("#timeline") and "1.00 /" in tl.inner_text("#tl-time")
    assert tl.is_hidden("#tl-pause-live")   # no live move to pause
    at_1s = _joint_matrix(tl, joint)
    assert _drawn_at(at_1s, motion["q"][round(rate)])
    # a frame step moves the pose by one frame; the slider follows
    tl.click("#tl-next")
    assert tl.evaluate("window.twister.timeline.frame") == round(rate) + 1
    assert tl.input_value("#tl-scrub") == str(round(rate) + 1)
    tl.click("#tl-prev")
    assert _joint_matrix(tl, joint) == at_1s
    # scrubbing to the end is the pose the move ended in; to the start, where it began
    _scrub(tl, n - 1)
    assert tl.evaluate("window.twister.timeline.frame") == n - 1
    assert _drawn_at(_joint_matrix(tl, joint), motion["q"][-1])
    _scrub(tl, 0)
    assert _drawn_at(_joint_matrix(tl, joint), motion["q"][0])
    assert not _drawn_at(_joint_matrix(tl, joint), motion["q"][-1])
    # played at 2x from the start: over in about half the move's duration
    tl.select_option("#tl-speed", "2")
    tl.evaluate("window.twister.timeline.trace = []")
    t0 = tl.evaluate("performance.now()")
    tl.click("#tl-play")
    tl.wait_for_function("() => !window.twister.timeline.playing", timeout=60000, polling=50)
    took = (tl.evaluate("performance.now()") - t0) / 1000
    duration = (n - 1) / rate
    assert took >= duration / 2 - 0.1, (took, duration)
    # frames came due at twice the motion's rate (however slowly this browser draws them)
    trace = tl.evaluate("window.twister.timeline.trace")
    (ta, ka), (tb, kb) = trace[0], trace[-1]
    assert tb - ta > 300 and abs((kb - ka) / ((tb - ta) / 1000) - 2 * rate) < 0.1 * rate, trace
    assert tl.evaluate("window.twister.timeline.frame") == n - 1
    tl.screenshot(path=str(ARTIFACTS / "browser-timeline.png"))
    tl.click("#tl-live")
    tl.wait_for_function("() => !window.twister.timeline.holding", timeout=10000)
    assert tl.is_hidden("#timeline")
    tl.close()
    assert not errs, errs


def test_phone_layout_390x844(server, browser, session):
    page, _ = session
    phone = browser.new_page()
    phone.set_viewport_size({"width": 390, "height": 844})
    errors = _watch_errors(phone)
    phone.goto(page.url, wait_until="load")
    phone.wait_for_function("() => window.twister && window.twister.stats.scene", timeout=60000)
    width = phone.evaluate("document.documentElement.scrollWidth")
    assert width <= 390, width                       # no sideways scrolling
    view = phone.locator("#view").bounding_box()
    panel = phone.locator("aside").bounding_box()
    canvas = phone.locator("#meshcat-pane canvas").bounding_box()
    assert view["width"] <= 390 and canvas["width"] <= 391 and canvas["height"] >= 300
    assert panel["y"] >= view["y"] + view["height"] - 1   # the panel below the view
    spin = phone.locator("#spin").bounding_box()
    assert spin and spin["x"] + spin["width"] <= 390
    phone.screenshot(path=str(ARTIFACTS / "browser-phone-390x844.png"), full_page=True)
    phone.close()
    assert not errors, errors


def _invite_links(page) -> list[str]:
    page.wait_for_selector("#invites:not([hidden])", timeout=60000)
    return [page.input_value(f"#invite-{i}") for i in (0, 1)]


def _open(page, url) -> None:
    page.goto(url, wait_until="load")
    page.wait_for_function("() => window.twister && window.twister.state", timeout=60000)


def test_invite_links_play_one_side_and_watchers_see_it_live(server, second_browser, session):
    page, errors = session
    links = _invite_links(page)
    assert all("#token=p" in link for link in links)
    gid = page.evaluate("location.pathname.split('/').pop()")
    state = httpx.get(f"{server.url}/api/games/{gid}").json()["state"]
    if state["status"] != "playing":
        pytest.skip("the session's game is over")
    me, other_side = state["to_move"], 1 - state["to_move"]
    # the creating browser keeps its tokens: after a reload the same links, and it still plays
    page.reload(wait_until="load")
    page.wait_for_function("() => window.twister && window.twister.stats.scene", timeout=60000)
    assert _invite_links(page) == links
    assert page.is_visible("#play") and page.is_hidden("#spectator") and page.is_hidden("#waiting")
    other = second_browser.new_page()
    errs = _watch_errors(other)
    try:
        # the invited player of the side not to move: waits, cannot spin, token kept, link cleaned
        _open(other, links[other_side])
        assert other.evaluate("location.hash") == ""
        assert other.is_visible("#waiting") and other.is_hidden("#play") and other.is_hidden("#invites")
        other.locator("body").press("Space")
        other.wait_for_timeout(300)
        assert other.evaluate("window.twister.computing") is None
        # ... and the server refuses that side's move on the other's turn, naming the field
        refused = other.evaluate("""async (gid) => {
            const token = localStorage.getItem(`twister.token.${gid}`);
            const r = await fetch(`/api/games/${gid}/moves`, {method: 'POST',
                headers: {'Authorization': `Bearer ${token}`, 'Content-Type': 'application/json'}, body: '{}'});
            return [r.status, await r.json(), token]; }""", gid)
        assert refused[0] == 403 and refused[1]["field"] == "Authorization", refused
        assert f"it is player {me}'s turn" in refused[1]["message"] and refused[2].startswith(f"p{other_side}.")
        assert httpx.get(f"{server.url}/api/games/{gid}").json()["state"]["turn"] == state["turn"]
        # that browser's own side, after a reload too
        other.reload(wait_until="load")
        other.wait_for_function("() => window.twister && window.twister.state", timeout=60000)
        assert other.is_visible("#waiting") and other.is_hidden("#play")
        # the invited player to move gets the controls (a page of its own: not a fragment change)
        other.goto("about:blank")
        _open(other, links[me])
        assert other.is_visible("#play") and other.is_hidden("#waiting")
        # a watcher without a token sees the game, without controls
        other.evaluate(f"localStorage.removeItem('twister.token.{gid}')")
        other.goto(page.url, wait_until="load")
        other.wait_for_function("() => window.twister && window.twister.stats.scene", timeout=60000)
        assert other.is_visible("#spectator") and other.is_hidden("#play")
    finally:
        other.close()
    assert not errs, errs


def test_an_invite_link_opened_by_the_creator_keeps_its_game_token(server, browser):
    """The creating browser following one of its own invite links (to check it, say) keeps
    the game's token: it still plays both sides and shows the links, after a reload too."""
    page = browser.new_page()
    errors = _watch_errors(page)
    _create(page, server, 5)
    gid = page.evaluate("location.pathname.split('/').pop()")
    token = page.evaluate(f"localStorage.getItem('twister.token.{gid}')")
    links = _invite_links(page)
    page.goto("about:blank")
    _open(page, links[1])
    assert page.evaluate("location.hash") == ""
    assert page.evaluate(f"localStorage.getItem('twister.token.{gid}')") == token
    assert "plays both sides" in page.inner_text("#invite-note")
    page.reload(wait_until="load")
    page.wait_for_function("() => window.twister && window.twister.state", timeout=60000)
    assert _invite_links(page) == links and page.is_visible("#play") and page.is_hidden("#waiting")
    page.close()
    assert not errors, errors


# Every family of reasons the planner gives for a draw it could not play: (a piece of its
# wording, as it stands in planner/, an instance of it, what the game-over screen says)
REASONS = [
    ("no free dot of that colour", "no free dot of that colour",
     "every dot of that colour was taken or under the other player"),
    ("no reachable dot of that colour", "no reachable dot of that colour", "could not reach a free dot of that colour"),
    ("out of reach of", "out of reach of left_foot (0.81 m away, limbs reach 0.74 m)",
     "could not reach a free dot of that colour"),
    ("is already there", "left_foot is already there", "that limb was already on that dot"),
    ("occupied by", "occupied by the other player's lf_foot", "that dot was taken"),
    ("blocked by the other player", "blocked by the other player", "the other player was over that dot"),
    ("no contact left to stand on", "no contact left to stand on while the effector moves",
     "the other limbs could not hold it up while this one moved"),
    ("no static COM on the other contacts", "no static COM on the other contacts within reach of red-3",
     "the other limbs could not hold it up while this one moved"),
    ("no static support without it", "no static support without it", "the other limbs could not hold it up without this one"),
    ("offer no static support without it", "the remaining contacts offer no static support without it (a COM region 3 cm deep)",
     "the other limbs could not hold it up without this one"),
    ("no static COM within reach", "no static COM within reach", "could not find a balanced stance with the limb there"),
    ("no static COM within reach of every contact", "no static COM within reach of every contact",
     "could not find a balanced stance with the limb there"),
    ("cm to the other player", "closer than 3 cm to the other player", "would have come closer than 3 cm to the other player"),
    ("the other character", "arm_left_4_link_0 collides with the other character (base_link, -2.0 mm)",
     "would have hit the other player"),
    ("the other character", "collision with the other character (-4.1 mm) on 3 frames", "would have hit the other player"),
    ("itself", "leg_left_3_link_0 collides with itself (leg_right_3_link_0, -1.2 mm)", "its limbs would have hit each other"),
    ("collision with ", "collision with itself (-2.0 mm) on 5 frames", "its limbs would have hit each other"),
    ("an obstacle", "gripper_right_fingertip_3_link_0 collides with an obstacle (mat, -0.3 mm)", "would have hit the mat"),
    ("collision with ", "collision with mat (-3.2 mm) on 12 frames", "would have hit the mat"),
    ("an obstacle", "collision with an obstacle (-3.2 mm) on 12 frames", "would have hit the mat"),
    ("the root still penetrates", "the root still penetrates 12 mm after adaptation (no progress); COM tracking error 2.1 cm",
     "would have hit the mat"),
    ("clear of the mat", "lifted effector only 41 mm clear of the mat", "could not lift the limb clear of the mat"),
    ("into the mat", "a foot or hand sinks 2.5 mm into the mat", "a hand or foot would have pushed into the mat"),
    ("has no time to reach its contact", "left_foot, right_hand has no time to reach its contact (under 0.4 s)",
     "had no time to reach the dot"),
    ("cannot reach its contact", "right_hand cannot reach its contact (12.3 mm off)", "could not reach the dot with that limb"),
    ("held back by", "left_foot cannot reach its contact (3.2 mm off), held back by leg_left_1_link against "
     "leg_right_1_link (4 mm)", "could not reach the dot with that limb"),
    ("off target", "touch-down 5.1 mm off target", "could not reach the dot with that limb"),
    ("never landed", "left_foot never landed (tracking stopped at 2.10 s of 4.00 s)", "could not reach the dot with that limb"),
    ("joint limits exceeded", "joint limits exceeded", "its joints could not bend that far"),
    ("joint accelerations of", "joint accelerations of 41 rad/s^2 (at most 40)", "would have had to move too jerkily"),
    ("stance contacts drift", "stance contacts drift 3.4 mm", "its other hands and feet would have slipped on their dots"),
    ("tracking stopped at", "stance contacts drift 3.4 mm (tracking stopped at 1.00 s of 3.00 s)",
     "its other hands and feet would have slipped on their dots"),
    ("out of dynamic balance", "the motion is out of dynamic balance on 4 frames (worst at t = 1.20 s)",
     "would have lost its balance on the way"),
    ("leaves its support by", "the body's COM leaves its support by 12 mm while the limb is in the air (t = 1.20 s)",
     "would have lost its balance on the way"),
    ("the IK failed on", "the IK failed on 3 frames", "could not find a posture for its whole body on the way"),
    ("COM tracking error", "COM tracking error 2.1 cm (tracking stopped at 2.54 s of 6.61 s)",
     "could not keep its balance on the way"),
    ("COM height tracking error", "COM height tracking error 2.5 cm", "could not keep its balance on the way"),
    ("tracking failed", "tracking failed (tracking stopped at 0.50 s of 3.00 s)", "could not keep its balance on the way"),
    ("the motion could not be tracked", "the motion could not be tracked", "could not keep its balance on the way"),
    ("no COM trajectory: ", "no COM trajectory: goal COM of phase 1 is outside its kinematic polytope",
     "found no balanced way for its body to get there"),
    ("start COM is outside the kinematic polytope", "no COM trajectory: start COM is outside the kinematic polytope "
     "of the first phase", "found no balanced way for its body to get there"),
    ("no COM trajectory in dynamic equilibrium", "no COM trajectory in dynamic equilibrium while the limb is in the air",
     "found no balanced way for its body to get there"),
    ("COM outside its region", "COM outside its region", "could not find a balanced posture with the limb there"),
    ("COM cannot reach its target", "COM cannot reach its target (8.2 mm off)",
     "could not find a balanced posture with the limb there"),
    ("posture not in static equilibrium", "posture not in static equilibrium",
     "could not find a balanced posture with the limb there"),
    ("no whole-body posture", "no whole-body posture", "could not find a posture for its whole body there"),
]


def test_planner_reasons_read_as_player_words(browser):
    """static/words.js reasonWords, run in the browser: every family of the planner's reasons
    has its player words (none falls to the catch-all, none keeps planner jargon), every rule
    of the table is used, and each family's wording is still the planner's (a reworded
    reason would slip past the table)."""
    source = "\n".join(p.read_text() for p in (Path(__file__).resolve().parents[2] / "planner").rglob("*.py"))
    stale = [piece for piece, _, _ in REASONS if piece not in source]
    assert not stale, f"the planner no longer words these reasons so: {stale}"
    page = browser.new_page()
    page.goto("about:blank")
    page.add_script_tag(path=str(Path(__file__).resolve().parents[2] / "static" / "words.js"))
    out = page.evaluate("""(reasons) => {
        const used = new Set();
        const words = reasons.map((r) => {
            const low = r.toLowerCase();
            used.add(REASON_WORDS.findIndex(([p]) => p.test(low)));
            return reasonWords(r); });
        return {words, unused: REASON_WORDS.map((_, k) => k).filter((k) => !used.has(k)),
                fallback: reasonWords("something the planner never said"), empty: reasonWords(null),
                attempt: attemptWords({effector: "left_foot", colour: "red", action: "place",
                                       result: "no reachable dot of that colour"}),
                // the limb that cannot reach its contact is one it stands on
                stance: attemptWords({effector: "right_hand", colour: "yellow", action: "place",
                    result: "left_foot cannot reach its contact (9.6 mm off), held back by a against b (-84 mm)"}),
                drawn: reasonWords("right_hand cannot reach its contact (9.6 mm off)", "right_hand"),
                lift: attemptWords({effector: "left_foot", colour: null, action: "lift",
                                    result: "no static support without it"})}; }""",
                        [r for _, r, _ in REASONS])
    page.close()
    got = {r: w for (_, r, _), w in zip(REASONS, out["words"])}
    want = {r: w for _, r, w in REASONS}
    assert got == want
    for words in got.values():
        assert not any(j in words for j in ("_", "mm", "COM", "IK", "effector", "contact")), words
    assert not out["unused"], f"rules of REASON_WORDS no sample uses: {out['unused']}"
    assert out["fallback"] == out["empty"] == "found no way to move there"
    assert out["attempt"] == "left foot on red: could not reach a free dot of that colour"
    assert out["stance"] == "right hand on yellow: could not keep its left foot on its dot"
    assert out["drawn"] == "could not reach the dot with that limb"
    assert out["lift"] == "lift the left foot: the other limbs could not hold it up without this one"


def _extent(page, player: int) -> dict:
    """The player's lowest and highest mesh points and the mat's top (world z, from every
    vertex the viewer draws), and its model's root transform (column-major)."""
    return page.evaluate("""(i) => {
        const T = MeshCat.THREE, v = new T.Vector3();
        const world = new T.Matrix4().copy(window.twister.viewer.scene.matrixWorld).invert();
        const zs = (path) => { const node = viewNode(path).object; node.updateMatrixWorld(true);
            let low = Infinity, high = -Infinity;
            node.traverse((o) => { const p = o.isMesh && o.geometry.attributes.position; if (!p) return;
                const m = new T.Matrix4().multiplyMatrices(world, o.matrixWorld);
                for (let k = 0; k < p.count; k++) { const z = v.fromBufferAttribute(p, k).applyMatrix4(m).z;
                    low = Math.min(low, z); high = Math.max(high, z); } });
            return [low, high]; };
        const [low, high] = zs(`/twister/players/${i}`), group = viewNode(`/twister/players/${i}`).object;
        group.updateMatrix();
        return {low, high, mat: zs('/twister/mat/base')[1], matrix: Array.from(group.matrix.elements)}; }""", player)


def _rotation(matrix):
    """(angle, unit axis) of a column-major 4x4 transform's rotation."""
    import numpy as np

    r = np.asarray(matrix, float).reshape(4, 4).T[:3, :3]
    angle = math.acos(max(-1.0, min(1.0, (np.trace(r) - 1) / 2)))
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return angle, axis / (np.linalg.norm(axis) or 1.0)


def test_game_over_says_who_fell_keeps_the_mat_and_offers_a_rematch(server, browser):
    # seed 14 without respins: Talos's first draw has no solution, so he falls at once
    g = httpx.post(f"{server.url}/api/games", json={"seed": 14, "max_respins": 0}, timeout=60).json()
    page = browser.new_page()
    errors = _watch_errors(page)
    _open_as_creator(page, server, g)
    joint = "/twister/players/0/leg_left_4_joint"
    before = _joint_matrix(page, joint)
    upright = _extent(page, 0)
    assert upright["high"] - upright["low"] > 1.0 and abs(upright["low"] - upright["mat"]) < 0.01   # standing
    page.locator("body").press("Space")
    page.wait_for_function("() => window.twister.state.status === 'finished'", timeout=120000)
    status = page.inner_text("#status")
    assert status.startswith("Game over. Talos could not move and fell: HyQ wins.")
    assert "illustration, not a planned motion" in status
    # the fall, drawn by the page: the whole model tipped over an edge of its feet onto the mat
    page.wait_for_function("() => window.twister.fall.done", timeout=60000)
    fall = page.evaluate("window.twister.fall")
    assert fall["player"] == 0 and fall["animate"]
    (t0, s0), (t1, s1) = fall["frames"][0], fall["frames"][-1]
    assert s0 < 0.2 and s1 == 1 and t1 - t0 >= 1000 * 0.95, fall["frames"]   # over about a second
    fallen = _extent(page, 0)
    angle, axis = _rotation(fallen["matrix"])
    assert angle > math.radians(60) and abs(axis[2]) < 1e-6, (angle, axis)   # about a horizontal axis
    pivot = fall["plan"]["pivot"]
    assert abs(pivot[2] - upright["low"]) < 1e-6   # the axis runs along the mat, through the feet
    assert fallen["low"] >= fallen["mat"] - 1e-3, fallen         # on the mat, not under it
    assert fallen["high"] - fallen["mat"] < 0.5 * (upright["high"] - upright["mat"]), fallen   # lying
    print(f"\nfall: {math.degrees(angle):.0f} deg about {axis.round(3).tolist()}, lowest point "
          f"{1000 * (fallen['low'] - fallen['mat']):.1f} mm above the mat, top {fallen['high'] - fallen['mat']:.2f} m "
          f"(standing {upright['high'] - upright['mat']:.2f} m), frames {fall['frames']}")
    # why, in player words behind a toggle; the planner's own words behind a further one
    fell = page.evaluate("window.twister.moves.find((m) => m.outcome === 'fell')")
    assert page.is_hidden(".why-draws")
    page.click(".why > summary")
    lines = page.locator(".why-draws li").all_inner_texts()
    assert len(lines) == len(fell["attempts"]) >= 1
    for line, a in zip(lines, fell["attempts"]):
        limb = a["effector"].replace("_", " ")
        words = page.evaluate("(a) => reasonWords(a.result, a.effector)", a)
        assert line == f"{limb} on {a['colour']}: {words}", (line, a)
        assert words != "found no way to move there" and a["result"] not in line, (line, a)
    reason = httpx.get(f"{server.url}/api/games/{g['id']}", timeout=60).json()["state"]["result"]["reason"]
    assert page.is_hidden(".planner-reason")
    page.click(".planner-details > summary")
    assert page.inner_text(".planner-reason") == reason and fell["attempts"][0]["result"] in reason
    assert page.is_visible("#mat") and page.is_hidden("#spin")   # the mat as it ended
    final = httpx.get(f"{server.url}/api/games/{g['id']}", timeout=60).json()["state"]
    contacts = sum(d is not None for p in final["players"] for d in p["contacts"].values())
    assert page.locator("#mat button[data-status=taken]").count() == contacts
    assert _joint_matrix(page, joint) == before   # the final posture, tipped as a whole
    page.screenshot(path=str(ARTIFACTS / "browser-game-over.png"))
    # a page opened after the fall shows the fallen robot lying there at once
    page.reload(wait_until="load")
    page.wait_for_function("() => window.twister && window.twister.stats.scene && window.twister.fall.done",
                           timeout=60000)
    assert page.evaluate("window.twister.fall.animate") is False
    again = _extent(page, 0)
    assert max(abs(x - y) for x, y in zip(again["matrix"], fallen["matrix"])) < 1e-5
    assert again["low"] >= again["mat"] - 1e-3
    page.click("#rematch")
    page.wait_for_url(lambda url: g["id"] not in url, timeout=60000)
    new_id = page.evaluate("location.pathname.split('/').pop()")
    st = httpx.get(f"{server.url}/api/games/{new_id}", timeout=60).json()["state"]
    assert st["seed"] == 15 and st["options"]["max_respins"] == 0 and st["turn"] == 0   # the next seed
    page.wait_for_function("() => window.twister && window.twister.state", timeout=60000)
    assert page.is_visible("#spin")             # this browser plays the rematch
    page.close()
    assert not errors, errors


def test_a_refused_move_leaves_the_game_and_a_respun_move_says_why(server, browser):
    from tests.games import refused_effector_draw

    seed, effector, colour, _ = refused_effector_draw()
    page = browser.new_page()
    errors = _watch_errors(page)
    _create(page, server, seed)
    # a chosen dot out of reach: marked so before the click, and refused with the reason,
    # clicked on the 3D mat (seen from the top)
    page.check("input[name=effector][value=left_foot]")
    page.wait_for_function("() => document.querySelector(\"button[data-dot='red-5']\").dataset.status"
                           " === 'unreachable'", timeout=60000)
    page.click("[data-camera=top]")
    _rendered(page)
    x, y = _screen_px(page, "red-5")
    page.mouse.click(x, y)
    assert page.evaluate("window.twister.lastPick") == "red-5"
    page.wait_for_function("() => document.querySelector('#error').textContent.includes('no solution')",
                           timeout=60000)
    err = page.inner_text("#error")
    assert err.startswith("dot: ") and "red-5" in err and "reach" in err and "unchanged" in err
    assert page.evaluate("window.twister.moves.length") == 0
    assert page.evaluate("window.twister.lastError.error") == "infeasible"
    assert page.inner_text("#status").startswith("Turn 0")
    # a limb on the spinner's colour that fails, respins asked: the page says why
    page.check(f"input[name=effector][value={effector}]")
    page.check("#respin")
    page.click("#play-effector")
    page.wait_for_function("() => window.twister.moves.length >= 1", timeout=120000)
    move = page.evaluate("window.twister.moves[0]")
    assert move["attempts"][0]["effector"] == effector and move["attempts"][0]["colour"] == colour
    if move["outcome"] == "fell":
        pytest.skip("no respin of this draw had a solution either")
    why = move["respun_because"]["reason"]
    row = page.inner_text("#moves tr[data-turn='0']")
    assert "spun again: " in row and why in row
    assert why in page.inner_text("#spin-info")
    page.locator("aside").screenshot(path=str(ARTIFACTS / "browser-respun-move.png"))
    page.close()
    assert not errors, errors


def test_the_page_reconnects_and_resyncs_after_a_server_restart(server, session):
    page, errors = session
    turn = page.evaluate("window.twister.state.turn")
    server.stop()
    page.wait_for_selector("#connection:not([hidden])", timeout=10000)
    assert "reconnecting" in page.inner_text("#connection")
    page.screenshot(path=str(ARTIFACTS / "browser-reconnecting.png"))
    server.start()
    page.wait_for_function("() => window.twister.online && window.twister.reconnects >= 1", timeout=60000)
    page.wait_for_function("() => window.twister.stats.scene", timeout=60000)
    assert page.evaluate("window.twister.state.turn") == turn
    assert "Failed to fetch" not in page.inner_text("aside")
    assert page.is_hidden("#connection")
    assert not errors, errors
