"use strict";
// The game's own view controls: camera presets, auto-fit, follow, overlay toggles. They act
// on the Meshcat viewer in this page only (the scene tree of server/scene.py), never on the
// server's scene, so each watcher picks their own view.
const VIEW = {follow: false, overlays: {}};
const OVERLAYS = [   // [id, label, default]
  ["com_curve", "planned body path (COM curve)", true],
  ["com_motion", "played body path", true],
  ["transitions", "transition points", true],
  ["support", "balance region", true],
  ["kinematic", "reach volume", false],
  ["seethrough", "see-through robots", false],
  ["meshcat", "Meshcat's own controls", false],
];

function viewNode(path) {
  try { return app.viewer.scene_tree.find(path.split("/").filter(Boolean)); } catch (e) { return null; }
}

function vec3(x, y, z) { return new MeshCat.THREE.Vector3(x, y, z); }

// Camera rig: /Cameras/default is the orbit centre (world frame); the camera sits at `offset`
// from it in three.js's y-up frame, i.e. world (x, y, z) -> (x, z, -y).
function setCamera(centre, offsetWorld) {
  const [x, y, z] = offsetWorld;
  const m = [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, centre[0], centre[1], centre[2], 1];
  app.viewer.handle_command({type: "set_transform", path: "/Cameras/default", matrix: new Float32Array(m)});
  app.viewer.handle_command({type: "set_property", path: "/Cameras/default/rotated/<object>",
                             property: "position", value: [x, z, -y]});
  VIEW.last = {centre, offset: offsetWorld};
}

// Centre and size of both players' bodies (world frame), from what the viewer draws.
function playersBox() {
  const node = viewNode("/twister/players");
  if (!node || !node.object) return null;
  const box = new MeshCat.THREE.Box3().setFromObject(node.object);
  if (box.isEmpty()) return null;
  // the scene is z-up inside Meshcat's y-up root: the root's rotation maps it back
  const root = app.viewer.scene;
  const inv = new MeshCat.THREE.Matrix4().copy(root.matrixWorld).invert();
  box.applyMatrix4(inv);
  const c = box.getCenter(vec3()), s = box.getSize(vec3());
  return {centre: [c.x, c.y, c.z], size: Math.max(s.x, s.y, s.z)};
}

function playerBase(i) {
  const p = app.state && app.state.players[i];
  return p ? [p.q[0], p.q[1], 0.4] : [0, 0, 0.4];
}

// Distance that fits `size` metres in the camera's vertical field of view, with a margin.
function fitDistance(size) {
  const fov = (app.viewer.camera.fov || 75) * Math.PI / 180;
  return Math.max(1.2, 0.75 * size / Math.tan(fov / 2));
}

function camera(preset) {
  const box = playersBox() || {centre: [0, 0, 0.4], size: 2.5};
  const d = fitDistance(box.size);
  VIEW.follow = preset === "follow";
  VIEW.preset = preset;
  const presets = {
    fit: () => setCamera(box.centre, [0.55 * d, -0.75 * d, 0.6 * d]),
    side: () => setCamera(box.centre, [0, -d, 0.35 * d]),
    top: () => setCamera(box.centre, [0.001, 0, 1.1 * d]),
    p0: () => setCamera(box.centre, [-d, 0, 0.45 * d]),   // behind player 0, who faces +x
    p1: () => setCamera(box.centre, [d, 0, 0.45 * d]),
    follow: () => followMover(),
  };
  (presets[preset] || presets.fit)();
  for (const b of document.querySelectorAll("[data-camera]")) {
    b.setAttribute("aria-pressed", String(b.dataset.camera === preset));
  }
}

// Follow: the orbit centre on the player moving (or to move), seen from behind them.
function followMover() {
  const st = app.state;
  if (!st) return;
  const i = (app.stats.lastPlayback && app.stats.playing) ? app.stats.lastPlayback.player : st.to_move;
  const c = playerBase(i);
  const side = i === 0 ? -1 : 1;
  setCamera(c, [side * 2.2, -1.2, 1.4]);
}

