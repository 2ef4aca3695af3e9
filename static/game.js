"use strict";
// The game page: the Meshcat view of the game (fed by our WebSocket) and the play panel.
const $ = (id) => document.getElementById(id);
const gameId = decodeURIComponent(location.pathname.split("/").filter(Boolean).pop());
const gamePath = `/api/games/${encodeURIComponent(gameId)}`;
// "p0.…"/"p1.…": a player's token plays that side only; the game's token plays both
const sideOf = (t) => (t && /^p[01]\./.test(t) ? Number(t[1]) : null);
// What this browser keeps of a game, in localStorage by its id, so that a reload finds it
// again: the token it plays with (twister.token.<id>) and, where the game was created, both
// players' tokens for the invite links (twister.players.<id>). An invite link carries a
// player's token in its fragment (never sent to the server): kept so, and taken out of the
// address bar -- except in the creator's browser, whose game token it would replace (leaving
// the creator one side and no links).
const invitedHere = (function takeInvite() {
  const m = location.hash.match(/token=([A-Za-z0-9_.-]+)/);
  if (!m) return false;
  history.replaceState(null, "", location.pathname + location.search);
  const held = localStorage.getItem(`twister.token.${gameId}`);
  if (held && sideOf(held) === null) return true;
  localStorage.setItem(`twister.token.${gameId}`, m[1]);
  return false;
})();
const token = localStorage.getItem(`twister.token.${gameId}`);
const mySide = sideOf(token);
const PLAYER_CLASS = ["p0", "p1"];
const PLAYER_COLOUR = ["orange", "blue"];

// What the page knows; window.twister is also what the browser test reads.
const app = window.twister = {
  timeline: TL, fall: FALL,
  state: null, computing: null, moves: [], effectors: {}, selected: null, ws: null, dots: null,
  online: true, reconnects: 0,
  stats: {bundles: 0, messages: 0, frames: 0, playing: false, playbacks: 0, playbacksDone: 0, scene: false},
  // per spin: key press, result (POST answer or stream event, the earlier), first drawn frame
  metrics: {spins: [], pending: null},
};

async function api(method, path, body) {
  const headers = {};
  if (body !== undefined) headers["Content-Type"] = "application/json";
  if (token) headers["Authorization"] = `Bearer ${token}`;
  let resp;
  try {
    resp = await fetch(path, {method, headers, body: body === undefined ? undefined : JSON.stringify(body)});
  } catch (e) {
    // the fetch itself failed: the server is down or restarting, not a refusal
    const err = new Error("the server cannot be reached; retrying");
    err.offline = true;
    setOnline(false);
    throw err;
  }
  const data = await resp.json().catch(() => ({}));
  if (!resp.ok) {
    const err = new Error(data.message || `${resp.status} ${resp.statusText}`);
    err.status = resp.status; err.field = data.field; err.error = data.error;
    throw err;
  }
  return data;
}

function text(el, s) { el.textContent = s; return el; }
function make(tag, cls, s) { const e = document.createElement(tag); if (cls) e.className = cls; if (s !== undefined) e.textContent = s; return e; }
function playerName(i) { return characterWords(app.state.players[i].character); }
function playerLabel(i) { return `${playerName(i)} (${PLAYER_COLOUR[i]})`; }
function fmt(x, digits = 0) { return (typeof x === "number" && isFinite(x)) ? x.toFixed(digits) : "–"; }
function myTurn() {
  return !!token && !!app.state && app.state.status === "playing" && (mySide === null || mySide === app.state.to_move);
}

// -- rendering -----------------------------------------------------------------------------
function render() {
  const st = app.state;
  if (!st) return;
  renderTitle(st);
  renderStatus(st);
  // at the end the mat stays in view (as it ended), without the controls
  $("play").hidden = !myTurn() && st.status !== "finished";
  $("play").classList.toggle("over", st.status === "finished");
  $("spectator").hidden = !!token;
  const waiting = $("waiting");
  waiting.hidden = !(mySide !== null && st.status === "playing" && st.to_move !== mySide);
  if (!waiting.hidden) waiting.textContent = `You play ${playerLabel(mySide)}: waiting for ${playerName(st.to_move)}'s move.`;
  renderInvites();
  renderEffectors();
  renderLifts();
  renderMat();
  setBusy(!!app.computing);
  if (st.status === "playing") app.sawPlaying = true;
  noteFall(st, !!app.sawPlaying);
}

