"use strict";
// The game page: the Meshcat view of the game (fed by our WebSocket) and the play panel.
const $ = (id) => document.getElementById(id);
const gameId = decodeURIComponent(location.pathname.split("/").filter(Boolean).pop());
const token = localStorage.getItem(`twister.token.${gameId}`);
const PLAYER_CLASS = ["p0", "p1"];

// What the page knows; window.twister is also what the browser test reads.
const app = window.twister = {
  state: null, computing: null, moves: [], effectors: {}, selected: null, ws: null,
  stats: {bundles: 0, messages: 0, frames: 0, playing: false, playbacks: 0, playbacksDone: 0, scene: false},
};

async function api(method, path, body) {
  const headers = {};
  if (body !== undefined) headers["Content-Type"] = "application/json";
  if (token) headers["Authorization"] = `Bearer ${token}`;
  const resp = await fetch(path, {method, headers, body: body === undefined ? undefined : JSON.stringify(body)});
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
function playerName(i) { const p = app.state.players[i]; return `${p.character} (player ${i})`; }
function fmt(x, digits = 0) { return (typeof x === "number" && isFinite(x)) ? x.toFixed(digits) : "–"; }

// -- rendering -----------------------------------------------------------------------------
function render() {
  const st = app.state;
  if (!st) return;
  const title = $("title");
  title.textContent = "";
  st.players.forEach((p, i) => {
    if (i) title.appendChild(document.createTextNode(" vs "));
    title.appendChild(make("span", PLAYER_CLASS[i], p.character));
  });
  document.title = `twister: ${st.players.map((p) => p.character).join(" vs ")}`;
  const status = $("status");
  status.classList.toggle("finished", st.status === "finished");
  status.textContent = "";
  if (st.status === "finished") {
    const r = st.result || {};
    status.appendChild(make("strong", "", "Game over. "));
    if (r.winner !== undefined && r.winner !== null) {
      status.appendChild(make("span", PLAYER_CLASS[r.winner], playerName(r.winner)));
      status.appendChild(document.createTextNode(" wins. "));
    }
    status.appendChild(make("div", "muted", r.reason || ""));
  } else {
    status.appendChild(document.createTextNode(`Turn ${st.turn}: `));
    status.appendChild(make("span", PLAYER_CLASS[st.to_move], playerName(st.to_move)));
    status.appendChild(document.createTextNode(" to move."));
  }
  const canPlay = !!token && st.status === "playing";
  $("play").hidden = !canPlay;
  $("spectator").hidden = !!token;
  renderEffectors();
  renderMat();
  setBusy(!!app.computing);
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
    label.appendChild(document.createTextNode(`${k + 1} ${name}`));
    box.appendChild(label);
  });
  updateButtons();
}

function renderMat() {
  const mat = app.state.mat;
  const box = $("mat");
  box.style.gridTemplateColumns = `repeat(${mat.columns.length}, 1fr)`;
  box.textContent = "";
  const occ = occupied();
  // rows run along x, drawn from the far end (player 1) to the near end (player 0)
  const rows = [...new Set(mat.dots.map((d) => d.row))].sort((a, b) => b - a);
  for (const r of rows) {
    for (const colour of mat.columns) {
      const dot = mat.dots.find((d) => d.row === r && d.colour === colour);
      if (!dot) { box.appendChild(make("span")); continue; }
      const b = make("button", `dot ${dot.colour}`);
      b.dataset.dot = dot.id;
      b.title = dot.id;
      b.setAttribute("aria-label", `dot ${dot.id}` + (occ[dot.id] ? `, ${app.state.players[occ[dot.id][0]].character} ${occ[dot.id][1]}` : ""));
      if (occ[dot.id]) {
        b.classList.add("occupied");
        b.textContent = String(occ[dot.id][0]);
        b.style.borderColor = occ[dot.id][0] === 0 ? "var(--p0)" : "var(--p1)";
      }
      b.disabled = !app.selected || !!occ[dot.id] || !!app.computing;
      b.addEventListener("click", () => playMove({effector: app.selected, dot: dot.id}));
      b.addEventListener("keydown", matKeys);
      box.appendChild(b);
    }
  }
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
}

