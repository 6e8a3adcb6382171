// The play page: one episode at a time, one key press at a time (each waits for the last).
"use strict";
let options = null;
let game = null; // {id, over}
let queue = Promise.resolve();
let frameCount = 0;

function fill(select, values, chosen) {
  select.replaceChildren(...values.map((v) => new Option(v.replaceAll("_", " "), v, false, v === chosen)));
}

function keyName(key) {
  return {" ": "Space", ArrowUp: "↑", ArrowDown: "↓", ArrowLeft: "←", ArrowRight: "→"}[key] || (key.length === 1 ? key.toUpperCase() : key);
}

async function init() {
  // The remembered name goes in before the first wait, and only into an empty field: a name typed while
  // the options load is kept.
  $("player").value ||= localStorage.getItem("ctxnav-player") || "";
  options = await api("/api/play/options");
  fill($("split"), options.splits, options.default_split);
  fill($("room"), options.rooms, options.rooms[0]);
  $("max-steps").textContent = $("limit").textContent = options.max_steps;
  const byAction = {};
  for (const [key, action] of Object.entries(options.keys)) (byAction[action] ||= []).push(key);
  $("keys").replaceChildren(...Object.entries(byAction).map(([action, keys]) => {
    const row = document.createElement("tr");
    row.innerHTML = `<td>${action}</td><td>${keys.map((k) => `<kbd>${keyName(k)}</kbd>`).join(" ")}</td>`;
    return row;
  }));
  tally();
}

async function tally() {
  const player = $("player").value.trim();
  if (!player) return;
  const t = await api(`/api/play/tally?player=${encodeURIComponent(player)}`);
  $("tally").textContent = `${player}: ${t.episodes} episodes, ${t.successes} found, SPL ${t.spl.toFixed(3)}`;
}

function refresh() {
  frameCount += 1;
  const aid = $("aid-boxes").checked ? "&aid=boxes" : "";
  $("view").src = `/api/play/${game.id}/frame?n=${frameCount}${aid}`;
  $("map").hidden = !$("aid-map").checked;
  if ($("aid-map").checked) $("map").src = `/api/play/${game.id}/map?n=${frameCount}`;
}

function show(state) {
  $("target").textContent = state.target;
  $("steps").textContent = state.steps;
  const result = $("result");
  result.hidden = state.outcome === null;
  if (state.outcome !== null) {
    game.over = true;
    result.className = state.outcome === "success" ? "success" : "failure";
    $("outcome").textContent = state.outcome.replace("_", " ");
    $("summary").textContent = `${state.steps} steps, shortest ${state.shortest}, SPL ${state.spl.toFixed(3)}`;
    $("next").focus();
    tally();
  }
}

async function start() {
  $("error").textContent = "";
  const player = $("player").value.trim();
  localStorage.setItem("ctxnav-player", player);
  try {
    const state = await api("/api/play/start", {player, split: $("split").value, room: $("room").value});
    game = {id: state.game, over: false};
    Object.assign($("game").dataset, {index: state.index, split: state.split, room: $("room").value, scene: state.scene});
    $("episode").textContent = `${state.index + 1} of ${state.count} (${state.scene})`;
    $("game").hidden = false;
    show(state);
    refresh();
    document.activeElement.blur();
  } catch (e) {
    $("error").textContent = e.message;
  }
}

async function press(key) {
  if (game === null || game.over) return;
  try {
    show(await api(`/api/play/${game.id}/key`, {key}));
    refresh();
  } catch (e) {
    $("error").textContent = e.message;
  }
}

document.addEventListener("keydown", (event) => {
  if (options === null || game === null || game.over) return;
  if (["INPUT", "SELECT", "BUTTON"].includes(event.target.tagName) && event.target.type !== "checkbox") return;
  const key = event.key.length === 1 && event.key !== " " ? event.key.toLowerCase() : event.key;
  if (!(key in options.keys) || event.ctrlKey || event.metaKey || event.altKey) return;
  event.preventDefault();
  queue = queue.then(() => press(key));
});
$("start").addEventListener("click", start);
$("next").addEventListener("click", start);
for (const id of ["aid-boxes", "aid-map"]) {
  $(id).addEventListener("change", (event) => { event.target.blur(); if (game !== null) refresh(); });
}
init().catch((e) => { $("error").textContent = e.message; });
