// couav monitor page: draws GET /api/stream (Server-Sent Events) on a local metric grid.
// No libraries, no network but the monitor itself. Positions are ENU metres from home.
"use strict";

const PALETTE = ["#4cc9f0", "#f72585", "#ffd166", "#06d6a0", "#b388ff", "#ff8c42", "#8ecae6", "#e9c46a",
  "#90be6d", "#f28482", "#43aa8b", "#f9c74f"];
const $ = (s) => document.querySelector(s);
const el = (tag, props = {}, ...kids) => {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(props)) {
    if (k === "class") e.className = v; else if (k === "text") e.textContent = v;
    else if (k.startsWith("on")) e.addEventListener(k.slice(2), v); else e.setAttribute(k, v);
  }
  for (const k of kids) e.append(k);
  return e;
};
const fmt = (v, d = 1) => (v === null || v === undefined || Number.isNaN(v)) ? "—" : Number(v).toFixed(d);
const css = (name) => getComputedStyle(document.body).getPropertyValue(name).trim();

let S = null;              // latest state from the monitor
let dismissed = "";        // the critical alert the operator clicked away
let selected = null;       // selected UAV id
const colors = {};         // UAV id -> colour
const view = { cx: 0, cy: 0, scale: 4, fitted: false, follow: true };
const appSeq = {};         // app -> seq rendered
const appValues = {};      // app -> {widget: value} as the operator set them

function colorOf(id) {
  if (!colors[id]) colors[id] = PALETTE[Object.keys(colors).length % PALETTE.length];
  return colors[id];
}

// ------------------------------------------------------------------ live feed
function connect() {
  const es = new EventSource("/api/stream");
  es.onmessage = (m) => {
    try { S = JSON.parse(m.data); } catch (e) { return; }
    setConn(true);
    render();
  };
  es.onerror = () => { setConn(false); };
}
function setConn(ok) {
  const c = $("#conn");
  c.textContent = ok ? "live" : "reconnecting…";
  c.className = "badge " + (ok ? "ok" : "bad");
}

// ------------------------------------------------------------------ HTTP helpers
async function post(path, body) {
  const r = await fetch(path, { method: "POST", headers: { "Content-Type": "application/json" },
    body: JSON.stringify(body) });
  let data = {};
  try { data = await r.json(); } catch (e) { data = { error: "HTTP " + r.status }; }
  return { status: r.status, data };
}
function toast(text, kind = "") {
  const t = el("div", { class: "toast " + kind, text });
  $("#toasts").append(t);
  setTimeout(() => t.remove(), 6000);
}
function confirmDialog(title, text, extra) {
  return new Promise((resolve) => {
    $("#modal-title").textContent = title;
    $("#modal-text").textContent = text;
    const x = $("#modal-extra"); x.innerHTML = ""; if (extra) x.append(extra);
    $("#modal").classList.remove("hidden");
    const done = (v) => { $("#modal").classList.add("hidden"); ok.onclick = null; cancel.onclick = null; resolve(v); };
    const ok = $("#modal-ok"), cancel = $("#modal-cancel");
    ok.onclick = () => done(true); cancel.onclick = () => done(false);
    ok.focus();
  });
}

// ------------------------------------------------------------------ commands
async function command(uav, kind) {
  const who = uav === "all" ? "every UAV" : uav;
  const ok = await confirmDialog(`${kind.toUpperCase()} ${who}?`,
    `This sends a high-priority ${kind} command to ${who}. The UAV${uav === "all" ? "s" : ""} will move.`);
  if (!ok) return;
  const { status, data } = await post("/api/command", { uav, kind, confirm: true });
  if (status !== 200) { toast(`${kind} ${who}: ${data.error}`, "bad"); return; }
  for (const a of data.acks) {
    const good = a.state === "done" || a.state === "accepted";
    toast(`${a.uav}: ${kind} ${a.state}${a.reason ? " — " + a.reason : ""}`, good ? "good" : "bad");
  }
}
document.addEventListener("click", (ev) => {
  const b = ev.target.closest("button[data-cmd]");
  if (b) command(b.dataset.uav, b.dataset.cmd);
});