function applyOverlays() {
  const on = VIEW.overlays;
  for (const name of ["com_curve", "com_motion", "transitions"]) {
    const n = viewNode(`/twister/move/${name}`);
    if (n && n.object) n.object.visible = !!on[name];
  }
  const move = viewNode("/twister/move");
  if (move) {
    for (const [key, phase] of Object.entries(move.children || {})) {
      if (!key.startsWith("phase")) continue;
      for (const part of ["support", "kinematic"]) {
        const n = phase.children && phase.children[part];
        if (n && n.object) n.object.visible = !!on[part];
      }
    }
  }
  seeThrough(!!on.seethrough);
  const gui = document.querySelector("#view > .dg.main");
  if (gui && (gui.style.display === "block") !== !!on.meshcat) {
    gui.style.display = on.meshcat ? "block" : "none";
    // placed by hand, its folder starts closed and 0 px tall: opened when asked for
    if (on.meshcat) app.viewer.gui.open(); else app.viewer.gui.close();
  }
  app.viewer.set_dirty();
}

function seeThrough(on) {
  const node = viewNode("/twister/players");
  if (!node || !node.object) return;
  node.object.traverse((o) => {
    if (!o.material) return;
    if (o.userData.opacity === undefined) o.userData.opacity = o.material.opacity;
    o.material.transparent = on || o.userData.opacity < 1;
    o.material.opacity = on ? 0.35 : o.userData.opacity;
    o.material.needsUpdate = true;
  });
}

function buildViewPanel() {
  const box = $("overlays");
  for (const [id, label, dflt] of OVERLAYS) {
    VIEW.overlays[id] = dflt;
    const l = make("label", "check");
    const input = make("input");
    input.type = "checkbox"; input.id = `overlay-${id}`; input.checked = dflt;
    input.addEventListener("change", () => { VIEW.overlays[id] = input.checked; applyOverlays(); });
    l.append(input, document.createTextNode(` ${label}`));
    box.appendChild(l);
  }
  for (const b of document.querySelectorAll("[data-camera]")) {
    b.addEventListener("click", () => camera(b.dataset.camera));
  }
}

// Called by the page after each bundle and event that may have replaced overlay objects.
function viewUpdate() {
  if (VIEW.follow) followMover();
  applyOverlays();
  applyFall();   // a new scene or pose of the fallen player: it lies on the mat again
}

// -- dots picked in the 3D view: a click (not a drag) on a dot of the mat ---------------------
function dotAt(clientX, clientY) {
  const canvas = app.viewer.renderer.domElement;
  const r = canvas.getBoundingClientRect();
  const ndc = new MeshCat.THREE.Vector2(((clientX - r.left) / r.width) * 2 - 1, -((clientY - r.top) / r.height) * 2 + 1);
  const ray = new MeshCat.THREE.Raycaster();
  ray.setFromCamera(ndc, app.viewer.camera);
  const dots = viewNode("/twister/mat/dots");
  if (!dots) return null;
  const owner = new Map();
  const targets = [];
  for (const [id, node] of Object.entries(dots.children || {})) {
    if (!node.object) continue;
    node.object.traverse((o) => { owner.set(o, id); if (o.isMesh) targets.push(o); });
  }
  const hit = ray.intersectObjects(targets, false)[0];
  return hit ? owner.get(hit.object) : null;
}

function listenForDotClicks(onDot) {
  const canvas = app.viewer.renderer.domElement;
  let down = null;
  canvas.addEventListener("pointerdown", (ev) => { down = [ev.clientX, ev.clientY]; });
  // on the window, capturing: the orbit controls keep the canvas's own pointerup from us
  window.addEventListener("pointerup", (ev) => {
    // orbiting the camera is a drag: only a click picks
    if (!down || Math.hypot(ev.clientX - down[0], ev.clientY - down[1]) > 5) return;
    down = null;
    const dot = dotAt(ev.clientX, ev.clientY);
    if (dot) onDot(dot);
  }, true);
}

// -- the drawn dot stands out while its move plays: wider, raised, lit ----------------------
function highlightDot(id) {
  const prev = VIEW.highlighted;
  if (prev && prev !== id) markDot(prev, false);
  VIEW.highlighted = id || null;
  if (id) markDot(id, true);
  app.viewer.set_dirty();
}

function markDot(id, on) {
  const node = viewNode(`/twister/mat/dots/${id}`);
  if (!node || !node.object) return;
  // the cylinder's axis is its local y: 6x as tall (1.2 cm) and 1.3x as wide
  node.object.scale.set(on ? 1.3 : 1, on ? 6 : 1, on ? 1.3 : 1);
  node.object.traverse((o) => {
    if (o.material && o.material.emissive) o.material.emissive.setHex(on ? 0x555555 : 0x000000);
  });
}