function renderTitle(st) {
  const title = $("title");
  title.textContent = "";
  st.players.forEach((p, i) => {
    if (i) title.appendChild(document.createTextNode(" vs "));
    title.appendChild(make("span", PLAYER_CLASS[i], characterWords(p.character)));
  });
  document.title = `twister: ${st.players.map((p) => characterWords(p.character)).join(" vs ")}`;
}

function renderStatus(st) {
  const status = $("status");
  const open = {why: !!status.querySelector(".why[open]"), details: !!status.querySelector(".planner-details[open]")};
  status.classList.toggle("finished", st.status === "finished");
  status.textContent = "";
  if (st.status === "finished") return renderGameOver(st, status, open);
  status.appendChild(document.createTextNode(`Turn ${st.turn}: `));
  status.appendChild(make("span", PLAYER_CLASS[st.to_move], playerLabel(st.to_move)));
  status.appendChild(document.createTextNode(" to move."));
}

// One sentence for who lost; why in player words behind a toggle, the planner's own words
// behind a further one. The toggles stay as the reader left them when the state is drawn again.
function renderGameOver(st, box, open = {}) {
  const r = st.result || {};
  box.appendChild(make("strong", "gameover-title", "Game over. "));
  if (r.loser !== undefined && r.loser !== null) {
    box.appendChild(make("span", PLAYER_CLASS[r.loser], playerName(r.loser)));
    box.appendChild(document.createTextNode(" could not move and fell: "));
    box.appendChild(make("span", PLAYER_CLASS[r.winner], playerName(r.winner)));
    box.appendChild(document.createTextNode(" wins."));
    box.appendChild(make("p", "small fall-note", `The fall is an illustration, not a planned motion: this page tips ` +
      `${playerName(r.loser)} over the edge of what it stands on, on the side it leans to.`));
  }
  const why = make("details", "why");
  why.open = !!open.why;
  why.appendChild(make("summary", "", "why"));
  const fell = app.moves.find((m) => m.outcome === "fell");
  why.appendChild(make("p", "small", "No draw of the spinner could be played:"));
  const list = make("ul", "small why-draws");
  for (const line of fallLines(r, fell)) list.appendChild(make("li", "", line));
  why.appendChild(list);
  const details = make("details", "planner-details");
  details.open = !!open.details;
  details.appendChild(make("summary", "small", "details for the curious"));
  details.appendChild(make("div", "small planner-reason", r.reason || ""));
  why.appendChild(details);
  box.appendChild(why);
  const buttons = make("div", "controls");
  const rematch = make("button", "primary", "Rematch");
  rematch.id = "rematch";
  rematch.addEventListener("click", () => newGame(true));
  const fresh = make("a", "button", "New game");
  fresh.href = "/";
  buttons.append(rematch, fresh);
  box.appendChild(buttons);
}

// Each draw of the last turn and why it failed; without the turn's record (not loaded yet),
// the reason as a whole.
function fallLines(r, fell) {
  if (fell && fell.attempts && fell.attempts.length) return fell.attempts.map(attemptWords);
  return [reasonWords(r.reason)];
}

// The same characters and options, the next seed; its token kept like the start page does.
async function newGame(sameOptions) {
  const st = app.state;
  const body = {players: st.players.map((p) => p.character), seed: (st.seed || 0) + 1};
  if (sameOptions) Object.assign(body, st.options || {});
  try {
    const out = await api("POST", "/api/games", body);
    localStorage.setItem(`twister.token.${out.id}`, out.token);
    localStorage.setItem(`twister.players.${out.id}`, JSON.stringify(out.player_tokens));
    location.href = `/games/${encodeURIComponent(out.id)}`;
  } catch (e) { showError(e); }
}