// ------------------------------------------------------------------ task file
let taskFile = null;
$("#task-file").addEventListener("change", async (ev) => {
  const f = ev.target.files[0];
  taskFile = f ? { name: f.name, text: await f.text() } : null;
  if (taskFile) validateTask();
});
async function validateTask() {
  if (!taskFile) { toast("choose a task file first", "bad"); return null; }
  const { status, data } = await post("/api/task/validate", taskFile);
  if (status !== 200) { toast(data.error || "validation failed", "bad"); return null; }
  toast(data.ok ? `${data.file}: valid (${data.uavs.length} UAVs)` : `${data.file}: ${data.problems.length} problem(s)`,
    data.ok ? "good" : "bad");
  return data;
}
$("#validate-btn").addEventListener("click", validateTask);
$("#start-btn").addEventListener("click", async () => {
  const v = await validateTask();
  if (!v || !v.ok) return;
  const ok = await confirmDialog(`Start ${taskFile.name}?`,
    `The task goes to ${v.uavs.join(", ")}; they will take off and fly it.`);
  if (!ok) return;
  const { status, data } = await post("/api/task/start", { ...taskFile, confirm: true });
  toast(status === 200 ? `task ${data.task} started` : `not started: ${data.error}`, status === 200 ? "good" : "bad");
});
document.querySelectorAll("button[data-task]").forEach((b) => b.addEventListener("click", async () => {
  const task = S && S.steps.length ? S.steps[S.steps.length - 1].task : null;
  if (!task) { toast("no task is running", "bad"); return; }
  const kind = b.dataset.task;
  if (!(await confirmDialog(`${kind} task ${task}?`, `Sends ${kind} to every member of ${task}.`))) return;
  const { status, data } = await post("/api/task/control", { task, kind, confirm: true });
  if (status !== 200) { toast(data.error, "bad"); return; }
  for (const a of data.acks) toast(`${a.uav}: ${kind} ${a.state}${a.reason ? " — " + a.reason : ""}`,
    a.state === "done" || a.state === "accepted" ? "good" : "bad");
}));

// ------------------------------------------------------------------ rendering: panels
function render() {
  if (!S) return;
  renderSummary(); renderFleet(); renderTask(); renderEvents(); renderAcks(); renderApps();
  drawEnergy();
  if (!view.fitted && (S.uavs.some((u) => u.east !== null) || S.plan)) { fit(); view.fitted = true; }
  else if (view.follow) keepInView();
  drawMap();
}

function renderSummary() {
  const n = S.uavs.length, lost = S.uavs.filter((u) => u.lost).length;
  const air = S.uavs.filter((u) => u.in_air && !u.lost).length;
  const warn = S.events.filter((e) => e.severity !== "info").length;
  const s = $("#summary");
  s.innerHTML = "";
  s.append(el("span", {}, el("b", { text: String(n) }), " UAVs · ", el("b", { text: String(air) }), " in air · "));
  s.append(el("span", { class: lost ? "bad" : "", text: `${lost} lost` }));
  s.append(el("span", { text: ` · range ${fmt(S.comm_range_m, 0)} m · ${warn} warning${warn === 1 ? "" : "s"}` }));
  const crit = S.events.filter((e) => e.severity === "critical" || e.severity === "emergency");
  const last = crit[crit.length - 1], a = $("#alert");
  if (last && S.wall_time - last.t < 120 && String(last.t) !== dismissed) {
    a.textContent = `${last.severity.toUpperCase()} ${last.uav}: ${last.kind} ${last.text}`;
    a.dataset.t = String(last.t); a.classList.remove("hidden");
  } else a.classList.add("hidden");
  const g = S.graph, b = $("#graph-badge");
  if (g.components === 0) { b.textContent = "graph: no UAVs"; b.className = "badge"; }
  else if (!g.connected) { b.textContent = `graph BROKEN: ${g.components} parts`; b.className = "badge bad"; }
  else if (g.breaks_in_s !== null) {
    b.textContent = `graph breaks in ${fmt(g.breaks_in_s, 1)} s (${g.break_link.join("–")})`; b.className = "badge warn";
  } else {
    b.textContent = `graph connected · margin ${fmt(g.min_margin_m, 0)} m`; b.className = "badge ok";
  }
}

