//! The operator page: one self-contained HTML document (no external scripts or fonts, since
//! cell PCs are often offline) that reads the JSON API and follows the event stream.
//!
//! It shows the cell state, the robot state, the calibration, and the last job with its
//! localization and validation results, drawn as an SVG: the clearance along the program's path
//! (from the `validate` stage's `clearance` samples) with the safety margin, and the located
//! part's position.

pub const PAGE_HTML: &str = r##"<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>cell: operator</title>
<style>
body { font-family: sans-serif; margin: 1.5em; color: #222; }
h1 { font-size: 1.3em; }
section { border: 1px solid #ccc; border-radius: 4px; padding: .6em 1em; margin-bottom: 1em; }
.state { font-weight: bold; }
.ok { color: #176317; } .bad { color: #a11; } .warn { color: #a60; }
table { border-collapse: collapse; } td { padding: .1em .8em .1em 0; }
</style>
</head>
<body>
<h1>cell</h1>
<section><h2>Cell</h2>
<div>State: <span id="cell-state" class="state">connecting…</span></div>
<div id="cell-detail"></div></section>
<section><h2>Robot</h2><table id="robot"></table></section>
<section><h2>Calibration</h2><table id="calibration"></table></section>
<section><h2>Last job</h2>
<div id="job">no job yet</div>
<table id="localization"></table>
<table id="validation"></table>
<div id="picture"></div></section>
<script>
"use strict";
function esc(s) { return String(s).replace(/[&<>"]/g, c => ({"&":"&amp;","<":"&lt;",">":"&gt;","\"":"&quot;"}[c])); }
function rows(el, obj) {
  const t = document.getElementById(el);
  t.innerHTML = "";
  if (!obj || typeof obj !== "object") return;
  for (const [k, v] of Object.entries(obj)) {
    const val = (typeof v === "number") ? (Number.isInteger(v) ? v : v.toPrecision(6))
      : (typeof v === "object" ? JSON.stringify(v) : v);
    t.insertAdjacentHTML("beforeend", "<tr><td>" + esc(k) + "</td><td>" + esc(val) + "</td></tr>");
  }
}
function showStatus(s) {
  const st = document.getElementById("cell-state");
  st.textContent = s.state || "unknown";
  st.className = "state " + ({ready: "ok", running: "ok", fault: "bad"}[s.state] || "warn");
  document.getElementById("cell-detail").textContent = s.detail || "";
  rows("robot", s.robot);
}
function clearanceSvg(c, margin) {
  const w = 560, h = 160, pad = 30;
  const max = Math.max(...c, margin || 0, 1e-3);
  const x = i => pad + (w - 2 * pad) * i / Math.max(c.length - 1, 1);
  const y = v => h - pad - (h - 2 * pad) * Math.max(v, 0) / max;
  let path = c.map((v, i) => (i ? "L" : "M") + x(i).toFixed(1) + "," + y(v).toFixed(1)).join(" ");
  let svg = '<svg id="clearance-plot" xmlns="http://www.w3.org/2000/svg" width="' + w + '" height="' + h + '">';
  svg += '<line x1="' + pad + '" y1="' + (h - pad) + '" x2="' + (w - pad) + '" y2="' + (h - pad) + '" stroke="#888"/>';
  if (margin) svg += '<line x1="' + pad + '" y1="' + y(margin) + '" x2="' + (w - pad) + '" y2="' + y(margin) + '" stroke="#a11" stroke-dasharray="4"/>';
  svg += '<path d="' + path + '" fill="none" stroke="#1658a8" stroke-width="1.5"/>';
  svg += '<text x="' + pad + '" y="14" font-size="12">clearance along the path, max ' + (1000 * max).toFixed(1) + ' mm</text></svg>';
  return svg;
}
function showJob(j) {
  if (!j) return;
  document.getElementById("job").innerHTML = "Job <b>" + esc(j.id) + "</b>: <span class='state'>" + esc(j.state) + "</span>";
  const stage = name => (j.stages.find(s => s.stage === name) || {}).data;
  const loc = stage("localize"), val = stage("validate");
  rows("localization", loc ? Object.assign({stage: "localization"}, loc) : null);
  const pic = document.getElementById("picture");
  pic.innerHTML = "";
  if (val) {
    const v = Object.assign({}, val); delete v.clearance;
    rows("validation", Object.assign({stage: "validation"}, v));
    if (Array.isArray(val.clearance) && val.clearance.length) pic.innerHTML = clearanceSvg(val.clearance, val.margin);
  } else rows("validation", null);
}
async function refresh() {
  try {
    showStatus(await (await fetch("/api/status")).json());
    rows("calibration", await (await fetch("/api/calibration")).json());
    const jobs = (await (await fetch("/api/jobs")).json()).jobs;
    if (jobs.length) showJob(await (await fetch("/api/jobs/" + encodeURIComponent(jobs[0].id))).json());
  } catch (e) {
    document.getElementById("cell-state").textContent = "no connection";
  }
}
// The live stream opens once the first picture is up: the page is useful even where a proxy
// holds streams back, and a headless browser can render the page before the stream starts.
refresh().then(() => setTimeout(() => {
  const es = new EventSource("/api/events");
  es.addEventListener("status", e => showStatus(JSON.parse(e.data)));
  es.addEventListener("job", () => refresh());
}, 2000));
</script>
</body>
</html>
"##;