// Invite links, for the browser that created the game (it holds both players' tokens).
function renderInvites() {
  const box = $("invites");
  let tokens = null;
  try { tokens = JSON.parse(localStorage.getItem(`twister.players.${gameId}`) || "null"); } catch (e) { tokens = null; }
  box.hidden = !tokens || mySide !== null;
  if (box.hidden || box.dataset.done) return;
  box.dataset.done = "1";
  const list = $("invite-links");
  tokens.forEach((t, i) => {
    const li = make("li");
    const input = make("input");
    input.readOnly = true; input.id = `invite-${i}`;
    input.value = `${location.origin}/games/${encodeURIComponent(gameId)}#token=${t}`;
    input.setAttribute("aria-label", `invite link for the person playing ${playerLabel(i)}`);
    li.append(make("span", PLAYER_CLASS[i], `${playerLabel(i)}: `), input);
    list.appendChild(li);
  });
}

function occupied() {
  const out = {};
  for (const p of app.state.players) for (const [e, d] of Object.entries(p.contacts || {})) if (d) out[d] = [p.index, e];
  return out;
}

function renderEffectors() {
  const box = $("effectors");
  const ch = app.state.players[app.state.to_move].character;
  const names = app.effectors[ch] || [];
  if (!names.includes(app.selected)) app.selected = null;
  box.textContent = "";
  names.forEach((name, k) => {
    const label = make("label");
    const input = make("input");
    input.type = "radio"; input.name = "effector"; input.value = name; input.checked = app.selected === name;
    input.addEventListener("change", () => { app.selected = name; renderMat(); updateButtons(); });
    label.appendChild(input);
    label.appendChild(document.createTextNode(`${k + 1} ${limbWords(name)}`));
    box.appendChild(label);
  });
  updateButtons();
}

// Why a limb of the player to move cannot be lifted now, null when it may: the engine's rule
// from GET .../dots (the other limbs must still hold the body); before that answer only
// what the state tells (a limb in the air), the rest left to the server to refuse.
function liftReason(name) {
  const d = app.dots && app.dots.turn === app.state.turn ? app.dots : null;
  if (d && d.lifts && name in d.lifts) return d.lifts[name];
  const p = app.state.players[app.state.to_move];
  return p.contacts && p.contacts[name] ? null : "it is not on the mat";
}

// One button per limb; a limb that cannot be lifted is disabled, its reason shown beside it
// and given as the button's description for screen readers.
function renderLifts() {
  const box = $("lift-box");
  box.hidden = !(app.state.options || {}).lift_spins;
  const list = $("lifts");
  list.textContent = "";
  if (box.hidden) return;
  const ch = app.state.players[app.state.to_move].character;
  for (const name of app.effectors[ch] || []) {
    const why = liftReason(name);
    const li = make("li");
    const b = make("button", "", `Lift ${limbWords(name)}`);
    b.id = `lift-${name}`;
    b.dataset.effector = name;
    b.dataset.why = why || "";
    b.addEventListener("click", () => playMove({effector: name, action: "lift"}));
    li.appendChild(b);
    if (why) {
      const note = make("span", "small muted", why);
      note.id = `lift-why-${name}`;
      b.setAttribute("aria-describedby", note.id);
      li.append(" ", note);
    }
    list.appendChild(li);
  }
  updateButtons();
}

// The mat as seen from behind the player to move (the 3D mat from that side): player 0
// stands at -x facing +x, so far rows (high x) are on top and +y (green) is on the left;
// player 1 faces -x, so row 0 is on top and red (-y) is on the left.
function matLayout(mat, player) {
  const rows = [...new Set(mat.dots.map((d) => d.row))].sort((a, b) => a - b);
  const cols = mat.columns.slice();
  if (player === 0) { rows.reverse(); cols.reverse(); }
  return {rows, cols};
}

function dotState(dotId, occ) {
  const st = {};
  if (occ[dotId]) st.taken = occ[dotId];
  const d = app.dots && app.dots.turn === app.state.turn ? app.dots : null;
  if (d && d.dots[dotId] && d.dots[dotId].blocked) st.blocked = true;
  if (d && app.selected && d.reach[app.selected]) st.reason = d.reach[app.selected][dotId] || null;
  return st;
}