const rows = {};
function renderFleet() {
  const tb = $("#fleet tbody");
  $("#fleet-count").textContent = `${S.uavs.length} UAVs`;
  const seen = new Set();
  for (const u of S.uavs) {
    seen.add(u.id);
    let r = rows[u.id];
    if (!r) {
      r = rows[u.id] = el("tr", { "data-id": u.id });
      for (let i = 0; i < 11; i++) r.append(el("td"));
      r.cells[0].append(el("span", { class: "swatch" }), el("span"));
      r.cells[0].firstChild.style.background = colorOf(u.id);
      const act = r.cells[10]; act.className = "act";
      for (const k of ["hold", "rtl", "land"]) {
        act.append(el("button", { "data-cmd": k, "data-uav": u.id, class: k === "land" ? "danger" : "warn",
          title: `${k} ${u.id}`, text: k === "rtl" ? "RTL" : k }));
      }
      r.addEventListener("click", (ev) => { if (!ev.target.closest("button")) { selected = u.id; render(); } });
      tb.append(r);
    }
    const c = r.cells;
    c[0].lastChild.textContent = u.id;
    c[0].title = u.lost ? `lost: ${u.lost_reason}` : `last status ${fmt(u.age_s, 1)} s ago`;
    c[1].textContent = (u.mode || "—") + (u.paused ? " · paused" : "");
    c[1].className = u.paused ? "low" : "";
    c[1].title = u.paused ? "its task is paused (pause/resume from the task panel)" : "";
    c[2].textContent = u.armed ? "yes" : "no";
    c[3].textContent = fmt(u.rel_alt, 1);
    c[4].textContent = fmt(u.speed, 1);
    c[5].textContent = fmt(u.battery_v, 2);
    c[6].textContent = fmt(u.battery_pct, 0);
    c[6].className = u.battery_pct !== null && u.battery_pct < 15 ? "crit" : u.battery_pct !== null && u.battery_pct < 30 ? "low" : "";
    const left = u.energy ? u.energy.left_at_landing_pct : null;
    c[7].textContent = left === null ? "—" : fmt(left, 0) + " %";
    c[7].className = left !== null && left < 10 ? "crit" : left !== null && left < 20 ? "low" : "";
    c[7].title = u.energy && u.energy.capacity_j ? `pack ${fmt(u.energy.capacity_j / 1000, 0)} kJ (${u.energy.capacity_measured ? "measured in flight" : "configured"}); predicted ${fmt((u.energy.predicted_j || 0) / 1000, 1)} kJ, flown ${fmt(u.energy.flown_j / 1000, 1)} kJ` : "needs a plan with predicted energy";
    c[8].textContent = u.link_quality === null ? "—" : fmt(u.link_quality * 100, 0) + " %";
    c[8].className = u.link_quality === null ? "" : u.link_quality <= 0 ? "crit" : u.link_quality < 1 - 0.8 ? "low" : "";
    const gl = u.ground_link;
    c[8].title = "best link to another UAV (distance against the range)" + (gl ? `; ground: ${gl.rtt_ms === null ? "no answer" : fmt(gl.rtt_ms, 1) + " ms"}, ${fmt(gl.loss * 100, 0)} % lost of the last ${gl.samples} pings` : "");
    if (gl && gl.loss >= 0.5) c[8].className = "crit";
    c[9].textContent = u.step === null ? "—" : String(u.step);
    r.className = (u.lost ? "lost " : "") + (selected === u.id ? "sel" : "");
  }
  for (const id of Object.keys(rows)) if (!seen.has(id)) { rows[id].remove(); delete rows[id]; }
}

function renderTask() {
  const te = S.task_errors, box = $("#task-errors");
  const key = JSON.stringify(te);
  if (box.dataset.key !== key) {
    box.dataset.key = key; box.innerHTML = "";
    if (te.ok === true) box.append(el("div", { class: "ok", text: `✔ ${te.file}: no problems` }));
    else if (te.ok === false) {
      box.append(el("div", { class: "bad-head", text: `✘ ${te.file}: ${te.problems.length} problem(s) — nothing was sent` }));
      const ul = el("ul", { id: "task-problems" });
      for (const p of te.problems) ul.append(el("li", {}, el("code", { text: p.path || "(file)" }), " " + p.message));
      box.append(ul);
    }
  }
  const st = $("#steps"); st.innerHTML = "";
  for (const t of S.steps) {
    const bar = el("div", { class: "step-bar" }, el("div"));
    // without the task's size (no assignment seen) the bar stays empty rather than guess
    bar.firstChild.style.width = t.steps_total ? `${Math.min(100, 100 * t.steps_done / t.steps_total)}%` : "0%";
    st.append(el("div", { class: "step-row" }, el("b", { text: t.task }),
      el("span", { text: `step ${t.current_step}${t.steps_total ? " / " + t.steps_total : ""}` }), bar));
    if (t.waiting_for.length) {
      st.append(el("div", { class: "waiting", text: `waiting for ${t.waiting_for.join(", ")} (arrived: ${t.arrived.join(", ") || "none"})` }));
    }
  }
}

function renderEvents() {
  const only = $("#only-warn").checked, ul = $("#events");
  const evs = S.events.filter((e) => !only || e.severity !== "info").slice(-120).reverse();
  const key = evs.length + ":" + (evs[0] ? evs[0].t + evs[0].text : "");
  if (ul.dataset.key === key) return;
  ul.dataset.key = key; ul.innerHTML = "";
  for (const e of evs) {
    const t = new Date(e.t * 1000).toLocaleTimeString([], { hour12: false });
    ul.append(el("li", { class: "sev-" + e.severity }, el("span", { class: "t", text: t }),
      `${e.severity.toUpperCase()} ${e.uav} ${e.kind}: ${e.text}`));
  }
}
function renderAcks() {
  const ul = $("#acks"), acks = S.acks.slice().reverse();
  const key = acks.length + ":" + (acks[0] ? acks[0].cmd_id + acks[0].state : "");
  if (ul.dataset.key === key) return;
  ul.dataset.key = key; ul.innerHTML = "";
  for (const a of acks) {
    const t = new Date(a.t * 1000).toLocaleTimeString([], { hour12: false });
    ul.append(el("li", { class: "ack-" + a.state.replace(" ", "") }, el("span", { class: "t", text: t }),
      `${a.uav} ${a.cmd_id}: ${a.state}${a.reason ? " — " + a.reason : ""}`));
  }
}