function setBusy(busy) {
  const box = $("progress-box");
  box.hidden = !busy;
  updateButtons();
  if (!busy) return;
  tickProgress();
}

function tickProgress() {
  if (!app.computing) return;
  const c = app.computing;
  const elapsed = (Date.now() / 1000 - c.started);
  const totals = app.moves.map((m) => (m.timings_ms || {}).total).filter((x) => typeof x === "number");
  const expected = totals.length ? totals.reduce((a, b) => a + b, 0) / totals.length / 1000 : null;
  const who = app.state ? playerName(c.player) : `player ${c.player}`;
  text($("progress-text"), `Computing turn ${c.turn} for ${who}… ${elapsed.toFixed(1)} s` +
       (expected ? ` (turns take ${expected.toFixed(1)} s on average)` : ""));
  const bar = $("progress");
  bar.classList.toggle("indeterminate", !expected);
  bar.firstElementChild.style.width = expected ? `${Math.min(95, 100 * elapsed / expected)}%` : "";
  setTimeout(tickProgress, 100);
}

function spinText(m) {
  const s = m.spin || {};
  const what = s.action === "lift" ? `lift ${s.effector}` : `${s.effector} ${s.colour || ""}`;
  return what + (s.explicit ? " (chosen)" : "");
}

// Why a respun move was respun: the first draw and its reason, in the player's words.
function respunWhy(m) {
  if (m.outcome !== "respun") return "";
  if (m.respun_because) return m.respun_because.text;
  const a = (m.attempts || [])[0];   // a record stored before respun_because existed
  return a ? `${a.action === "lift" ? `lift ${a.effector}` : `${a.effector} ${a.colour || ""}`}: ${a.result}` : "";
}

function outcomeText(m) {
  const why = respunWhy(m);
  return why ? `respun: ${why}` : m.outcome;
}

function renderMove(m) {
  const v = m.validation || {}, t = m.timings_ms || {};
  const info = $("spin-info");
  info.classList.remove("muted");
  info.textContent = "";
  info.appendChild(make("span", PLAYER_CLASS[m.player], `${m.character}`));
  info.appendChild(document.createTextNode(`: spin ${spinText(m)} → ${m.dot || "no dot"}, ${m.outcome}` +
    ((m.attempts || []).length > 1 ? ` after ${(m.attempts.length - 1)} respin(s)` : "")));
  const why = respunWhy(m);
  if (why) info.appendChild(make("div", "respun", `respun: ${why}`));
  const attempts = (m.attempts || []).filter((a) => a.result !== "moved")
    .map((a) => `${a.effector} ${a.colour || a.action}: ${a.result}`);
  $("figures").textContent =
    `timings (ms): planning ${fmt(t.planning)}, transition ${fmt(t.transition)}, IK ${fmt(t.ik)}, ` +
    `validation ${fmt(t.validation)}, total ${fmt(t.total)}. ` +
    (m.outcome === "fell" ? "" :
      `Validation: dynamically valid ${fmt(100 * v.dynamic_validity)}% of the curve, ` +
      `stance drift ${fmt(1000 * v.max_stance_drift, 2)} mm, clearance to the other player ${fmt(100 * v.min_distance_other, 1)} cm` +
      (v.collisions ? ", COLLISION" : ", no collision") + ".") +
    (attempts.length ? ` Rejected: ${attempts.join("; ")}.` : "");
}

function addMoveRow(m) {
  const tr = make("tr");
  tr.dataset.turn = m.turn;
  const cells = [String(m.turn), null, `${spinText(m)} → ${m.dot || "–"}`, outcomeText(m), fmt((m.timings_ms || {}).total)];
  cells.forEach((c, k) => {
    const td = make("td");
    if (k === 1) td.appendChild(make("span", PLAYER_CLASS[m.player], m.character)); else td.textContent = c;
    tr.appendChild(td);
  });
  const td = make("td");
  const b = make("button", "", "Replay");
  b.addEventListener("click", () => replay(m.turn));
  td.appendChild(b);
  tr.appendChild(td);
  $("moves").prepend(tr);
}