function renderMat() {
  const mat = app.state.mat;
  const box = $("mat");
  const me = app.state.to_move;
  const {rows, cols} = matLayout(mat, me);
  box.style.gridTemplateColumns = `repeat(${cols.length}, 1fr)`;
  box.textContent = "";
  text($("mat-caption"), `Dots, seen from behind ${playerName(me)} (Tab/arrows, Enter):`);
  const occ = occupied();
  for (const r of rows) {
    for (const colour of cols) {
      const dot = mat.dots.find((d) => d.row === r && d.colour === colour);
      box.appendChild(dot ? dotButton(dot, dotState(dot.id, occ)) : make("span"));
    }
  }
}

function dotButton(dot, st) {
  const b = make("button", `dot ${dot.colour}`);
  b.dataset.dot = dot.id;
  let label = `dot ${dotWords(dot.id)}`;
  if (st.taken) {
    const [who, limb] = st.taken;
    b.classList.add("occupied", PLAYER_CLASS[who]);
    b.textContent = limbShort(limb);
    label += `, taken by ${playerName(who)}'s ${limbWords(limb)}`;
  } else if (st.blocked) {
    b.classList.add("blocked");
    label += ", under the other player";
  } else if (st.reason) {
    b.classList.add("unreachable");
    label += `, ${st.reason}`;
  }
  b.dataset.status = st.taken ? "taken" : st.blocked ? "blocked" : st.reason ? "unreachable" : "free";
  b.title = label;
  b.setAttribute("aria-label", label);
  // taken and blocked dots are refused by the rules; an unreachable one can still be asked
  // for (the planner then says why), it is only marked
  b.disabled = !app.selected || !!st.taken || !!st.blocked || !!app.computing || app.state.status !== "playing";
  b.addEventListener("click", () => playMove({effector: app.selected, dot: dot.id}));
  b.addEventListener("keydown", matKeys);
  return b;
}

function matKeys(ev) {
  const cols = app.state.mat.columns.length;
  const dots = [...$("mat").querySelectorAll("button")];
  const i = dots.indexOf(ev.target);
  const step = {ArrowLeft: -1, ArrowRight: 1, ArrowUp: -cols, ArrowDown: cols}[ev.key];
  if (step === undefined || i < 0) return;
  ev.preventDefault();
  for (let j = i + step; j >= 0 && j < dots.length; j += step) {
    if (!dots[j].disabled) { dots[j].focus(); return; }
  }
}

function updateButtons() {
  const busy = !!app.computing;
  $("spin").disabled = busy;
  $("play-effector").disabled = busy || !app.selected;
  for (const b of $("lifts").querySelectorAll("button")) b.disabled = busy || !!b.dataset.why;
}

function setBusy(busy) {
  // counted: a spin the server computed ahead answers before the spinner is ever painted
  if (busy && $("spinner").hidden) app.stats.spinnerShown = (app.stats.spinnerShown || 0) + 1;
  $("progress-box").hidden = !busy;
  $("spinner").hidden = !busy;
  updateButtons();
  if (busy) tickProgress();
}

function tickProgress() {
  if (!app.computing) return;
  const c = app.computing;
  const elapsed = (Date.now() / 1000 - c.started);
  const totals = app.moves.map((m) => (m.timings_ms || {}).total).filter((x) => typeof x === "number");
  const expected = totals.length ? totals.reduce((a, b) => a + b, 0) / totals.length / 1000 : null;
  const who = app.state ? playerName(c.player) : `player ${c.player}`;
  text($("spinner-text"), `Spinning for ${who}…`);
  text($("progress-text"), `Planning ${who}'s move… ${elapsed.toFixed(1)} s` +
       (expected ? ` (moves take ${expected.toFixed(1)} s on average)` : ""));
  const bar = $("progress");
  bar.classList.toggle("indeterminate", !expected);
  bar.firstElementChild.style.width = expected ? `${Math.min(95, 100 * elapsed / expected)}%` : "";
  setTimeout(tickProgress, 100);
}

function spinText(m) {
  const s = m.spin || {};
  return drawWords(s) + (s.explicit ? " (chosen)" : "");
}

// Why a respun move was respun: the first draw and its reason, in the player's words.
function respunWhy(m) {
  if (m.outcome !== "respun") return "";
  const r = m.respun_because;
  if (r) return `${drawWords(r)}: ${r.reason}`;
  const a = (m.attempts || [])[0];   // a record stored before respun_because existed
  return a ? `${drawWords(a)}: ${a.result}` : "";
}