// ------------------------------------------------------------------ application panels (GUI APIs)
function renderApps() {
  const box = $("#apps");
  for (const app of Object.keys(appSeq)) {
    if (!S.gui[app]) { const c = document.getElementById("app-" + app); if (c) c.remove(); delete appSeq[app]; }
  }
  for (const [app, spec] of Object.entries(S.gui)) {
    if (appSeq[app] === spec.seq) continue;
    let card = document.getElementById("app-" + app);
    const focus = document.activeElement;
    // never redraw an input from under the operator's fingers: wait until it loses focus
    if (card && focus && card.contains(focus) && ["INPUT", "SELECT"].includes(focus.tagName)) continue;
    appSeq[app] = spec.seq;
    const vals = appValues[app] = appValues[app] || {};
    const fresh = el("section", { class: "card app-card", id: "app-" + app },
      el("h2", {}, el("span", { text: spec.title }), el("span", { class: "tag", text: "app: " + app })));
    for (const p of spec.panels) {
      const pe = el("div", { class: "app-panel", id: `panel-${app}-${p.id}` }, el("h3", { text: p.title }));
      const row = el("div", { class: "controls" });
      for (const w of p.widgets) row.append(widget(app, spec, w, vals));
      pe.append(row); fresh.append(pe);
    }
    if (card) card.replaceWith(fresh); else box.append(fresh);
  }
}
function widget(app, spec, w, vals) {
  const id = `w-${app}-${w.id}`;
  const change = (v) => { vals[w.id] = v; appEvent(app, w, v); };
  if (w.type === "button") {
    return el("button", { id, class: w.style === "normal" ? "" : w.style, text: w.label, onclick: async () => {
      if (w.confirm && !(await confirmDialog(w.label, w.confirm))) return;
      appEvent(app, w, null);
    } });
  }
  if (w.type === "text" || w.type === "number") {
    const inp = el("input", { id, type: w.type, placeholder: w.placeholder || "" });
    if (w.type === "number") { for (const k of ["min", "max", "step"]) if (w[k] !== null && w[k] !== undefined) inp.setAttribute(k, w[k]); }
    inp.value = w.id in vals ? vals[w.id] : w.value;
    inp.addEventListener("change", () => change(w.type === "number" ? Number(inp.value) : inp.value));
    return el("label", { class: "field" }, w.label, inp);
  }
  if (w.type === "select") {
    const s = el("select", { id });
    for (const o of w.options) s.append(el("option", { value: o, text: o }));
    s.value = w.id in vals ? vals[w.id] : w.value;
    s.addEventListener("change", () => change(s.value));
    return el("label", { class: "field" }, w.label, s);
  }
  if (w.type === "label") return el("div", { id, class: "app-label " + w.level, text: w.text });
  if (w.type === "table") {
    const t = el("table", { id });
    t.append(el("thead", {}, el("tr", {}, ...w.columns.map((c) => el("th", { text: c })))));
    const tb = el("tbody");
    for (const r of w.rows) tb.append(el("tr", {}, ...r.map((c) => el("td", { text: c === null ? "—" : String(c) }))));
    t.append(tb);
    return el("div", { class: "table-wrap", style: "width:100%" }, w.label ? el("div", { class: "muted", text: w.label }) : "", t);
  }
  if (w.type === "plot") {
    const c = el("canvas", { id, class: "app-plot" });
    requestAnimationFrame(() => linePlot(c, w.series.map((s) => ({ name: s.name, color: s.color,
      pts: s.x.map((x, i) => [x, s.y[i]]) })), w.xlabel, w.ylabel));
    return el("div", { style: "width:100%" }, w.label ? el("div", { class: "muted", text: w.label }) : "", c);
  }
  return el("span", { text: "?" });
}
function currentValues(app, spec) {
  const vals = {};
  for (const p of spec.panels) for (const w of p.widgets) {
    if (!["text", "number", "select"].includes(w.type)) continue;
    const e = document.getElementById(`w-${app}-${w.id}`);
    if (e) vals[w.id] = w.type === "number" ? Number(e.value) : e.value;
  }
  return vals;
}
async function appEvent(app, w, value) {
  const spec = S.gui[app]; if (!spec) return;
  const { status, data } = await post(`/api/gui/${app}/event`, { widget: w.id, value, values: currentValues(app, spec) });
  if (status !== 200) toast(`${app}: ${data.error}`, "bad");
  else if (!data.ok) toast(`${app}: ${data.message || "failed"}`, "bad");
  else if (data.message) toast(`${app}: ${data.message}`, "good");
}