// -- the moving limb glows while its move plays ------------------------------------------------
function highlightLimb(player, effector) {
  const prev = VIEW.limb;
  if (prev) glow(prev, false);
  VIEW.limb = null;
  const p = app.state && player !== null && player !== undefined ? app.state.players[player] : null;
  const joint = p && ((app.effectorJoints || {})[p.character] || {})[effector];
  if (!joint) return;
  VIEW.limb = `/twister/players/${player}/${joint}`;
  glow(VIEW.limb, true);
  app.viewer.set_dirty();
}

function glow(path, on) {
  const node = viewNode(path);
  if (!node || !node.object) return;
  node.object.traverse((o) => {
    if (o.material && o.material.emissive) o.material.emissive.setHex(on ? 0x806000 : 0x000000);
  });
}

function highlightMove(m) {
  highlightDot(m ? m.dot : null);
  highlightLimb(m ? m.player : null, m && m.spin ? m.spin.effector : null);
}

// -- the fall: an illustration, not a planned motion -----------------------------------------
// A player who cannot move falls, and the planner plans no fall: this page tips the player's
// whole model over the edge of what it stands on (the hull of its mesh points on the mat)
// nearest its centre of mass (the planner's, from the state), i.e. the side it leans to,
// about that horizontal edge, speeding up as a falling body does, until the first part of
// its body away from that edge reaches the mat; it then lies there, raised if a part would
// end under the mat. A page that opens the game after the fall shows that end at once.
const FALL = {player: null, animate: false, start: null, plan: null, done: false, frames: [], ticking: false};
const FALL_SECONDS = 1.0;
const FALL_SOLE = 0.01;        // m above the lowest point that still counts as standing on the mat
const FALL_FAR = 0.15;         // m from the edge: nearer parts (the feet on it) do not stop the fall
const FALL_MAX = 0.55 * Math.PI;   // rad, should no part reach the mat earlier

// Called on every render: the fallen player once the state says so, animated only if this
// page saw the game being played.
function noteFall(st, sawPlaying) {
  if (FALL.player !== null || st.status !== "finished") return;
  const i = st.players.findIndex((p) => p.fallen);
  if (i < 0) return;
  Object.assign(FALL, {player: i, animate: sawPlaying, start: null, plan: null, done: false, frames: []});
  applyFall();
}

function applyFall() {
  const i = FALL.player;
  const node = i === null ? null : viewNode(`/twister/players/${i}`);
  if (!node || !node.object) return;
  // one of its own moves replayed is drawn upright, as it was played
  const clip = TL.holding && TL.clip ? TL.clip.player : null;
  const live = app.stats.playing && app.stats.lastPlayback ? app.stats.lastPlayback.player : null;
  if (clip === i || live === i) { placeGroup(i, new MeshCat.THREE.Matrix4()); return; }
  if (!FALL.plan) FALL.plan = planFall(node.object, app.state.players[i]);
  if (!FALL.plan) return;
  if (FALL.start === null) FALL.start = FALL.animate ? performance.now() : -Infinity;
  const s = Math.min(1, (performance.now() - FALL.start) / 1000 / FALL_SECONDS);
  const m = fallMatrix(FALL.plan, s * s);   // an accelerating ease: angle grows with t^2
  placeGroup(i, m);
  if (!FALL.done) FALL.frames.push([Math.round(performance.now()), s]);   // the animation's, not every redraw's
  FALL.done = s >= 1;
  if (!FALL.done && !FALL.ticking) {
    FALL.ticking = true;
    requestAnimationFrame(() => { FALL.ticking = false; applyFall(); });
  }
}

function placeGroup(i, m) {
  app.viewer.handle_command({type: "set_transform", path: `/twister/players/${i}`, matrix: new Float32Array(m.elements)});
  app.viewer.set_dirty();
}

// The model's mesh points in the world frame (z up), the model upright as the state has it.
function modelPoints(group) {
  group.position.set(0, 0, 0); group.quaternion.identity(); group.scale.set(1, 1, 1);
  group.updateMatrixWorld(true);
  const toWorld = new MeshCat.THREE.Matrix4().copy(group.parent.matrixWorld).invert();
  const pts = [];
  const v = vec3();
  group.traverse((o) => {
    const pos = o.isMesh && o.geometry && o.geometry.attributes.position;
    if (!pos) return;
    const m = new MeshCat.THREE.Matrix4().multiplyMatrices(toWorld, o.matrixWorld);
    for (let k = 0; k < pos.count; k++) { v.fromBufferAttribute(pos, k).applyMatrix4(m); pts.push([v.x, v.y, v.z]); }
  });
  return pts;
}

