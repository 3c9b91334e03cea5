"""The report's one page: its markup, style and script (no network, no framework; text goes in as text only).

`{{TITLE}}` and `{{SUMMARY}}` are filled by build.py with escaped HTML; the frames come from data/frames.js."""

PAGE = """<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<meta http-equiv="Content-Security-Policy" content="default-src 'none'; script-src 'self' file: 'unsafe-inline'; style-src 'unsafe-inline'; img-src 'self' file: data:">
<title>{{TITLE}}</title>
<style>
body { font: 14px/1.45 system-ui, sans-serif; margin: 0; color: #1b1f24; background: #f6f7f9; }
header { background: #1f2937; color: #fff; padding: 10px 18px; }
header h1 { font-size: 18px; margin: 0; }
main { padding: 12px 18px; }
details.summary { background: #fff; border: 1px solid #d6d9de; border-radius: 6px; padding: 8px 12px; margin-bottom: 12px; }
details.summary summary { font-weight: 600; cursor: pointer; }
table { border-collapse: collapse; margin: 6px 0 12px; background: #fff; }
th, td { border: 1px solid #d6d9de; padding: 3px 7px; text-align: left; white-space: nowrap; }
th { background: #eef0f3; }
.summary-body { overflow: auto; max-height: 38vh; }
.summary-body p { max-width: 110ch; }
.layout { display: flex; gap: 14px; align-items: flex-start; }
.list { flex: 1 1 52%; min-width: 0; }
.view { flex: 1 1 48%; min-width: 0; background: #fff; border: 1px solid #d6d9de; border-radius: 6px; padding: 10px 12px; position: sticky; top: 8px; max-height: calc(100vh - 20px); overflow-y: auto; }
.filters { display: flex; gap: 10px; flex-wrap: wrap; align-items: center; margin-bottom: 8px; }
.filters label { display: flex; gap: 4px; align-items: center; }
#frames tbody tr { cursor: pointer; }
#frames tbody tr:hover { background: #eef5ff; }
#frames tbody tr.open { background: #dbeafe; }
.swatch { display: inline-block; width: 10px; height: 10px; border-radius: 2px; margin-right: 4px; vertical-align: middle; }
.bad { color: #b71c1c; font-weight: 600; }
.muted { color: #5f6b7a; }
pre { white-space: pre-wrap; word-break: break-word; background: #f6f7f9; border: 1px solid #e3e6ea; padding: 6px 8px; margin: 4px 0 10px; max-height: 320px; overflow-y: auto; }
.view img { max-width: 100%; display: block; margin: 6px 0; }
canvas { border: 1px solid #d6d9de; background: #fbfbfc; }
button { font: inherit; padding: 3px 10px; cursor: pointer; }
</style>
</head>
<body>
<header><h1>{{TITLE}}</h1></header>
<main>
<details class="summary" open><summary>Summary: every scoring convention, safety and PDM scores, the kinematic baseline</summary>
<div class="summary-body">
{{SUMMARY}}
</div></details>
<div class="layout">
<section class="list">
<div class="filters">
<label>Scene <select id="scene"><option value="">every scene</option></select></label>
<label>Model <select id="model"><option value="">every model</option></select></label>
<label>Status <select id="status">
<option value="">every frame</option><option value="failed">failed (L2 at 1 s over 10 m)</option>
<option value="unparsed">unparsed (no plan to 3 s)</option><option value="parsed">parsed, not failed</option>
</select></label>
<span id="count" class="muted"></span>
</div>
<table id="frames"><thead><tr id="frames-head"><th>#</th><th>Frame</th></tr></thead><tbody></tbody></table>
<button id="more" hidden>Show more frames</button>
</section>
<section class="view" id="view"><p class="muted">Pick a frame to see its image, its bird's-eye plot and each model's reasoning. Frames are listed worst first.</p></section>
</div>
</main>
<script>
"use strict";
const PAGE_ROWS = 200;
let DATA = null;
const TEXT = {};
const pendingText = {};
let shown = PAGE_ROWS;

function el(tag, text, cls) {
  const node = document.createElement(tag);
  if (text !== undefined && text !== null) node.textContent = String(text);
  if (cls) node.className = cls;
  return node;
}
function metres(v) { return v === null || v === undefined ? "–" : v.toFixed(2) + " m"; }
function runState(r) {
  if (!r) return "";
  if (r.l2[2] === null) return "unparsed";
  return r.f ? "failed" : "parsed";
}
function reportData(data) { DATA = data; }
function reportText(pair) {
  TEXT[pair[0]] = pair[1];
  (pendingText[pair[0]] || []).forEach(fn => fn());
  delete pendingText[pair[0]];
}
function withText(frame, fn) {
  if (TEXT[frame.s]) { fn(); return; }
  if (pendingText[frame.s]) { pendingText[frame.s].push(fn); return; }
  pendingText[frame.s] = [fn];
  const script = document.createElement("script");
  script.src = "data/text/" + frame.x + ".js";
  document.body.appendChild(script);
}
function matches(f) {
  const scene = document.getElementById("scene").value;
  const model = document.getElementById("model").value;
  const status = document.getElementById("status").value;
  if (scene && f.s !== scene) return false;
  const runs = model ? [f.r[model]] : Object.values(f.r);
  if (model && !f.r[model]) return false;
  if (status && !runs.some(r => runState(r) === status)) return false;
  return true;
}
function renderList() {
  const body = document.querySelector("#frames tbody");
  body.replaceChildren();
  const chosen = DATA.frames.map((f, i) => [f, i]).filter(([f]) => matches(f));
  document.getElementById("count").textContent = chosen.length + " of " + DATA.frames.length + " frames";
  chosen.slice(0, shown).forEach(([f, i], rank) => {
    const tr = el("tr");
    tr.dataset.index = i;
    tr.appendChild(el("td", rank + 1));
    tr.appendChild(el("td", f.n));
    DATA.models.forEach((m, k) => {
      const r = f.r[String(k)];
      const state = runState(r);
      const td = el("td", r ? (state === "unparsed" ? "unparsed" : metres(r.l2[3])) : "–", state === "parsed" || !r ? "" : "bad");
      tr.appendChild(td);
    });
    tr.addEventListener("click", () => openFrame(i));
    body.appendChild(tr);
  });
  document.getElementById("more").hidden = chosen.length <= shown;
}
function drawPlot(canvas, f) {
  const ctx = canvas.getContext("2d");
  const W = canvas.width, H = canvas.height;
  const paths = [f.past, f.gt].concat(DATA.models.map((m, k) => (f.r[String(k)] || {}).xy || []));
  let reach = 10;
  paths.forEach(p => p.forEach(([x, y]) => { reach = Math.max(reach, Math.abs(x), Math.abs(y)); }));
  const s = (Math.min(W, H) / 2 - 14) / (reach * 1.05);
  const px = ([x, y]) => [W / 2 - y * s, H / 2 - x * s];  // x forward is up, y left is left
  ctx.clearRect(0, 0, W, H);
  ctx.strokeStyle = "#e3e6ea"; ctx.lineWidth = 1;
  for (let m = -Math.ceil(reach / 10) * 10; m <= reach; m += 10) {
    const [a] = px([0, m]); const [, b] = px([m, 0]);
    ctx.beginPath(); ctx.moveTo(a, 0); ctx.lineTo(a, H); ctx.stroke();
    ctx.beginPath(); ctx.moveTo(0, b); ctx.lineTo(W, b); ctx.stroke();
  }
  function line(points, colour, width) {
    if (!points.length) return;
    ctx.strokeStyle = colour; ctx.lineWidth = width; ctx.beginPath();
    [[0, 0]].concat(points).forEach((p, j) => { const [u, v] = px(p); j ? ctx.lineTo(u, v) : ctx.moveTo(u, v); });
    ctx.stroke();
  }
  line(f.past, "#9e9e9e", 3);
  line(f.gt, "#28c85a", 4);
  DATA.models.forEach((m, k) => { const r = f.r[String(k)]; if (r) line(r.xy, m.rgb, 2.5); });
  ctx.fillStyle = "#1f2937";
  const [u, v] = px([0, 0]); ctx.fillRect(u - 4, v - 7, 8, 14);
  ctx.fillStyle = "#5f6b7a"; ctx.font = "12px system-ui";
  ctx.fillText("grid 10 m; up is forward", 6, H - 6);
}
function openFrame(i) {
  const f = DATA.frames[i];
  location.hash = "frame=" + i;
  document.querySelectorAll("#frames tbody tr").forEach(tr => tr.classList.toggle("open", Number(tr.dataset.index) === i));
  const view = document.getElementById("view");
  view.replaceChildren();
  view.appendChild(el("h2", f.n));
  view.appendChild(el("div", "scene " + f.s + " · token " + f.t, "muted"));
  if (f.img) {
    const img = el("img"); img.src = f.img; img.alt = "front camera with the ground truth (green) and each model's corridor";
    view.appendChild(img);
  } else {
    view.appendChild(el("p", "No camera image: the report was built without this frame's dataset (pass --dataroot to add it).", "muted"));
  }
  const canvas = el("canvas"); canvas.width = 420; canvas.height = 420; canvas.id = "plot";
  view.appendChild(canvas); drawPlot(canvas, f);
  const legend = el("div");
  [["#9e9e9e", "past"], ["#28c85a", "ground truth"]].concat(DATA.models.map(m => [m.rgb, m.letter + ": " + m.name])).forEach(([c, t]) => {
    const s = el("span", null, "swatch"); s.style.background = c; legend.appendChild(s); legend.appendChild(el("span", t + "   "));
  });
  view.appendChild(legend);
  const table = el("table");
  const head = el("tr");
  ["Model", "Status", "L2 1 s", "L2 2 s", "L2 3 s", "L2 avg", "PDMS", "Intent"].forEach(h => head.appendChild(el("th", h)));
  table.appendChild(head);
  DATA.models.forEach((m, k) => {
    const r = f.r[String(k)];
    if (!r) return;
    const tr = el("tr");
    const name = el("td"); const s = el("span", null, "swatch"); s.style.background = m.rgb; name.appendChild(s); name.appendChild(el("span", m.letter + ": " + m.name));
    tr.appendChild(name);
    tr.appendChild(el("td", runState(r) + " (" + r.st + ")", runState(r) === "parsed" ? "" : "bad"));
    r.l2.forEach(v => tr.appendChild(el("td", metres(v))));
    tr.appendChild(el("td", r.p === null ? "–" : r.p.toFixed(3)));
    tr.appendChild(el("td", r.i || "–"));
    table.appendChild(tr);
  });
  view.appendChild(table);
  const reasoning = el("div"); reasoning.id = "reasoning";
  reasoning.appendChild(el("p", "Loading the answers…", "muted"));
  view.appendChild(reasoning);
  withText(f, () => {
    if (location.hash !== "#frame=" + i) return;
    reasoning.replaceChildren();
    const texts = (TEXT[f.s] || {})[f.t] || {};
    DATA.models.forEach((m, k) => {
      const stages = texts[String(k)];
      if (!stages) return;
      const box = el("details"); box.open = true;
      box.appendChild(el("summary", m.letter + ": " + m.name));
      stages.forEach(([stage, answer]) => { box.appendChild(el("strong", stage)); box.appendChild(el("pre", answer)); });
      reasoning.appendChild(box);
    });
  });
}
function start() {
  if (!DATA) { document.getElementById("count").textContent = "data/frames.js is missing: rebuild the report."; return; }
  const sceneSel = document.getElementById("scene");
  DATA.scenes.forEach(s => { const o = el("option", s); o.value = s; sceneSel.appendChild(o); });
  const modelSel = document.getElementById("model");
  const head = document.getElementById("frames-head");
  DATA.models.forEach((m, k) => {
    const o = el("option", m.letter + ": " + m.name); o.value = String(k); modelSel.appendChild(o);
    const th = el("th"); const s = el("span", null, "swatch"); s.style.background = m.rgb; th.appendChild(s);
    th.appendChild(el("span", m.letter + " L2 avg")); th.title = m.name; head.appendChild(th);
  });
  ["scene", "model", "status"].forEach(id => document.getElementById(id).addEventListener("change", () => { shown = PAGE_ROWS; renderList(); }));
  document.getElementById("more").addEventListener("click", () => { shown += PAGE_ROWS; renderList(); });
  renderList();
  const m = /^#frame=(\\d+)$/.exec(location.hash);
  if (m && DATA.frames[Number(m[1])]) openFrame(Number(m[1]));
}
</script>
<script src="data/frames.js"></script>
<script>start();</script>
</body>
</html>
"""