function outcomeText(m) {
  const why = respunWhy(m);
  if (why) return `spun again: ${why}`;
  return {moved: "moved", fell: "fell"}[m.outcome] || m.outcome;
}

// One line a player reads: who, which limb, where.
function moveSentence(m) {
  const who = characterWords(m.character);
  const s = m.spin || {};
  if (m.outcome === "fell") return `${who} could not move and fell`;
  if (s.action === "lift") return `${who} lifts the ${limbWords(s.effector)}`;
  return `${who}: ${limbWords(s.effector)} on ${dotWords(m.dot)}`;
}

function renderMove(m) {
  const info = $("spin-info");
  info.classList.remove("muted");
  info.textContent = "";
  info.appendChild(make("span", PLAYER_CLASS[m.player], moveSentence(m)));
  if (m.style && m.style !== "nearest") info.appendChild(document.createTextNode(` (style: ${m.style})`));
  const why = respunWhy(m);
  if (why) info.appendChild(make("div", "respun", `spun again: ${why}`));
  renderFigures(m);
}

function renderFigures(m) {
  const v = m.validation || {}, t = m.timings_ms || {};
  const attempts = (m.attempts || []).filter((a) => a.result !== "moved")
    .map((a) => `${drawWords(a)}: ${a.result}`);
  $("figures").textContent =
    `timings (ms): planning ${fmt(t.planning)}, transition ${fmt(t.transition)}, IK ${fmt(t.ik)}, ` +
    `validation ${fmt(t.validation)}, total ${fmt(t.total)}. ` +
    (m.outcome === "fell" ? "" :
      `Balance: dynamically valid ${fmt(100 * v.dynamic_validity)}% of the COM curve, ` +
      `standing limbs slipped ${fmt(1000 * v.max_stance_drift, 2)} mm, clearance to the other player ${fmt(100 * v.min_distance_other, 1)} cm` +
      (v.collisions ? ", COLLISION" : ", no collision") + ".") +
    (attempts.length ? ` Rejected draws: ${attempts.join("; ")}.` : "");
}

// The large result over the 3D view: player, limb, colour, dot, spun again and why.
function showBanner(m) {
  const b = $("banner");
  b.textContent = "";
  b.className = `banner ${PLAYER_CLASS[m.player]}`;
  const line = make("div", "banner-main");
  const s = m.spin || {};
  if (m.dot) line.appendChild(make("span", `swatch ${s.colour || ""}`));
  line.appendChild(document.createTextNode(moveSentence(m)));
  b.appendChild(line);
  const why = respunWhy(m);
  if (why) b.appendChild(make("div", "banner-why", `Spun again: ${why}`));
  else if (m.outcome === "fell") b.appendChild(make("div", "banner-why", `No draw of the spinner could be played (${drawWords(s)} first).`));
  else if (m.outcome === "moved" && !s.explicit) b.appendChild(make("div", "banner-why", `Spinner: ${drawWords(s)}`));
  b.hidden = false;
  (app.stats.banners = app.stats.banners || []).push({turn: m.turn, text: b.innerText, visible: b.offsetParent !== null});
  clearTimeout(showBanner.timer);
  showBanner.timer = setTimeout(() => { b.hidden = true; }, 6000);
}

function addMoveRow(m) {
  const tr = make("tr");
  tr.dataset.turn = m.turn;
  const cells = [String(m.turn), null, `${spinText(m)} → ${m.dot ? dotWords(m.dot) : "–"}`, outcomeText(m), fmt((m.timings_ms || {}).total)];
  cells.forEach((c, k) => {
    const td = make("td");
    if (k === 1) td.appendChild(make("span", PLAYER_CLASS[m.player], characterWords(m.character))); else td.textContent = c;
    tr.appendChild(td);
  });
  const td = make("td");
  const b = make("button", "", "Replay");
  b.setAttribute("aria-label", `replay move ${m.turn}`);
  b.addEventListener("click", () => replay(m.turn));
  td.appendChild(b);
  if (m.outcome !== "fell") {
    // the move for Blender or three.js, and its frames as a table
    for (const ext of ["glb", "csv"]) {
      const a = make("a", "export", ext);
      a.href = `${gamePath}/moves/${m.turn}/motion.${ext}`;
      a.setAttribute("download", "");
      a.setAttribute("aria-label", `download move ${m.turn} as ${ext === "glb" ? "glTF (3D animation)" : "CSV (frames)"}`);
      td.append(" ", a);
    }
  }
  tr.appendChild(td);
  $("moves").prepend(tr);
}

