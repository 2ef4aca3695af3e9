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