// ------------------------------------------------------------------ plots
function setupCanvas(c) {
  const r = c.getBoundingClientRect(), dpr = window.devicePixelRatio || 1;
  const w = Math.max(50, r.width), h = Math.max(50, r.height);
  if (c.width !== Math.round(w * dpr) || c.height !== Math.round(h * dpr)) { c.width = Math.round(w * dpr); c.height = Math.round(h * dpr); }
  const g = c.getContext("2d"); g.setTransform(dpr, 0, 0, dpr, 0, 0);
  return { g, w, h };
}
function niceStep(span, n) {
  const raw = span / Math.max(n, 1), p = Math.pow(10, Math.floor(Math.log10(raw))), f = raw / p;
  return (f < 1.5 ? 1 : f < 3.5 ? 2 : f < 7.5 ? 5 : 10) * p;
}
function linePlot(c, series, xlabel, ylabel) {
  const { g, w, h } = setupCanvas(c);
  g.clearRect(0, 0, w, h);
  const L = 44, R = 8, T = 8, B = 22;
  let xs = [], ys = [];
  for (const s of series) for (const [x, y] of s.pts) { xs.push(x); ys.push(y); }
  if (!xs.length) { g.fillStyle = css("--muted"); g.font = "11px sans-serif"; g.fillText("no data yet", L, h / 2); return; }
  let x0 = Math.min(...xs), x1 = Math.max(...xs), y0 = Math.min(0, ...ys), y1 = Math.max(...ys);
  if (x1 - x0 < 1e-9) x1 = x0 + 1; if (y1 - y0 < 1e-9) y1 = y0 + 1;
  const X = (x) => L + (x - x0) / (x1 - x0) * (w - L - R), Y = (y) => h - B - (y - y0) / (y1 - y0) * (h - T - B);
  g.strokeStyle = css("--grid-major"); g.fillStyle = css("--muted"); g.font = "10px sans-serif"; g.lineWidth = 1;
  const ys_ = niceStep(y1 - y0, 4);
  for (let y = Math.ceil(y0 / ys_) * ys_; y <= y1 + 1e-9; y += ys_) {
    g.beginPath(); g.moveTo(L, Y(y)); g.lineTo(w - R, Y(y)); g.stroke(); g.fillText(String(+y.toFixed(2)), 2, Y(y) + 3);
  }
  const xs_ = niceStep(x1 - x0, 6);
  for (let x = Math.ceil(x0 / xs_) * xs_; x <= x1 + 1e-9; x += xs_) g.fillText(String(+x.toFixed(1)), X(x) - 6, h - 8);
  if (xlabel) g.fillText(xlabel, w - R - g.measureText(xlabel).width, T + 8);
  if (ylabel) g.fillText(ylabel, L + 4, T + 8);
  let lx = L + 8;
  for (const s of series) {
    g.strokeStyle = s.color; g.lineWidth = 1.8; g.setLineDash(s.dash ? [5, 4] : []);
    g.beginPath(); s.pts.forEach(([x, y], i) => (i ? g.lineTo(X(x), Y(y)) : g.moveTo(X(x), Y(y)))); g.stroke();
    if (s.name && !s.dash) { g.fillStyle = s.color; g.fillText(s.name, lx, T + 20); lx += g.measureText(s.name).width + 10; }
  }
  g.setLineDash([]);
}
function drawEnergy() {
  const series = [];
  const routes = {};
  if (S.plan) for (const r of S.plan.routes) routes[r.uav] = r;
  for (const u of S.uavs) {
    const pts = u.energy_series.map(([t, e]) => [t, e / 1000]);
    series.push({ name: u.id, color: colorOf(u.id), pts });
    const pred = u.energy ? u.energy.predicted_j : null;
    if (pred !== null) {
      // the prediction over the planned duration, then held at its total for comparison
      const r = routes[u.id], dur = r && r.times ? r.times[r.times.length - 1] - r.times[0] : null;
      const now = pts.length ? pts[pts.length - 1][0] : 0;
      const tEnd = dur || Math.max(now, 1);
      const p = [[0, 0], [tEnd, pred / 1000]];
      if (now > tEnd) p.push([now, pred / 1000]);
      series.push({ name: "", color: colorOf(u.id), dash: true, pts: p });
    }
  }
  linePlot($("#energy"), series, "vehicle time s", "flown — / predicted - -");
}