function addMove(m, live) {
  if (app.moves.some((x) => x.turn === m.turn)) return false;
  app.moves.push(m);
  addMoveRow(m);
  renderMove(m);
  if (live) showBanner(m);
  // the game-over screen says why from this record: drawn again if the state came first
  if (m.outcome === "fell" && app.state && app.state.status === "finished") renderStatus(app.state);
  return true;
}

function showError(e) {
  $("error").textContent = e.offline ? "" : (e.field ? `${e.field}: ` : "") + e.message;
}

// -- actions -------------------------------------------------------------------------------
async function playMove(body) {
  if (app.computing || !myTurn()) return;
  $("error").textContent = "";
  const turn = app.state.turn;
  const style = $("style").value;
  if (style !== "nearest") body = {...body, style};
  app.metrics.pending = {turn, pressed: app.metrics.pressedAt || performance.now(), result: null, frame: null};
  app.metrics.pressedAt = null;
  app.computing = {turn, player: app.state.to_move, started: Date.now() / 1000};
  render();
  try {
    const record = await api("POST", `${gamePath}/moves`, {...body, turn});
    gotResult(record);
    const g = await api("GET", gamePath);
    app.state = g.state;
  } catch (e) {
    app.metrics.pending = null;
    // 422 infeasible: the chosen move has no solution and the game is unchanged
    showError(e);
    app.lastError = {status: e.status, field: e.field, error: e.error, message: e.message};
  } finally {
    app.computing = null;
    render();
    // the dots of the next turn once its motion has started: their planner checks would
    // otherwise compete with the move's view for the CPU
    setTimeout(refreshDots, 300);
  }
}

// A dot clicked in the 3D view: as its button in the picker (taken and blocked dots refused
// by the rules, here in words, without asking the server).
function pickDot(dot) {
  app.lastPick = dot;
  if (!myTurn() || app.computing) return;
  const b = $("mat").querySelector(`button[data-dot='${dot}']`);
  if (!app.selected) { $("error").textContent = `${dotWords(dot)}: choose a limb first (keys 1–4)`; return; }
  if (b && b.disabled) { $("error").textContent = `${dotWords(dot)}: ${b.getAttribute("aria-label")}`; return; }
  playMove({effector: app.selected, dot});
}

// A move's result, from this page's own request or from the stream, whichever comes first.
function gotResult(record) {
  // the move's overlay comes next, then its frames: drawn together, in one render
  app.holdUntil = performance.now() + 500;
  const p = app.metrics.pending;
  if (p && p.turn === record.turn && p.result === null) p.result = performance.now();
  addMove(record, true);
}

function replay(turn) { replayLocal(turn); }   // timeline.js: played in this page only

// What each dot is for the player to move (GET .../dots); a stale answer is dropped.
async function refreshDots() {
  const st = app.state;
  if (!st || st.status !== "playing" || !token) return;
  if (app.dots && app.dots.turn === st.turn) return;
  try {
    const d = await api("GET", `${gamePath}/dots`);
    if (app.state && d.turn === app.state.turn) { app.dots = d; renderLifts(); renderMat(); }
  } catch (e) { /* the picker works without it: the planner still refuses with the reason */ }
}