function addMove(m) {
  if (app.moves.some((x) => x.turn === m.turn)) return;
  app.moves.push(m);
  addMoveRow(m);
  renderMove(m);
}

// -- actions -------------------------------------------------------------------------------
async function playMove(body) {
  if (app.computing || !app.state || app.state.status !== "playing") return;
  $("error").textContent = "";
  const turn = app.state.turn;
  app.computing = {turn, player: app.state.to_move, started: Date.now() / 1000};
  render();
  try {
    const record = await api("POST", `/api/games/${encodeURIComponent(gameId)}/moves`, {...body, turn});
    addMove(record);
    const g = await api("GET", `/api/games/${encodeURIComponent(gameId)}`);
    app.state = g.state;
  } catch (e) {
    // 422 infeasible: the chosen move has no solution and the game is unchanged
    $("error").textContent = (e.field ? `${e.field}: ` : "") + e.message;
    app.lastError = {status: e.status, field: e.field, error: e.error, message: e.message};
  } finally {
    app.computing = null;
    render();
  }
}

function replay(turn) {
  if (app.ws && app.ws.readyState === WebSocket.OPEN) app.ws.send(JSON.stringify({type: "replay", turn}));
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
      break;
    case "scene": app.stats.scene = true; break;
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
    case "move": addMove(ev.record); break;
    case "playback": app.stats.playing = true; app.stats.playbacks += 1; app.stats.lastPlayback = ev; break;
    case "playback_done": case "replay_done": app.stats.playing = false; app.stats.playbacksDone += 1; break;
    case "error": $("error").textContent = ev.message; break;
  }
}

document.addEventListener("keydown", (ev) => {
  if (ev.target.tagName === "INPUT" && ev.target.type !== "radio") return;
  if (ev.ctrlKey || ev.metaKey || ev.altKey) return;
  if (!app.state || !token) return;
  const names = app.effectors[app.state.players[app.state.to_move].character] || [];
  if (ev.key === " " && !(ev.target.tagName === "BUTTON")) { ev.preventDefault(); playMove({}); }
  else if (ev.key >= "1" && ev.key <= "9" && names[Number(ev.key) - 1]) {
    app.selected = names[Number(ev.key) - 1]; renderEffectors(); renderMat();
    const first = $("mat").querySelector("button:not(:disabled)");
    if (first) first.focus();
  } else if (ev.key === "0") { app.selected = null; renderEffectors(); renderMat(); }
  else if ((ev.key === "p" || ev.key === "P") && app.selected) playEffector();
  else if ((ev.key === "r" || ev.key === "R") && app.moves.length) replay(app.moves[app.moves.length - 1].turn);
});
$("spin").addEventListener("click", () => playMove({}));
// the spinner picks the colour; it respins (another effector) only if the box is ticked
function playEffector() {
  if (!app.selected) return;
  playMove($("respin").checked ? {effector: app.selected, respin: true} : {effector: app.selected});
}
$("play-effector").addEventListener("click", playEffector);

async function start() {
  const viewer = app.viewer = new MeshCat.Viewer($("meshcat-pane"));
  try {
    const [g, chars, moves] = await Promise.all([
      api("GET", `/api/games/${encodeURIComponent(gameId)}`),
      api("GET", "/api/characters"),
      api("GET", `/api/games/${encodeURIComponent(gameId)}/moves`),
    ]);
    for (const c of chars.characters) app.effectors[c.name] = c.effectors || [];
    app.state = g.state;
    app.computing = g.computing;
    for (const m of moves.moves) addMove(m);
    render();
  } catch (e) { $("error").textContent = e.message; }
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  app.ws = connectViewer(viewer, `${scheme}://${location.host}/api/games/${encodeURIComponent(gameId)}/stream`, onEvent, app.stats);
  app.ws.onclose = () => { $("error").textContent = "live view disconnected; reload to reconnect"; };
}
start();
