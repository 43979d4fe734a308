// The operator panel: starts a procedure through the JSON API, follows it by Server-Sent
// Events, shows the prompts as a dialog. No library, no build step.
"use strict";
const $ = (id) => document.getElementById(id);
const SVG = "http://www.w3.org/2000/svg";
let current = null;   // the run followed
let source = null;    // its EventSource
let shownPrompt = null;
let finishedShown = false; // the followed run's final status is on screen

async function api(method, url, body) {
  const init = { method, headers: {} };
  if (body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const r = await fetch(url, init);
  let j = null;
  try { j = await r.json(); } catch (e) { /* not JSON */ }
  if (!r.ok) throw new Error((j && j.error) || `${r.status} ${r.statusText}`);
  return j;
}

function say(text) { $("message").textContent = text || ""; }

async function loadProfiles() {
  const { profiles } = await api("GET", "/api/profiles");
  const sel = $("profile");
  sel.replaceChildren();
  for (const p of profiles) {
    const o = document.createElement("option");
    o.value = p.file;
    o.textContent = p.error ? `${p.file} (does not read)` : `${p.file}: ${p.name} (${p.kind})`;
    o.disabled = !!p.error;
    sel.append(o);
  }
}

function fmt(v, digits) { return v === null || v === undefined ? "–" : v.toFixed(digits); }
function duration(s) {
  if (s === null || s === undefined) return "–";
  s = Math.round(s);
  return s >= 60 ? `${Math.floor(s / 60)} min ${s % 60} s` : `${s} s`;
}

function cells(tr, values) {
  for (const v of values) {
    const td = document.createElement("td");
    td.textContent = v;
    tr.append(td);
  }
  return tr;
}

function el(name, attrs, text) {
  const e = document.createElementNS(SVG, name);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (text !== undefined) e.textContent = text;
  return e;
}

// The live estimate converging: azimuth − expected (arcsec) ± σ against the limits.
function plot(live) {
  const svg = $("plot");
  svg.replaceChildren();
  if (!live || live.series.length === 0) return;
  const W = 640, H = 260, L = 50, R = 10, T = 10, B = 30;
  const pts = live.series;
  // Three times the limit (an early estimate far off is drawn at the edge); without a
  // limit, what the latter half of the estimates spans.
  const late = pts.slice(Math.floor(pts.length / 2));
  let span = live.limit_arcsec
    ? 3 * live.limit_arcsec
    : 1.15 * Math.max(1, ...late.map((p) => Math.abs(p[1]) + p[2]));
  const x = (f) => L + f * (W - L - R);
  const y = (v) => T + (H - T - B) * (0.5 - v / (2 * span));
  const clamp = (v) => Math.max(-span, Math.min(span, v));
  svg.append(el("rect", { x: L, y: T, width: W - L - R, height: H - T - B, fill: "#fafbfc", stroke: "#ccd" }));
  const hline = (v, color, label) => {
    if (Math.abs(v) > span) return;
    svg.append(el("line", { x1: L, x2: W - R, y1: y(v), y2: y(v), stroke: color, "stroke-dasharray": "5 3" }));
    svg.append(el("text", { x: L - 4, y: y(v) + 4, fill: color, "text-anchor": "end" }, label));
  };
  if (live.limit_arcsec) { hline(live.limit_arcsec, "#c11", `+${live.limit_arcsec}″`); hline(-live.limit_arcsec, "#c11", `−${live.limit_arcsec}″`); }
  if (live.marginal_arcsec) { hline(live.marginal_arcsec, "#e90", `+${live.marginal_arcsec}″`); hline(-live.marginal_arcsec, "#e90", `−${live.marginal_arcsec}″`); }
  hline(0, "#185", live.expected_azimuth_deg === null ? "latest" : "ref");
  const upper = pts.map((p) => `${x(p[0])},${y(clamp(p[1] + p[2]))}`);
  const lower = pts.map((p) => `${x(p[0])},${y(clamp(p[1] - p[2]))}`).reverse();
  svg.append(el("polygon", { points: upper.concat(lower).join(" "), fill: "#8ab4e8", "fill-opacity": 0.35 }));
  svg.append(el("polyline", { points: pts.map((p) => `${x(p[0])},${y(clamp(p[1]))}`).join(" "), fill: "none", stroke: "#1554a0", "stroke-width": 2 }));
  for (const p of pts.slice(-1)) svg.append(el("circle", { cx: x(p[0]), cy: y(clamp(p[1])), r: 4, fill: "#1554a0" }));
  svg.append(el("text", { x: L, y: H - 8 }, `run ${live.run} recorded →`));
  svg.append(el("text", { x: W - R - 200, y: H - 8 }, "azimuth − expected ± σ, arcsec"));
}

function render(st) {
  $("title").textContent = `run ${st.id}: ${st.profile_name}${st.dut_serial ? ", DUT " + st.dut_serial : ""}`;
  $("state").textContent = st.state.replaceAll("_", " ");
  $("phase").textContent = st.progress.phase || "";
  $("progress").value = st.progress.fraction;
  $("elapsed").textContent = duration(st.progress.elapsed_s);
  $("eta").textContent = duration(st.progress.eta_s);
  const live = st.live;
  $("live-azimuth").textContent = live && live.azimuth_deg !== null
    ? `run ${live.run} (${live.direction}): azimuth ${fmt(live.azimuth_deg, 4)}° ± ${fmt(live.sigma_arcsec, 0)}″`
    : "";
  plot(live);
  const runs = $("runs");
  runs.replaceChildren(...st.runs.map((r) => cells(document.createElement("tr"), [
    r.run, r.direction, `${r.base_angle_deg}°`, r.ended,
    r.azimuth_deg === null ? "–" : `${fmt(r.azimuth_deg, 4)}°`,
    r.sigma_arcsec === null ? "–" : `${fmt(r.sigma_arcsec, 1)}″`,
    r.error_arcsec === null ? "–" : `${fmt(r.error_arcsec, 1)}″`,
  ])));
  const ms = $("measurements");
  ms.replaceChildren(...st.measurements.map((m) => {
    const tr = cells(document.createElement("tr"), [m.name, m.value.toPrecision(5), m.unit, m.outcome]);
    tr.className = m.outcome;
    return tr;
  }));
  $("run-error").textContent = st.error || "";
  const finished = st.state === "finished";
  const out = $("outcome");
  out.textContent = finished ? st.outcome : "";
  out.className = st.outcome;
  const rep = $("report");
  rep.hidden = !st.report;
  if (st.report) { rep.href = st.report; rep.textContent = `report of run ${st.id}`; }
  $("abort").disabled = finished;
  $("estop").disabled = finished;
  $("start").disabled = st.devices_busy;
  // Not modal: Abort and EMERGENCY STOP stay reachable on the page (and are in the dialog).
  const dlg = $("prompt");
  if (st.prompt && shownPrompt !== st.prompt.id) {
    shownPrompt = st.prompt.id;
    $("prompt-text").textContent = st.prompt.text;
    if (!dlg.open) dlg.show();
  } else if (!st.prompt && dlg.open) {
    dlg.close();
  }
  if (st.not_indexed) $("run-error").textContent = (st.error ? st.error + "\n" : "") + st.not_indexed;
  finishedShown = finished && !st.devices_busy;
  if (finishedShown && source) { source.close(); source = null; }
}

function follow(id) {
  current = id;
  shownPrompt = null;
  finishedShown = false;
  if (source) source.close();
  source = new EventSource(`/api/runs/${id}/events`);
  source.addEventListener("status", (e) => { $("link").textContent = ""; render(JSON.parse(e.data)); });
  source.onerror = () => {
    if (source) $("link").textContent = "connection to the bench lost: retrying…";
  };
}

// A run started elsewhere (another page, a script) is followed as soon as it starts, and a
// lost server is said so, even when no run is being followed.
async function watchBench() {
  try {
    const { active } = await api("GET", "/api/runs");
    if (source === null) $("link").textContent = "";
    if (active !== null && active !== current) follow(active);
  } catch (e) {
    $("link").textContent = "connection to the bench lost: retrying…";
  }
}
setInterval(watchBench, 2000);

async function act(path) {
  if (current === null) return;
  try { render(await api("POST", `/api/runs/${current}/${path}`, {})); say(""); }
  catch (e) { say(e.message); }
}

async function emergencyStop() {
  if (current === null) return;
  $("prompt").close();
  try { const r = await api("POST", `/api/runs/${current}/emergency-stop`, {}); render(r.status); }
  catch (e) { say(e.message); }
}

$("start").addEventListener("click", async () => {
  say("");
  try {
    const { id } = await api("POST", "/api/runs", {
      profile: $("profile").value,
      dut_serial: $("dut").value || null,
      operator: $("operator").value || null,
    });
    follow(id);
  } catch (e) { say(e.message); }
});
$("abort").addEventListener("click", () => act("abort"));
$("estop").addEventListener("click", emergencyStop);
$("prompt-estop").addEventListener("click", emergencyStop);
$("prompt-abort").addEventListener("click", () => { $("prompt").close(); act("abort"); });
$("prompt-done").addEventListener("click", async () => {
  const dlg = $("prompt");
  dlg.close();
  try { await api("POST", `/api/runs/${current}/answer`, { prompt_id: shownPrompt }); }
  catch (e) {
    // Not answered: show the prompt again with the next status.
    shownPrompt = null;
    say(e.message);
  }
});
// Escape must not dismiss a prompt unanswered: the procedure still waits for it.
$("prompt").addEventListener("cancel", (e) => e.preventDefault());

(async () => {
  try {
    await loadProfiles();
    const { active, runs } = await api("GET", "/api/runs");
    if (active !== null) follow(active);
    else if (runs.length) { current = runs[runs.length - 1].id; render(runs[runs.length - 1]); }
  } catch (e) { say(e.message); }
})();
