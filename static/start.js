"use strict";
// Start page: create a game (the two characters, a seed), list the games.
const $ = (id) => document.getElementById(id);

async function api(method, path, body) {
  const resp = await fetch(path, {
    method, headers: body ? {"Content-Type": "application/json"} : {},
    body: body ? JSON.stringify(body) : undefined,
  });
  const data = await resp.json().catch(() => ({}));
  if (!resp.ok) throw new Error(data.message || `${resp.status} ${resp.statusText}`);
  return data;
}

function option(value, text) {
  const o = document.createElement("option");
  o.value = value; o.textContent = text;
  return o;
}

async function load() {
  try {
    const chars = await api("GET", "/api/characters");
    const usable = chars.characters.filter((c) => !c.error);
    for (const [i, sel] of [[0, $("player0")], [1, $("player1")]]) {
      for (const c of usable) sel.appendChild(option(c.name, `${c.name} (${c.kind}, ${c.effectors.length} limbs)`));
      const want = i === 0 ? "talos" : "hyq";
      if (usable.some((c) => c.name === want)) sel.value = want;
    }
    // the game's defaults preselected
    $("lift_spins").checked = !!chars.options.lift_spins;
    $("speed").value = String(chars.options.speed);
    $("spacing").value = String(chars.options.spacing);
  } catch (e) { $("error").textContent = `cannot list characters: ${e.message}`; }
  try {
    const list = await api("GET", "/api/games?limit=30");
    const body = $("games");
    body.textContent = "";
    if (!list.games.length) body.innerHTML = '<tr><td colspan="4" class="muted">none yet</td></tr>';
    for (const g of list.games) {
      const tr = document.createElement("tr");
      const a = document.createElement("a");
      a.href = `/games/${encodeURIComponent(g.id)}`; a.textContent = g.id;
      const cells = [a, g.players.join(" vs "), String(g.turn), g.status];
      for (const c of cells) {
        const td = document.createElement("td");
        if (c instanceof Node) td.appendChild(c); else td.textContent = c;
        tr.appendChild(td);
      }
      body.appendChild(tr);
    }
  } catch (e) { $("error").textContent = `cannot list games: ${e.message}`; }
}

$("new-game").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  $("create").disabled = true;
  $("error").textContent = "";
  try {
    const seed = Number($("seed").value);
    const out = await api("POST", "/api/games", {players: [$("player0").value, $("player1").value], seed,
                                                   lift_spins: $("lift_spins").checked, speed: Number($("speed").value),
                                                   spacing: Number($("spacing").value)});
    // the token plays the game: kept in this browser only (never put in a URL sent to the server)
    localStorage.setItem(`twister.token.${out.id}`, out.token);
    localStorage.setItem(`twister.players.${out.id}`, JSON.stringify(out.player_tokens));   // invite links
    location.href = `/games/${encodeURIComponent(out.id)}`;
  } catch (e) {
    $("error").textContent = e.message;
    $("create").disabled = false;
  }
});

load();
