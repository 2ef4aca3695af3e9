"use strict";
// Connects the Meshcat viewer (served from the meshcat package) to the game's WebSocket.
// Binary messages are bundles of Meshcat messages, each preceded by its length (uint32, big
// endian) -- see server/meshcat_wire.py; text messages are JSON events for the page.
function unbundle(buffer) {
  const view = new DataView(buffer);
  const out = [];
  let i = 0;
  while (i + 4 <= buffer.byteLength) {
    const n = view.getUint32(i);
    i += 4;
    // a copy, not a view: the decoder builds typed arrays that need their own aligned buffer
    out.push(new Uint8Array(buffer.slice(i, i + n)));
    i += n;
  }
  return out;
}

// Opens the stream; `hooks.onBundle(buffer)` may return false to keep a bundle from the
// viewer (the page's timeline holds another moment on screen), `hooks.onOpen`/`onClose` tell
// the page the connection's state so that it can reconnect.
function connectViewer(viewer, url, onEvent, stats, hooks = {}) {
  const ws = new WebSocket(url);
  ws.binaryType = "arraybuffer";
  ws.onopen = () => hooks.onOpen && hooks.onOpen(ws);
  ws.onclose = (ev) => hooks.onClose && hooks.onClose(ev);
  ws.onmessage = (msg) => {
    if (typeof msg.data === "string") {
      let ev;
      try { ev = JSON.parse(msg.data); } catch (e) { return; }
      onEvent(ev);
      return;
    }
    stats.bundles += 1;
    if (stats.playing) stats.frames += 1;
    if (hooks.onBundle && hooks.onBundle(msg.data) === false) return;
    for (const m of unbundle(msg.data)) {
      stats.messages += 1;
      viewer.handle_command_bytearray(m);
    }
    if (hooks.afterBundle) hooks.afterBundle();
  };
  return ws;
}
