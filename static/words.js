"use strict";
// Player words for what the planner names: limbs, draws, players. Shared by the pages.
const LIMB_WORDS = {
  left_foot: "left foot", right_foot: "right foot", left_hand: "left hand", right_hand: "right hand",
  lf_foot: "left front foot", rf_foot: "right front foot", lh_foot: "left hind foot", rh_foot: "right hind foot",
};

function limbWords(name) {
  return LIMB_WORDS[name] || String(name || "").replace(/_/g, " ");
}

// "LF" for left foot, "RFF" for right front foot: fits inside a dot of the picker
function limbShort(name) {
  return limbWords(name).split(" ").map((w) => w[0].toUpperCase()).join("");
}

function characterWords(name) {
  const s = String(name || "");
  return s === "hyq" ? "HyQ" : s === "anymal" ? "ANYmal" : s.charAt(0).toUpperCase() + s.slice(1);
}

function dotWords(id) { return String(id || "").replace("-", " "); }   // "blue 3"

function drawWords(d) {
  if (!d) return "";
  if (d.action === "lift") return `lift the ${limbWords(d.effector)}`;
  return `${limbWords(d.effector)} on ${d.colour || "any colour"}`;
}