// ------------------------------------------------------------------ map
const map = $("#map");
function toScreen(e, n, w, h) { return [w / 2 + (e - view.cx) * view.scale, h / 2 - (n - view.cy) * view.scale]; }
function toWorld(x, y, w, h) { return [view.cx + (x - w / 2) / view.scale, view.cy - (y - h / 2) / view.scale]; }
function extent() {
  const pts = [];
  for (const u of S.uavs) if (u.east !== null) { pts.push([u.east, u.north]); }
  if (S.plan) {
    for (const r of S.plan.routes) for (const p of r.points) pts.push(p);
    for (const t of S.plan.targets) pts.push(t);
    for (const p of S.plan.geofence) pts.push(p);
  }
  for (const spec of Object.values(S.gui)) for (const o of spec.overlays) for (const p of o.points) pts.push(p);
  return pts;
}
function fit() {
  const pts = extent(); if (!pts.length) return;
  const r = map.getBoundingClientRect();
  let e0 = Infinity, e1 = -Infinity, n0 = Infinity, n1 = -Infinity;
  for (const [e, n] of pts) { e0 = Math.min(e0, e); e1 = Math.max(e1, e); n0 = Math.min(n0, n); n1 = Math.max(n1, n); }
  view.cx = (e0 + e1) / 2; view.cy = (n0 + n1) / 2;
  view.scale = Math.min(40, Math.max(0.05, 0.8 * Math.min(r.width / Math.max(e1 - e0, 20), r.height / Math.max(n1 - n0, 20))));
}
function keepInView() {
  const r = map.getBoundingClientRect();
  for (const u of S.uavs) {
    if (u.east === null || u.lost) continue;
    const [x, y] = toScreen(u.east, u.north, r.width, r.height);
    if (x < 40 || y < 40 || x > r.width - 90 || y > r.height - 40) { fit(); return; }
  }
}
let tileCache = {};
function drawTiles(g, w, h) {
  if (!S.tiles_url || !S.origin) return;
  // Web-Mercator tiles placed with a local tangent-plane approximation around home (display only).
  const lat0 = S.origin.lat * Math.PI / 180, mPerDegLat = 111320, mPerDegLon = 111320 * Math.cos(lat0);
  const z = Math.max(1, Math.min(20, Math.round(Math.log2(view.scale * 40075016 * Math.cos(lat0) / 256))));
  const n = Math.pow(2, z);
  const lonOf = (x) => x / n * 360 - 180, latOf = (y) => Math.atan(Math.sinh(Math.PI * (1 - 2 * y / n))) * 180 / Math.PI;
  const [we0, wn1] = toWorld(0, 0, w, h), [we1, wn0] = toWorld(w, h, w, h);
  const lonA = S.origin.lon + we0 / mPerDegLon, lonB = S.origin.lon + we1 / mPerDegLon;
  const latA = S.origin.lat + wn1 / mPerDegLat, latB = S.origin.lat + wn0 / mPerDegLat;
  const tx0 = Math.floor((lonA + 180) / 360 * n), tx1 = Math.floor((lonB + 180) / 360 * n);
  const ty = (lat) => Math.floor((1 - Math.log(Math.tan(lat * Math.PI / 180) + 1 / Math.cos(lat * Math.PI / 180)) / Math.PI) / 2 * n);
  const ty0 = ty(latA), ty1 = ty(latB);
  if ((tx1 - tx0 + 1) * (ty1 - ty0 + 1) > 80) return;
  for (let tx = tx0; tx <= tx1; tx++) for (let tyy = ty0; tyy <= ty1; tyy++) {
    const url = S.tiles_url.replace("{z}", z).replace("{x}", tx).replace("{y}", tyy);
    let img = tileCache[url];
    if (!img) { img = tileCache[url] = new Image(); img.onload = () => drawMap(); img.src = url; }
    if (!img.complete || !img.naturalWidth) continue;
    const e0 = (lonOf(tx) - S.origin.lon) * mPerDegLon, e1 = (lonOf(tx + 1) - S.origin.lon) * mPerDegLon;
    const n0 = (latOf(tyy) - S.origin.lat) * mPerDegLat, n1 = (latOf(tyy + 1) - S.origin.lat) * mPerDegLat;
    const [x0, y0] = toScreen(e0, n0, w, h), [x1, y1] = toScreen(e1, n1, w, h);
    g.drawImage(img, x0, y0, x1 - x0, y1 - y0);
  }
}
function drawGrid(g, w, h) {
  const step = niceStep(120 / view.scale, 1);
  const [e0, n1] = toWorld(0, 0, w, h), [e1, n0] = toWorld(w, h, w, h);
  g.lineWidth = 1;
  for (let pass = 0; pass < 2; pass++) {
    const s = pass ? step : step / 5;
    g.strokeStyle = css(pass ? "--grid-major" : "--grid");
    g.beginPath();
    for (let e = Math.ceil(e0 / s) * s; e <= e1; e += s) { const [x] = toScreen(e, 0, w, h); g.moveTo(x, 0); g.lineTo(x, h); }
    for (let n = Math.ceil(n0 / s) * s; n <= n1; n += s) { const [, y] = toScreen(0, n, w, h); g.moveTo(0, y); g.lineTo(w, y); }
    g.stroke();
  }
  // home
  const [hx, hy] = toScreen(0, 0, w, h);
  g.strokeStyle = css("--muted"); g.lineWidth = 1.5;
  g.beginPath(); g.arc(hx, hy, 7, 0, 2 * Math.PI); g.moveTo(hx - 11, hy); g.lineTo(hx + 11, hy); g.moveTo(hx, hy - 11); g.lineTo(hx, hy + 11); g.stroke();
  g.fillStyle = css("--muted"); g.font = "10px sans-serif"; g.fillText("H", hx + 8, hy - 8);
  // scale bar
  const bar = niceStep(150 / view.scale, 1), px = bar * view.scale;
  g.fillStyle = css("--text"); g.strokeStyle = css("--text"); g.lineWidth = 2;
  g.beginPath(); g.moveTo(14, h - 18); g.lineTo(14 + px, h - 18); g.moveTo(14, h - 23); g.lineTo(14, h - 13); g.moveTo(14 + px, h - 23); g.lineTo(14 + px, h - 13); g.stroke();
  g.font = "11px sans-serif"; g.fillText(bar >= 1000 ? `${bar / 1000} km` : `${bar} m`, 18 + px, h - 14);
  g.fillText(`grid ${step >= 1000 ? step / 1000 + " km" : step + " m"}`, 14, h - 32);
  // north arrow
  g.beginPath(); g.moveTo(w - 24, 60); g.lineTo(w - 30, 76); g.lineTo(w - 18, 76); g.closePath(); g.fill();
  g.fillText("N", w - 28, 52);
}
function poly(g, pts, w, h, close) {
  g.beginPath();
  pts.forEach((p, i) => { const [x, y] = toScreen(p[0], p[1], w, h); i ? g.lineTo(x, y) : g.moveTo(x, y); });
  if (close) g.closePath();
}
function drawMap() {
  if (!S) return;
  const { g, w, h } = setupCanvas(map);
  g.clearRect(0, 0, w, h);
  drawTiles(g, w, h);
  drawGrid(g, w, h);
  const plan = S.plan;
  if (plan && plan.geofence.length >= 3) {
    g.strokeStyle = css("--bad"); g.lineWidth = 2; g.setLineDash([10, 5]); poly(g, plan.geofence, w, h, true); g.stroke(); g.setLineDash([]);
  }
  // application overlays under the fleet
  for (const [app, spec] of Object.entries(S.gui)) for (const o of spec.overlays) {
    g.strokeStyle = o.color; g.fillStyle = o.color; g.lineWidth = 2;
    if (o.type === "polygon") { poly(g, o.points, w, h, true); g.globalAlpha = 0.15; g.fill(); g.globalAlpha = 1; g.stroke(); }
    else if (o.type === "line") { poly(g, o.points, w, h, false); g.stroke(); }
    else for (const p of o.points) { const [x, y] = toScreen(p[0], p[1], w, h); g.beginPath(); g.rect(x - 3.5, y - 3.5, 7, 7); g.fill(); }
    if (o.label && o.points.length) { const [x, y] = toScreen(o.points[0][0], o.points[0][1], w, h); g.font = "11px sans-serif"; g.fillText(o.label, x + 6, y - 6); }
  }
  if (plan) {
    for (const r of plan.routes) {
      g.strokeStyle = colorOf(r.uav); g.lineWidth = 1.5; g.setLineDash([6, 5]); g.globalAlpha = 0.8;
      poly(g, r.points, w, h, false); g.stroke(); g.setLineDash([]); g.globalAlpha = 1;
    }
    const visited = new Set(S.visited);
    plan.targets.forEach((t, i) => {
      const [x, y] = toScreen(t[0], t[1], w, h);
      g.beginPath(); g.arc(x, y, 4.5, 0, 2 * Math.PI);
      if (visited.has(i)) { g.fillStyle = css("--good"); g.fill(); } else { g.strokeStyle = css("--weak"); g.lineWidth = 2; g.stroke(); }
    });
  }
  const pos = {};
  for (const u of S.uavs) if (u.east !== null) pos[u.id] = [u.east, u.north];
  // links, coloured by quality
  for (const l of S.links) {
    const a = pos[l.a], b = pos[l.b]; if (!a || !b) continue;
    const [x0, y0] = toScreen(a[0], a[1], w, h), [x1, y1] = toScreen(b[0], b[1], w, h);
    g.strokeStyle = css(l.class === "good" ? "--good" : l.class === "weak" ? "--weak" : "--bad");
    g.lineWidth = l.class === "broken" ? 1 : 1 + 2 * l.quality; g.globalAlpha = l.class === "broken" ? 0.35 : 0.8;
    if (l.class === "broken") g.setLineDash([3, 4]);
    g.beginPath(); g.moveTo(x0, y0); g.lineTo(x1, y1); g.stroke(); g.setLineDash([]); g.globalAlpha = 1;
  }
  const gr = S.graph;
  if (gr.breaks_in_s !== null && gr.break_link) {
    const a = pos[gr.break_link[0]], b = pos[gr.break_link[1]];
    if (a && b) {
      const [x0, y0] = toScreen(a[0], a[1], w, h), [x1, y1] = toScreen(b[0], b[1], w, h);
      g.strokeStyle = css("--bad"); g.lineWidth = 3; g.setLineDash([8, 4]);
      g.beginPath(); g.moveTo(x0, y0); g.lineTo(x1, y1); g.stroke(); g.setLineDash([]);
      g.fillStyle = css("--bad"); g.font = "bold 12px sans-serif";
      g.fillText(gr.breaks_in_s === 0 ? "link lost" : `breaks in ${fmt(gr.breaks_in_s, 1)} s`, (x0 + x1) / 2 + 6, (y0 + y1) / 2 - 6);
    }
  }
  // trails and UAVs
  for (const u of S.uavs) {
    if (u.east === null) continue;
    const c = colorOf(u.id);
    if (u.trail.length > 1) { g.strokeStyle = c; g.lineWidth = 1.5; g.globalAlpha = 0.55; poly(g, u.trail, w, h, false); g.stroke(); g.globalAlpha = 1; }
    const [x, y] = toScreen(u.east, u.north, w, h);
    const a = (u.heading || 0) * Math.PI / 180;
    g.save(); g.translate(x, y); g.rotate(a);
    g.beginPath(); g.moveTo(0, -11); g.lineTo(7, 8); g.lineTo(0, 4); g.lineTo(-7, 8); g.closePath();
    g.fillStyle = u.lost ? css("--bad") : c; g.fill();
    g.strokeStyle = selected === u.id ? css("--text") : "rgba(0,0,0,.6)"; g.lineWidth = selected === u.id ? 2.5 : 1; g.stroke();
    g.restore();
    g.font = "bold 11px sans-serif"; g.fillStyle = u.lost ? css("--bad") : css("--text");
    g.fillText(u.lost ? `${u.id} LOST` : u.id, x + 12, y - 4);
    g.font = "10px sans-serif"; g.fillStyle = css("--muted");
    g.fillText(`${fmt(u.rel_alt, 0)} m · ${fmt(u.speed, 1)} m/s`, x + 12, y + 9);
    if (u.lost) { g.strokeStyle = css("--bad"); g.lineWidth = 2; g.beginPath(); g.arc(x, y, 15, 0, 2 * Math.PI); g.stroke(); }
  }
}
// pan and zoom
let drag = null;
map.addEventListener("mousedown", (e) => { drag = { x: e.clientX, y: e.clientY, cx: view.cx, cy: view.cy }; view.follow = false; updateFollow(); });
window.addEventListener("mouseup", () => { drag = null; });
map.addEventListener("mousemove", (e) => {
  const r = map.getBoundingClientRect();
  const [we, wn] = toWorld(e.clientX - r.left, e.clientY - r.top, r.width, r.height);
  $("#cursor-pos").textContent = `E ${we.toFixed(1)} m  N ${wn.toFixed(1)} m`;
  if (!drag) return;
  view.cx = drag.cx - (e.clientX - drag.x) / view.scale; view.cy = drag.cy + (e.clientY - drag.y) / view.scale; drawMap();
});
map.addEventListener("wheel", (e) => {
  e.preventDefault();
  const r = map.getBoundingClientRect(), mx = e.clientX - r.left, my = e.clientY - r.top;
  const [we, wn] = toWorld(mx, my, r.width, r.height);
  view.scale = Math.min(200, Math.max(0.01, view.scale * (e.deltaY < 0 ? 1.2 : 1 / 1.2)));
  const [we2, wn2] = toWorld(mx, my, r.width, r.height);
  view.cx += we - we2; view.cy += wn - wn2; view.follow = false; updateFollow(); drawMap();
}, { passive: false });
function updateFollow() { $("#follow-btn").classList.toggle("on", view.follow); }
$("#fit-btn").addEventListener("click", () => { fit(); drawMap(); });
$("#follow-btn").addEventListener("click", () => { view.follow = !view.follow; updateFollow(); });
$("#only-warn").addEventListener("change", () => { $("#events").dataset.key = ""; renderEvents(); });
window.addEventListener("resize", () => { drawMap(); if (S) drawEnergy(); });

// theme and settings
$("#theme-btn").addEventListener("click", () => {
  document.body.classList.toggle("light");
  try { localStorage.setItem("couav-theme", document.body.classList.contains("light") ? "light" : "dark"); } catch (e) { /* private mode */ }
  drawMap(); if (S) drawEnergy();
});
try { if (localStorage.getItem("couav-theme") === "light") document.body.classList.add("light"); } catch (e) { /* private mode */ }
$("#settings-btn").addEventListener("click", async () => {
  const inp = el("input", { type: "text", style: "width:100%", placeholder: "http://tiles.local/{z}/{x}/{y}.png (empty: grid only)" });
  inp.value = (S && S.tiles_url) || "";
  if (!(await confirmDialog("Map tiles", "A tile server of your own (offline tiles); the default is the metric grid.", inp))) return;
  const { status, data } = await post("/api/settings", { tiles_url: inp.value.trim() || null });
  toast(status === 200 ? (data.tiles_url ? "tiles: " + data.tiles_url : "grid only") : data.error, status === 200 ? "good" : "bad");
});
$("#alert").addEventListener("click", (ev) => { dismissed = ev.target.dataset.t || ""; ev.target.classList.add("hidden"); });
updateFollow();
connect();
