"use strict";
// The page's own timeline for any move: play/pause, scrub, frame step, speed 0.25x-2x. It
// plays the move's packed view (GET .../moves/{turn}/view) in this page only; while it holds
// the view, the stream's poses are not drawn, and "Back to live" puts the present back.
const TL = {clip: null, frame: 0, playing: false, speed: 1, holding: false, plays: 0, clips: new Map(),
            trace: []};

function splitBundles(buffer) {
  // the body: length-prefixed bundles, each itself length-prefixed messages (meshcat-link.js)
  return unbundle(buffer).map((b) => unbundle(b.buffer));
}

async function loadClip(turn) {
  if (TL.clips.has(turn)) return TL.clips.get(turn);
  const resp = await fetch(`${gamePath}/moves/${turn}/view`);
  if (!resp.ok) throw new Error((await resp.json().catch(() => ({}))).message || `no move ${turn}`);
  const [overlay, ...frames] = splitBundles(await resp.arrayBuffer());
  const plain = Math.min(...frames.map((f) => f.length));
  // frames where the contact phase changes start with the regions' visibility messages
  const prefixAt = [];
  let last = -1;
  frames.forEach((f, k) => { if (f.length > plain) last = k; prefixAt.push(last); });
  const clip = {turn, rate: Number(resp.headers.get("X-Frame-Rate")) || 50,
                player: Number(resp.headers.get("X-Player")), overlay, frames, plain, prefixAt};
  TL.clips.set(turn, clip);
  if (TL.clips.size > 8) TL.clips.delete(TL.clips.keys().next().value);   // ~1.3 MB each
  return clip;
}

function applyMessages(msgs) { for (const m of msgs) app.viewer.handle_command_bytearray(m); }

// Draw frame k of the held clip (the regions of the phase in force included).
function seek(k) {
  const c = TL.clip;
  if (!c || !c.frames.length) return;
  k = Math.max(0, Math.min(c.frames.length - 1, Math.round(k)));
  TL.frame = k;
  const p = c.prefixAt[k];
  if (p >= 0 && p !== k) applyMessages(c.frames[p].slice(0, c.frames[p].length - c.plain));
  applyMessages(c.frames[k]);
  renderTimeline();
}

async function holdMove(turn, frame = 0) {
  const clip = await loadClip(turn);
  pause();
  TL.clip = clip;
  TL.holding = true;
  applyMessages(clip.overlay);
  seek(frame);
  if (typeof viewUpdate === "function") viewUpdate();
  $("timeline").hidden = false;
  $("tl-pause-live").hidden = true;
  return clip;
}

// The held clip's overlay and frame again, after scene updates from the stream.
function redrawHeld() {
  if (!TL.holding || !TL.clip) return;
  applyMessages(TL.clip.overlay);
  seek(TL.frame);
  if (typeof viewUpdate === "function") viewUpdate();
}

function play() {
  const c = TL.clip;
  if (!c) return;
  if (TL.frame >= c.frames.length - 1) seek(0);
  TL.playing = true;
  TL.plays += 1;
  highlightMove(app.moves.find((m) => m.turn === c.turn));
  TL.t0 = performance.now() - (TL.frame / c.rate) * 1000 / TL.speed;
  requestAnimationFrame(tick);
  renderTimeline();
}

function tick(now) {
  const c = TL.clip;
  if (!TL.playing || !c) return;
  const k = Math.floor(((now - TL.t0) / 1000) * TL.speed * c.rate);
  TL.trace.push([now, k]);   // when each frame was due (the browser test reads the speed off it)
  if (TL.trace.length > 2000) TL.trace.shift();
  if (k >= c.frames.length - 1) { seek(c.frames.length - 1); pause(); return; }
  if (k !== TL.frame) seek(k);
  requestAnimationFrame(tick);
}

function pause() {
  if (TL.playing) highlightMove(null);
  TL.playing = false;
  renderTimeline();
}

function step(d) { pause(); seek(TL.frame + d); }

function setSpeed(v) {
  const c = TL.clip;
  TL.speed = v;
  if (TL.playing && c) TL.t0 = performance.now() - (TL.frame / c.rate) * 1000 / TL.speed;
  renderTimeline();
}

// The present: the replayed player's pose after its latest move, the latest move's overlay.
async function backToLive() {
  pause();
  const c = TL.clip;
  TL.holding = false;
  TL.clip = null;
  $("timeline").hidden = true;
  if (!c) return;
  const mine = app.moves.filter((m) => m.player === c.player && m.outcome !== "fell").map((m) => m.turn);
  const latest = app.moves.filter((m) => m.outcome !== "fell").map((m) => m.turn);
  if (mine.length) { const own = await loadClip(Math.max(...mine)); applyMessages(own.frames[own.frames.length - 1]); }
  if (latest.length) applyMessages((await loadClip(Math.max(...latest))).overlay);
  if (typeof viewUpdate === "function") viewUpdate();
}

// Play a move from its start (the Replay buttons, R).
async function replayLocal(turn) {
  try { await holdMove(turn, 0); play(); } catch (e) { showError(e); }
}

// Pause during a live move: hold it at the frame the stream has reached.
async function pauseLive() {
  const ev = app.stats.lastPlayback;
  if (!ev || ev.replay) return;
  const frame = app.stats.frames - (app.stats.framesAtPlayback || 0);
  await holdMove(ev.turn, frame);
}

function renderTimeline() {
  const c = TL.clip;
  if (!c) return;
  const n = c.frames.length;
  const m = app.moves.find((x) => x.turn === c.turn);
  text($("tl-title"), `Move ${c.turn}` + (m ? ` (${characterWords(m.character)})` : ""));
  const slider = $("tl-scrub");
  slider.max = String(n - 1);
  slider.value = String(TL.frame);
  text($("tl-time"), `${(TL.frame / c.rate).toFixed(2)} / ${((n - 1) / c.rate).toFixed(2)} s`);
  const pp = $("tl-play");
  pp.textContent = TL.playing ? "Pause" : "Play";
  pp.setAttribute("aria-pressed", String(TL.playing));
}

function buildTimeline() {
  $("tl-play").addEventListener("click", () => (TL.playing ? pause() : play()));
  $("tl-prev").addEventListener("click", () => step(-1));
  $("tl-next").addEventListener("click", () => step(1));
  // the value first: pause() redraws the slider at the frame held so far
  $("tl-scrub").addEventListener("input", (ev) => { const k = Number(ev.target.value); pause(); seek(k); });
  $("tl-speed").addEventListener("change", (ev) => setSpeed(Number(ev.target.value)));
  $("tl-live").addEventListener("click", backToLive);
  $("tl-pause-live").addEventListener("click", pauseLive);
}

// /games/{id}?turn=N&t=SECONDS opens move N held at that time.
async function openDeepLink() {
  const q = new URLSearchParams(location.search);
  if (!q.has("turn")) return;
  const turn = Number(q.get("turn")), t = Number(q.get("t") || 0);
  if (!Number.isInteger(turn) || turn < 0 || !isFinite(t)) return;
  try {
    const clip = await loadClip(turn);
    await holdMove(turn, Math.round(Math.max(0, t) * clip.rate));
  } catch (e) { showError(e); }
}