function planFall(group, player) {
  const pts = modelPoints(group);
  if (!pts.length) return null;
  let low = Infinity;
  for (const p of pts) low = Math.min(low, p[2]);
  const feet = hull2d(pts.filter((p) => p[2] < low + FALL_SOLE));
  const c = player.com || centroid(pts);
  const {a, n} = tippingEdge(feet, c, player.heading || 0);
  const pivot = [a[0], a[1], low];
  const axis = vec3(-n[1], n[0], 0);   // z x n: the top tips toward n
  let angle = FALL_MAX;
  for (const p of pts) {
    const d = n[0] * (p[0] - pivot[0]) + n[1] * (p[1] - pivot[1]), h = p[2] - low;
    if (Math.hypot(d, h) < FALL_FAR) continue;
    // the angle at which this point reaches the mat's top (z = 0): h cos t - d sin t = -low
    const r = Math.hypot(d, h), t = Math.acos(Math.max(-1, Math.min(1, -low / r))) - Math.atan2(d, h);
    if (t > 0.05 && t < angle) angle = t;
  }
  const plan = {pivot, axis, angle, lift: 0, normal: n};
  const end = fallMatrix(plan, 1);
  let lowest = Infinity;
  for (const p of pts) lowest = Math.min(lowest, vec3(p[0], p[1], p[2]).applyMatrix4(end).z);
  plan.lift = Math.max(0, -lowest);
  return plan;
}

// Rotation by s * angle about the edge, and s of the final lift.
function fallMatrix(plan, s) {
  const T = MeshCat.THREE, [x, y, z] = plan.pivot;
  return new T.Matrix4().makeTranslation(x, y, z + s * plan.lift)
    .multiply(new T.Matrix4().makeRotationAxis(plan.axis, s * plan.angle))
    .multiply(new T.Matrix4().makeTranslation(-x, -y, -z));
}

// The edge of the support the COM is nearest to (or beyond): a point on it and its outward
// normal. One or two support points have no area: it falls toward the COM, else forward.
function tippingEdge(hull, c, heading) {
  if (hull.length >= 3) {
    let best = null;
    hull.forEach((a, k) => {
      const b = hull[(k + 1) % hull.length], dx = b[0] - a[0], dy = b[1] - a[1], l = Math.hypot(dx, dy);
      if (l < 1e-9) return;
      const n = [dy / l, -dx / l];   // outward for a counter-clockwise hull
      const out = n[0] * (c[0] - a[0]) + n[1] * (c[1] - a[1]);
      if (!best || out > best.out) best = {a, n, out};
    });
    if (best) return best;
  }
  const a = hull[0] || [c[0], c[1]];
  let n = [c[0] - a[0], c[1] - a[1]];
  if (hull.length === 2) {
    const u = [hull[1][0] - a[0], hull[1][1] - a[1]], l = Math.hypot(...u) || 1;
    const along = (n[0] * u[0] + n[1] * u[1]) / l / l;
    n = [n[0] - along * u[0], n[1] - along * u[1]];
  }
  const l = Math.hypot(...n);
  return {a, n: l > 1e-6 ? [n[0] / l, n[1] / l] : [Math.cos(heading), Math.sin(heading)]};
}

// Convex hull (x, y) of points, counter-clockwise (Andrew's monotone chain).
function hull2d(pts) {
  const p = pts.map((q) => [q[0], q[1]]).sort((u, v) => u[0] - v[0] || u[1] - v[1]);
  if (p.length < 3) return p;
  const cross = (o, a, b) => (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]);
  const half = (list) => {
    const out = [];
    for (const q of list) {
      while (out.length >= 2 && cross(out[out.length - 2], out[out.length - 1], q) <= 0) out.pop();
      out.push(q);
    }
    out.pop();
    return out;
  };
  return [...half(p), ...half(p.slice().reverse())];
}

function centroid(pts) {
  const s = pts.reduce((acc, p) => [acc[0] + p[0], acc[1] + p[1], acc[2] + p[2]], [0, 0, 0]);
  return s.map((x) => x / pts.length);
}