// -- events from the stream ----------------------------------------------------------------
function onEvent(ev) {
  switch (ev.type) {
    case "hello":
    case "state":
      if (ev.state) app.state = ev.state;
      if (ev.computing !== undefined && !app.computing) app.computing = ev.computing;
      if (ev.type === "state" && ev.computing === null) app.computing = null;
      render();
      if (ev.type === "hello") refreshDots();
      break;
    case "scene": app.stats.scene = true; viewUpdate(); break;
    case "turn_started":
      // (a late event for a turn this page has already seen played is stale)
      if (!app.computing && !app.moves.some((x) => x.turn === ev.turn)) {
        app.computing = {turn: ev.turn, player: ev.player, started: ev.started};
        render();
      }
      break;
    case "turn_failed":
      // the stream's turn_started can arrive after this page's own answer: the turn is over
      if (app.computing && (ev.turn === undefined || app.computing.turn === ev.turn)) {
        app.computing = null;
        render();
      }
      $("error").textContent = (ev.field ? `${ev.field}: ` : "") + ev.message;
      break;
    case "move": gotResult(ev.record); break;
    case "playback":
      app.stats.playing = true; app.stats.playbacks += 1; app.stats.lastPlayback = ev;
      app.stats.framesAtPlayback = app.stats.frames;
      if (!ev.replay && TL.holding) backToLive();   // a new move is live: show it
      highlightMove(app.moves.find((m) => m.turn === ev.turn));
      $("tl-pause-live").hidden = !!ev.replay || !ev.frames;
      if (!ev.replay) {
        app.awaitFrame = ev.turn;
        if (app.metrics.pending) app.metrics.pending.playback = performance.now();
      }
      viewUpdate();
      break;
    case "playback_done": case "replay_done":
      app.stats.playing = false; app.stats.playbacksDone += 1;
      $("tl-pause-live").hidden = true;
      highlightMove(null);
      if (ev.type === "replay_done") app.stats.replaysDone = (app.stats.replaysDone || 0) + 1;
      viewUpdate();
      break;
    case "error": $("error").textContent = ev.message; break;
  }
}

// Holds the bundles between a move's result and its first frame (its overlay) for at most
// 0.5 s, so that the viewer draws overlay and first pose in one render instead of two (a
// render of both robots costs ~1 s in the test's software-rendered browser).
function onBundle(buffer) {
  // the timeline holds a moment: live poses are not drawn; scene updates are (a late joiner's
  // meshes, say), and the held frame is drawn again after them
  if (TL.holding) {
    if (app.stats.playing) return false;
    TL.reassert = true;
    return true;
  }
  if (app.held && app.stats.playing) { flushHeld(); return true; }
  if (!app.stats.playing && app.holdUntil && performance.now() < app.holdUntil) {
    if (!app.held) { app.held = []; setTimeout(flushHeld, app.holdUntil - performance.now()); }
    app.held.push(buffer);
    return false;
  }
  return true;
}

function flushHeld() {
  const held = app.held;
  app.held = null;
  app.holdUntil = 0;
  if (!held) return;
  for (const b of held) for (const m of unbundle(b)) app.viewer.handle_command_bytearray(m);
}

// The first pose of a live move reached the viewer: time it at the next drawn frame.
function afterBundle() {
  if (TL.reassert) { TL.reassert = false; redrawHeld(); }
  if (VIEW.follow) followMover();
  if (app.awaitFrame === undefined || app.awaitFrame === null || !app.stats.playing) return;
  const turn = app.awaitFrame;
  app.awaitFrame = null;
  if (app.metrics.pending) app.metrics.pending.bundle = performance.now();
  requestAnimationFrame(() => {
    const p = app.metrics.pending;
    if (!p || p.turn !== turn) return;
    p.frame = performance.now();
    app.metrics.spins.push(p);
    app.metrics.pending = null;
  });
}

// -- keyboard: Space spins on the player's turn, whatever has the focus ---------------------
function onKeyDown(ev) {
  if (ev.ctrlKey || ev.metaKey || ev.altKey) return;
  if (ev.target.tagName === "INPUT" && !["radio", "checkbox"].includes(ev.target.type)) return;
  if (ev.target.tagName === "SELECT") return;
  if (!app.state) return;
  if (!token) return timelineKey(ev);
  if (ev.key === " ") {
    if (!myTurn()) return;
    // not the focused button's click (that comes on key up): the spin
    ev.preventDefault(); ev.stopPropagation();
    if (!app.computing && !ev.repeat) { app.metrics.pressedAt = performance.now(); playMove({}); }
    return;
  }
  shortcut(ev);
}

