// The viewer: pick a recording and an episode, step or play through its frames, export it as a video.
"use strict";
const FILTERS = {split: "split", mode: "mode", room: "room_type", outcome: "outcome"};
let episodes = [];
let current = null; // {rec, number, steps}
let step = 0;
let playing = null;
let liveTimer = null;
let liveShown = null;

function fill(select, entries, chosen) {
  // entries: [value, label] pairs
  select.replaceChildren(...entries.map(([v, label]) => new Option(label, v, false, v === chosen)));
}

const plain = (values) => values.map((v) => [v, v.replaceAll("_", " ")]);

async function loadSources(chosen) {
  const s = await api("/api/watch/sources");
  const keep = chosen ?? $("recording").value;
  fill($("recording"), s.recordings.map((r) => [r.id, `${r.id}: ${r.method}${r.version == null ? "" : ` v${r.version}`}, ${r.episodes} episodes`]), keep);
  fill($("checkpoint"), plain(s.checkpoints), $("checkpoint").value);
  fill($("run"), plain(s.runs), $("run").value);
  fill($("rec-split"), plain(s.splits), $("rec-split").value || "unseen_scenes_known_targets");
  fill($("rec-mode"), plain(s.modes), $("rec-mode").value);
  if ($("recording").value && $("recording").value !== (current && current.rec)) await loadEpisodes();
}

async function loadEpisodes() {
  const rec = $("recording").value;
  if (!rec) return;
  const data = await api(`/api/watch/episodes?rec=${encodeURIComponent(rec)}`);
  episodes = data.episodes;
  for (const [id, field] of Object.entries(FILTERS)) {
    const values = [...new Set(episodes.map((e) => e[field]))].sort();
    fill($(id), [["", "any"], ...plain(values)], $(id).value);
  }
  listEpisodes();
}

function listEpisodes() {
  const shown = episodes.filter((e) => Object.entries(FILTERS).every(([id, f]) => !$(id).value || e[f] === $(id).value));
  $("episodes").replaceChildren(...shown.map((e) => new Option(
    `#${e.number} ${e.scene} ${e.target}${e.player ? ` (${e.player})` : ""}: ${e.outcome.replace("_", " ")}, ${e.steps} steps (shortest ${e.shortest})`,
    e.number)));
}

function openEpisode(number) {
  const e = episodes.find((x) => x.number === number);
  current = {rec: $("recording").value, number, steps: e.steps};
  $("slider").max = e.steps;
  $("info").textContent = `${e.split.replaceAll("_", " ")}, ${e.mode === "done" ? "with" : "without"} Done: ` +
    `${e.outcome.replace("_", " ")} in ${e.steps} steps, shortest ${e.shortest}, SPL ${e.spl.toFixed(3)}`;
  const base = `/api/watch/video?rec=${encodeURIComponent(current.rec)}&episode=${number}`;
  $("export-mp4").href = `${base}&format=mp4`;
  $("export-gif").href = `${base}&format=gif`;
  go(0);
}

function go(t) {
  if (current === null) return;
  step = Math.max(0, Math.min(current.steps, t));
  $("frame").src = `/api/watch/frame?rec=${encodeURIComponent(current.rec)}&episode=${current.number}&step=${step}`;
  $("slider").value = step;
  $("step-label").textContent = `step ${step} / ${current.steps}`;
  document.body.dataset.step = step;
}

function play(on) {
  clearTimeout(playing);
  playing = null;
  $("play").textContent = on ? "pause" : "play";
  if (!on) return;
  if (current !== null && step >= current.steps) go(0);
  const tick = () => {
    if (current === null || step >= current.steps) return play(false);
    go(step + 1);
    playing = setTimeout(tick, 1000 / Number($("speed").value));
  };
  playing = setTimeout(tick, 1000 / Number($("speed").value));
}

async function record() {
  const body = {checkpoint: $("checkpoint").value, split: $("rec-split").value, mode: $("rec-mode").value};
  try {
    const job = await api("/api/watch/record", body);
    $("job").textContent = `${job.state}${job.message ? `: ${job.message}` : ""}`;
    if (job.state === "ready") await loadSources(job.recording);
    else if (job.state === "running" || job.state === "busy") setTimeout(record, 2000);
  } catch (e) {
    $("job").textContent = e.message;
  }
}

async function follow() {
  if (!$("live").checked) return;
  const q = new URLSearchParams({run: $("run").value, split: $("rec-split").value, mode: $("rec-mode").value});
  try {
    const live = await api(`/api/watch/live?${q}`);
    const ev = live.evaluation;
    const head = ev && ev.results && ev.results.unseen_scenes_known_targets;
    const measures = head && head.done ? `, success ${(100 * head.done.overall.success).toFixed(1)}%, SPL ${head.done.overall.spl.toFixed(3)} on unseen scenes` : "";
    $("live-status").textContent = `${live.checkpoint}: ${live.state}${live.message ? ` (${live.message})` : ""}` +
      (ev ? `; the evaluator's latest: version ${ev.version}, ${ev.frames} frames${measures}` : "");
    if (live.state === "ready" && live.recording !== liveShown) {
      liveShown = live.recording;
      await loadSources(live.recording);
      await loadEpisodes();
      if (episodes.length) { openEpisode(episodes[episodes.length - 1].number); play(true); }
    }
  } catch (e) {
    $("live-status").textContent = e.message;
  }
  liveTimer = setTimeout(follow, 3000);
}

$("recording").addEventListener("change", () => loadEpisodes().catch((e) => { $("error").textContent = e.message; }));
for (const id of Object.keys(FILTERS)) $(id).addEventListener("change", listEpisodes);
$("episodes").addEventListener("change", () => openEpisode(Number($("episodes").value)));
$("first").addEventListener("click", () => go(0));
$("prev").addEventListener("click", () => go(step - 1));
$("next").addEventListener("click", () => go(step + 1));
$("last").addEventListener("click", () => go(current ? current.steps : 0));
$("slider").addEventListener("input", () => go(Number($("slider").value)));
$("play").addEventListener("click", () => play(playing === null));
$("reload").addEventListener("click", () => loadSources());
$("record").addEventListener("click", record);
$("live").addEventListener("change", () => { clearTimeout(liveTimer); liveShown = null; follow(); });
loadSources().catch((e) => { $("error").textContent = e.message; });
