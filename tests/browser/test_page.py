"""A real headless Chromium plays a turn on the game page and the viewer receives the poses."""
from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path

import pytest

from server.process import LiveServer

CHROMIUM = "/usr/bin/chromium"
ARTIFACTS = Path(__file__).resolve().parent.parent.parent / "test-artifacts"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]

pytestmark = pytest.mark.skipif(not os.path.exists(CHROMIUM),
                                reason=f"Debian's chromium is not installed at {CHROMIUM} "
                                       "(apt-get install chromium; .ci/run does it)")


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with LiveServer(tmp_path_factory.mktemp("db") / "browser.sqlite") as srv:
        yield srv


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    profile = tempfile.mkdtemp(prefix="twister-chromium-")
    with sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(
            profile, executable_path=CHROMIUM, headless=True, args=ARGS,
            viewport={"width": 1280, "height": 800})
        try:
            yield ctx
        finally:
            ctx.close()
            shutil.rmtree(profile, ignore_errors=True)


def _joint_matrix(page, path):
    return page.evaluate("""(path) => {
        const node = window.twister.viewer.scene_tree.find(path.split('/').filter(Boolean));
        return node.object ? Array.from(node.object.matrix.elements) : null; }""", path)


def test_create_a_game_play_a_turn_and_the_viewer_gets_the_poses(server, browser):
    ARTIFACTS.mkdir(exist_ok=True)
    page = browser.new_page()
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    # the page and the viewer satisfy the server's content security policy
    page.on("console", lambda m: "Content Security Policy" in m.text and errors.append(m.text))
    page.goto(server.url + "/", wait_until="load")
    page.wait_for_function("() => document.querySelectorAll('#player0 option').length >= 2", timeout=60000)
    page.select_option("#player0", "talos")
    page.select_option("#player1", "hyq")
    page.fill("#seed", "1")
    page.click("#create")
    page.wait_for_url("**/games/*", timeout=60000)
    page.wait_for_function("() => window.twister && window.twister.stats.scene", timeout=60000)
    # the meshes of both players reached the viewer
    joint = "/twister/players/0/leg_left_4_joint"
    before = _joint_matrix(page, joint)
    assert before is not None
    assert page.inner_text("#status").startswith("Turn 0")
    # keyboard: Space spins and plays
    page.locator("body").press("Space")
    page.wait_for_function("() => window.twister.moves.length >= 1", timeout=120000)
    move = page.evaluate("window.twister.moves[0]")
    frames = len(page.evaluate(f"fetch('/api/games/' + location.pathname.split('/').pop() + "
                               f"'/moves/0/motion').then(r => r.json()).then(m => m.q)"))
    if frames:
        page.wait_for_function("() => window.twister.stats.playbacksDone >= 1", timeout=60000)
        stats = page.evaluate("window.twister.stats")
        assert stats["frames"] >= frames
        after = _joint_matrix(page, joint)
        assert after != before  # the pose the viewer shows moved
    page.wait_for_timeout(300)
    page.screenshot(path=str(ARTIFACTS / "browser-game-after-turn.png"))
    text = page.inner_text("aside")
    assert "timings (ms)" in text and move["outcome"] in text
    assert not errors, errors
    if not frames:
        pytest.skip(f"the engine played no motion on this turn ({move['outcome']})")


def test_a_refused_move_leaves_the_game_and_a_respun_move_says_why(server, browser):
    from tests.games import refused_effector_draw

    seed, effector, colour, _ = refused_effector_draw()
    page = browser.new_page()
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(server.url + "/", wait_until="load")
    page.wait_for_function("() => document.querySelectorAll('#player0 option').length >= 2", timeout=60000)
    page.select_option("#player0", "talos")
    page.select_option("#player1", "hyq")
    page.fill("#seed", str(seed))
    page.click("#create")
    page.wait_for_url("**/games/*", timeout=60000)
    page.wait_for_function("() => window.twister && window.twister.state", timeout=60000)
    # a chosen dot out of reach: refused with the reason, nothing played
    page.check("input[name=effector][value=left_foot]")
    page.click("button[data-dot='red-5']")
    page.wait_for_function("() => document.querySelector('#error').textContent.includes('no solution')",
                           timeout=60000)
    err = page.inner_text("#error")
    assert err.startswith("dot: ") and "red-5" in err and "reach" in err and "unchanged" in err
    assert page.evaluate("window.twister.moves.length") == 0
    assert page.evaluate("window.twister.lastError.error") == "infeasible"
    assert page.inner_text("#status").startswith("Turn 0")
    # an effector on the spinner's colour that fails, respins asked: the page says why
    page.check(f"input[name=effector][value={effector}]")
    page.check("#respin")
    page.click("#play-effector")
    page.wait_for_function("() => window.twister.moves.length >= 1", timeout=120000)
    move = page.evaluate("window.twister.moves[0]")
    assert move["attempts"][0]["effector"] == effector and move["attempts"][0]["colour"] == colour
    if move["outcome"] == "fell":
        pytest.skip("no respin of this draw had a solution either")
    why = move["respun_because"]["text"]
    assert why.startswith(f"{effector} {colour}: ")
    row = page.inner_text("#moves tr[data-turn='0']")
    assert f"respun: {why}" in row
    assert f"respun: {why}" in page.inner_text("#spin-info")
    page.locator("aside").screenshot(path=str(ARTIFACTS / "browser-respun-move.png"))
    assert not errors, errors