function shortcut(ev) {
  const names = app.effectors[app.state.players[app.state.to_move].character] || [];
  if (ev.key >= "1" && ev.key <= "9" && names[Number(ev.key) - 1]) {
    app.selected = names[Number(ev.key) - 1]; renderEffectors(); renderMat();
    const first = $("mat").querySelector("button:not(:disabled)");
    if (first) first.focus();
  } else if (ev.key === "0") { app.selected = null; renderEffectors(); renderMat(); }
  else if ((ev.key === "p" || ev.key === "P") && app.selected) playEffector();
  else if ((ev.key === "r" || ev.key === "R") && app.moves.length) replay(app.moves[app.moves.length - 1].turn);
  else timelineKey(ev);
}

function timelineKey(ev) {
  if (!TL.clip) return;
  if (ev.key === "k" || ev.key === "K") TL.playing ? pause() : play();
  else if (ev.key === ",") step(-1);
  else if (ev.key === ".") step(1);
}

// a focused button activates on Space's key up: that press was the spin already
function onKeyUp(ev) {
  if (ev.key === " " && myTurn() && !(ev.target.tagName === "INPUT" && !["radio", "checkbox"].includes(ev.target.type))) {
    ev.preventDefault(); ev.stopPropagation();
  }
}
window.addEventListener("keydown", onKeyDown, true);
window.addEventListener("keyup", onKeyUp, true);

$("spin").addEventListener("click", () => playMove({}));
function styleDoc() { text($("style-doc"), (app.styles || {})[$("style").value] || ""); }
$("style").addEventListener("change", styleDoc);
// the spinner picks the colour; it respins (another effector) only if the box is ticked
function playEffector() {
  if (!app.selected) return;
  playMove($("respin").checked ? {effector: app.selected, respin: true} : {effector: app.selected});
}
$("play-effector").addEventListener("click", playEffector);

// -- connection: reconnect with resync after a restart or a dropped stream -----------------
function setOnline(online) {
  app.online = online;
  const box = $("connection");
  box.hidden = online;
  if (!online) box.textContent = "Connection to the server lost; reconnecting…";
}

async function resync() {
  const [g, chars, moves] = await Promise.all([
    api("GET", gamePath), api("GET", "/api/characters"), api("GET", `${gamePath}/moves`),
  ]);
  for (const c of chars.characters) app.effectors[c.name] = c.effectors || [];
  app.effectorJoints = Object.fromEntries(chars.characters.map((c) => [c.name, c.effector_joints || {}]));
  app.styles = chars.styles || {};
  styleDoc();
  app.state = g.state;
  app.computing = g.computing;
  for (const m of moves.moves) addMove(m, false);
  render();
  refreshDots();
}

function connect() {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  app.ws = connectViewer(app.viewer, `${scheme}://${location.host}${gamePath}/stream`, onEvent, app.stats, {
    onOpen: async () => {
      const again = app.reconnects > 0;
      connect.delay = 500;
      if (again) {
        try { await resync(); } catch (e) { app.ws.close(); return; }   // retried on close
      }
      setOnline(true);
      $("error").textContent = "";
    },
    onClose: () => {
      app.stats.playing = false;
      flushHeld();
      setOnline(false);
      app.reconnects += 1;
      setTimeout(connect, connect.delay);
      connect.delay = Math.min(5000, (connect.delay || 500) * 2);
    },
    afterBundle, onBundle,
  });
}
connect.delay = 500;

// long tasks of the main thread (the browser test reads them beside the latency figures)
if (window.PerformanceObserver && PerformanceObserver.supportedEntryTypes.includes("longtask")) {
  app.metrics.longTasks = [];
  new PerformanceObserver((list) => {
    for (const e of list.getEntries()) app.metrics.longTasks.push([Math.round(e.startTime), Math.round(e.duration)]);
  }).observe({entryTypes: ["longtask"]});
}

async function start() {
  if (invitedHere) {
    $("invite-note").hidden = false;
    $("invite-note").textContent = "This browser created the game and plays both sides: the invite link is for the other player's browser.";
  }
  app.viewer = new MeshCat.Viewer($("meshcat-pane"));
  buildViewPanel();
  buildTimeline();
  listenForDotClicks(pickDot);
  try { await resync(); } catch (e) { showError(e); }
  connect();
  openDeepLink();
}
start();
