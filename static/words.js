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

// The planner's reasons for a draw that could not be played, in a player's words: what
// follows "left foot on red: ". First match wins, so the specific families come before the
// general ones (a reason may end in "(tracking stopped at ...)"; its first part says what
// went wrong). `limb`, the limb drawn, when known. The planner's own words stay available
// behind a "details" toggle.
const REASON_WORDS = [
  // the rules
  [/no free dot of that colour/, "every dot of that colour was taken or under the other player"],
  [/no reachable dot of that colour|out of reach/, "could not reach a free dot of that colour"],
  [/is already there/, "that limb was already on that dot"],
  [/occupied by/, "that dot was taken"],
  [/blocked by the other player|is blocked/, "the other player was over that dot"],
  // which stance could hold the body
  [/no contact left to stand on|no static com on the other contacts/, "the other limbs could not hold it up while this one moved"],
  [/no static support without it/, "the other limbs could not hold it up without this one"],
  [/no static com within reach/, "could not find a balanced stance with the limb there"],
  // bumping into the other player, itself, the mat
  [/closer than (\d+) cm to the other player/, (m) => `would have come closer than ${m[1]} cm to the other player`],
  [/other character|other player/, "would have hit the other player"],
  [/with itself/, "its limbs would have hit each other"],
  [/clear of the mat/, "could not lift the limb clear of the mat"],
  [/sinks .* into the mat/, "a hand or foot would have pushed into the mat"],
  [/collides with an obstacle|collision with (the )?mat|collision with an obstacle|root still penetrates|\bmat\b/, "would have hit the mat"],
  // getting the limb to its dot
  [/no time to reach/, "had no time to reach the dot"],
  // a limb that cannot reach its contact may be one it stands on, not the one drawn
  [/^([a-z_]+) cannot reach its contact/, (m, limb) => (!limb || m[1] === limb ? "could not reach the dot with that limb"
                                                         : `could not keep its ${limbWords(m[1])} on its dot`)],
  [/cannot reach its contact|off target|never landed/, "could not reach the dot with that limb"],
  [/joint limits/, "its joints could not bend that far"],
  [/joint accelerations/, "would have had to move too jerkily"],
  [/drift/, "its other hands and feet would have slipped on their dots"],
  // balance on the way and at the end
  [/out of dynamic balance|leaves its support/, "would have lost its balance on the way"],
  [/ik failed/, "could not find a posture for its whole body on the way"],
  [/tracking|could not be tracked/, "could not keep its balance on the way"],
  [/no com trajectory/, "found no balanced way for its body to get there"],
  [/com outside its region|com cannot reach its target|equilibrium|balance/, "could not find a balanced posture with the limb there"],
  [/whole-body posture/, "could not find a posture for its whole body there"],
];
const REASON_FALLBACK = "found no way to move there";

function reasonWords(reason, limb) {
  const low = String(reason || "").toLowerCase();
  for (const [pattern, words] of REASON_WORDS) {
    const m = low.match(pattern);
    if (m) return typeof words === "function" ? words(m, limb) : words;
  }
  return REASON_FALLBACK;
}

// "left foot on red: could not reach a free dot of that colour"
function attemptWords(a) {
  return `${drawWords(a)}: ${reasonWords(a.result, a.effector)}`;
}
