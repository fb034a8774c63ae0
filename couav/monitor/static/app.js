// couav monitor page: draws the monitor's live feed (Server-Sent Events) on a local metric grid.
// No libraries, no network but the monitor itself (and a tile source the operator names).
// Positions are ENU metres from home. The feed sends the whole view once, then JSON Merge
// Patches (RFC 7386) of what changed, and new trail points and energy samples apart.
"use strict";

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
// DOM writes only where something changed: each write makes the browser lay the page out again
const setText = (e, v) => { if (e.textContent !== v) e.textContent = v; };
const setClass = (e, v) => { if (e.className !== v) e.className = v; };
const setTitle = (e, v) => { if (e.title !== v) e.title = v; };
const fmt = (v, d = 1) => (v == null || Number.isNaN(v)) ? "—" : Number(v).toFixed(d);
const css = (name) => getComputedStyle(document.body).getPropertyValue(name).trim();
// uav2 before uav10, everywhere
const natural = new Intl.Collator(undefined, { numeric: true, sensitivity: "base" }).compare;

// ------------------------------------------------------------------ who may command
// The monitor prints its URL with ?token=SECRET (as a notebook server does). The page keeps it
// for this tab and takes it out of the address bar, so it is not in the history or a screenshot;
// without it the page is a read-only view.
const TOKEN = (() => {
  const q = new URLSearchParams(location.search);
  let t = q.get("token");
  if (t) {
    try { sessionStorage.setItem("couav-token", t); } catch (e) { /* private mode */ }
    q.delete("token");
    history.replaceState(null, "", location.pathname + (q.toString() ? "?" + q : "") + location.hash);
  } else {
    try { t = sessionStorage.getItem("couav-token"); } catch (e) { t = null; }
  }
  return t || "";
})();
if (!TOKEN) document.body.classList.add("readonly");

let S = null;              // the view as the monitor sent it (merge-patched)
const TR = {};             // UAV id -> trail points [[e, n], ...]
const EN = {};             // UAV id -> energy samples [[t s, J], ...] (the whole flight, decimated)
const dirtyApps = new Set();
let dismissed = "";        // the critical alert the operator clicked away
const dismissedGroups = new Set();
let selected = null;       // selected UAV id
const view = { cx: 0, cy: 0, scale: 4, fitted: false, follow: true, planId: null };
const appValues = {};      // app -> {widget: value} as the operator set them
const renderStats = { frames: 0, total_ms: 0, max_ms: 0, bytes: 0 };
window.renderStats = renderStats;

function uavs() {          // the UAVs in natural order, each with its trail
  if (!S) return [];
  return Object.keys(S.uavs).sort(natural).map((id) => ({ id, ...S.uavs[id], trail: TR[id] || [] }));
}
window.uavs = uavs;

// ------------------------------------------------------------------ live feed
function merge(target, patch) {
  for (const [k, v] of Object.entries(patch)) {
    if (v === null) delete target[k];
    else if (typeof v === "object" && !Array.isArray(v) && typeof target[k] === "object"
      && target[k] !== null && !Array.isArray(target[k])) merge(target[k], v);
    else target[k] = v;
  }
  return target;
}
function applyFrame(f) {
  if (f.full) { S = {}; for (const k of Object.keys(TR)) delete TR[k]; for (const k of Object.keys(EN)) delete EN[k]; }
  if (f.patch) {
    if (f.patch.gui) for (const app of Object.keys(f.patch.gui)) dirtyApps.add(app);
    merge(S, f.patch);
  }
  for (const [id, a] of Object.entries(f.append || {})) {
    if (a.trail) {
      const t = a.trail_reset ? [] : (TR[id] || []);
      t.push(...a.trail);
      if (t.length > S.trail_points) t.splice(0, t.length - S.trail_points);
      TR[id] = t;
    }
    if (a.energy) EN[id] = (a.energy_reset ? [] : (EN[id] || [])).concat(a.energy);
  }
  for (const id of Object.keys(TR)) if (!S.uavs[id]) { delete TR[id]; delete EN[id]; }
}
function connect() {
  const es = new EventSource("/api/stream" + (TOKEN ? "?token=" + encodeURIComponent(TOKEN) : ""));
  es.onmessage = (m) => {
    let f;
    try { f = JSON.parse(m.data); } catch (e) { return; }
    renderStats.bytes += m.data.length;
    applyFrame(f);
    setConn(true);
    const t0 = performance.now();
    render();
    const dt = performance.now() - t0;
    renderStats.frames++; renderStats.total_ms += dt; renderStats.max_ms = Math.max(renderStats.max_ms, dt);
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
  const headers = { "Content-Type": "application/json" };
  if (TOKEN) headers.Authorization = "Bearer " + TOKEN;
  const r = await fetch(path, { method: "POST", headers, body: JSON.stringify(body) });
  let data = {};
  try { data = await r.json(); } catch (e) { data = { error: "HTTP " + r.status }; }
  if (r.status === 401 || r.status === 403) data.error = `not allowed: ${data.error || r.status}`;
  return { status: r.status, data };
}
function toast(text, kind = "") {
  const t = el("div", { class: "toast " + kind, text });
  $("#toasts").append(t);
  setTimeout(() => t.remove(), 6000);
}
// Cancel has the focus: Enter never confirms by accident; Escape and a click outside cancel.
function confirmDialog(title, text, extra) {
  return new Promise((resolve) => {
    const modal = $("#modal"), ok = $("#modal-ok"), cancel = $("#modal-cancel");
    $("#modal-title").textContent = title;
    $("#modal-text").textContent = text;
    const x = $("#modal-extra"); x.innerHTML = ""; if (extra) x.append(extra);
    const done = (v) => {
      modal.classList.add("hidden"); ok.onclick = cancel.onclick = modal.onclick = null;
      document.removeEventListener("keydown", keys, true); resolve(v);
    };
    const keys = (ev) => {
      if (ev.key === "Escape") { ev.preventDefault(); done(false); }
      else if (ev.key === "Tab") {  // keep the focus in the dialog
        const f = [...modal.querySelectorAll("input, select, button")];
        const i = f.indexOf(document.activeElement);
        ev.preventDefault(); f[(i + (ev.shiftKey ? f.length - 1 : 1)) % f.length].focus();
      }
    };
    ok.onclick = () => done(true); cancel.onclick = () => done(false);
    modal.onclick = (ev) => { if (ev.target === modal) done(false); };
    document.addEventListener("keydown", keys, true);
    modal.classList.remove("hidden");
    cancel.focus();
  });
}
const ACK_GOOD = new Set(["done", "accepted"]), ACK_BAD = new Set(["rejected", "failed", "no ack", "refused"]);
const ackClass = (s) => ACK_GOOD.has(s) ? "good" : ACK_BAD.has(s) ? "bad" : s === "held" ? "warn" : "other";
function toastAcks(kind, acks) {
  for (const a of acks) toast(`${a.uav}: ${kind} ${a.state}${a.reason ? " — " + a.reason : ""}`, ackClass(a.state));
}

// ------------------------------------------------------------------ commands
async function command(uav, kind) {
  const who = uav === "all" ? "every UAV" : uav;
  const ok = await confirmDialog(`${kind.toUpperCase()} ${who}?`,
    `This sends a high-priority ${kind} command to ${who}. The UAV${uav === "all" ? "s" : ""} will move.`);
  if (!ok) return;
  const { status, data } = await post("/api/command", { uav, kind, confirm: true });
  if (status !== 200) { toast(`${kind} ${who}: ${data.error}`, "bad"); return; }
  toastAcks(kind, data.acks);
}
document.addEventListener("click", (ev) => {
  const b = ev.target.closest("button[data-cmd]");
  if (b && !b.disabled) command(b.dataset.uav, b.dataset.cmd);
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
function activeTasks() {
  return Object.values(S.steps || {}).filter((t) => t.state === "running" || t.state === "paused")
    .sort((a, b) => natural(a.task, b.task));
}
document.querySelectorAll("button[data-task]").forEach((b) => b.addEventListener("click", async () => {
  const task = $("#task-select").value;
  if (!task) { toast("no task is running", "bad"); return; }
  const kind = b.dataset.task;
  if (!(await confirmDialog(`${kind} task ${task}?`, `Sends ${kind} to every member of ${task}.`))) return;
  const { status, data } = await post("/api/task/control", { task, kind, confirm: true });
  if (status !== 200) { toast(data.error, "bad"); return; }
  toastAcks(kind, data.acks);
}));

// ------------------------------------------------------------------ rendering: panels
function render() {
  if (!S || !S.uavs) return;
  const list = uavs();
  renderSummary(list); renderFleet(list); renderTask(); renderEvents(); renderAcks(); renderApps();
  drawEnergy(list);
  if (S.plan && S.plan_id !== view.planId) { view.planId = S.plan_id; fit(); view.fitted = true; }
  else if (!view.fitted && list.some((u) => u.east != null)) { fit(); view.fitted = true; }
  else if (view.follow) keepInView(list);
  drawMap(list);
}

function renderSummary(list) {
  const n = list.length, lost = list.filter((u) => u.lost).length;
  const stopped = list.filter((u) => u.condition === "stopped").length;
  const air = list.filter((u) => u.in_air && !u.lost && u.condition !== "stopped").length;
  const groups = Object.values(S.events || {});
  const warn = groups.filter((e) => e.severity !== "info").length;
  const s = $("#summary"), skey = [n, air, lost, stopped, S.comm_range_m, warn].join(",");
  if (s.dataset.key !== skey) {
    s.dataset.key = skey; s.innerHTML = "";
    s.append(el("span", {}, el("b", { text: String(n) }), " UAVs · ", el("b", { text: String(air) }), " in air · "));
    s.append(el("span", { class: lost ? "bad" : "", text: `${lost} lost` }));
    if (stopped) s.append(el("span", { text: ` · ${stopped} stopped` }));
    s.append(el("span", { text: ` · range ${fmt(S.comm_range_m, 0)} m · ${warn} warning group${warn === 1 ? "" : "s"}` }));
  }
  const crit = groups.filter((e) => e.severity === "critical" || e.severity === "emergency").sort((a, b) => a.t - b.t);
  const last = crit[crit.length - 1], a = $("#alert");
  if (last && S.wall_time - last.t < 120 && `${last.id}:${last.count}` !== dismissed) {
    setText(a, `${last.severity.toUpperCase()} ${last.uav}: ${last.kind} ${last.text}${last.count > 1 ? ` (×${last.count})` : ""}`);
    a.dataset.key = `${last.id}:${last.count}`; a.classList.remove("hidden");
  } else a.classList.add("hidden");
  const g = S.graph, b = $("#graph-badge");
  let text, cls;
  if (!g || g.components === 0) { text = "graph: no UAVs"; cls = "badge"; }
  else if (g.uavs === 1) { text = "graph: 1 UAV, no links"; cls = "badge"; }
  else if (!g.connected) { text = `graph BROKEN: ${g.components} parts`; cls = "badge bad"; }
  else if (g.breaks_in_s != null) { text = `graph breaks in ${fmt(g.breaks_in_s, 1)} s (${g.break_link.join("–")})`; cls = "badge warn"; }
  else { text = `graph connected · margin ${fmt(g.min_margin_m, 0)} m`; cls = "badge ok"; }
  setText(b, text); setClass(b, cls);
}

const rows = {};
const COLS = 10;
function health(u) {
  const bad = [];
  if (u.gps_ok === false) bad.push(["NO GPS", "crit", "no GPS fix / estimator not healthy: positions may be wrong"]);
  if (u.autopilot_ok === false) bad.push(["AP LINK", "crit", "the agent lost its link to the autopilot"]);
  if (u.link_ok === false) bad.push(["no GS", "low", "the agent hears no ground-station heartbeat"]);
  const gl = u.ground_link;  // the monitor's own pings: the ground link seen from here
  if (gl && gl.loss >= 0.5) bad.push([`GS loss ${fmt(gl.loss * 100, 0)}%`, gl.loss >= 1 ? "crit" : "low", `${fmt(gl.loss * 100, 0)} % of the last ${gl.samples} pings from the monitor got no answer`]);
  return bad.length ? bad : [["GPS ✓", "okc", "GPS fix, autopilot link, ground heartbeat and pings all fine"]];
}
function renderFleet(list) {
  const tb = $("#fleet tbody");
  setText($("#fleet-count"), `${list.length} UAVs`);
  const seen = new Set();
  list.forEach((u, i) => {
    seen.add(u.id);
    let r = rows[u.id];
    if (!r) {
      r = rows[u.id] = el("tr", { "data-id": u.id });
      for (let k = 0; k < COLS; k++) r.append(el("td"));
      r.cells[0].append(el("span", { class: "swatch" }), el("span"));
      r.cells[1].className = "mode";
      r.cells[1].append(el("span", { class: "m" }), el("span", { class: "tag disarmed", text: "disarmed" }),
        el("span", { class: "tag pausedtag hidden", text: "paused" }), el("span", { class: "tag heldtag hidden", text: "held" }),
        el("span", { class: "tag coop hidden", text: "⇄", title: "its agent takes its share of every avoidance" }),
        el("div", { class: "doing" }));
      const act = r.cells[COLS - 1]; act.className = "act";
      for (const k of ["hold", "rtl", "land"]) {
        act.append(el("button", { "data-cmd": k, "data-uav": u.id, class: k === "land" ? "danger" : "warn",
          title: `${k} ${u.id}`, text: k === "rtl" ? "RTL" : k }));
      }
      r.addEventListener("click", (ev) => { if (!ev.target.closest("button")) { selected = selected === u.id ? null : u.id; render(); } });
    }
    if (tb.children[i] !== r) tb.insertBefore(r, tb.children[i] || null);
    const c = r.cells;
    if (c[0].firstChild.dataset.c !== u.color) { c[0].firstChild.dataset.c = u.color; c[0].firstChild.style.background = u.color; }
    setText(c[0].lastChild, u.id);
    setTitle(c[0], u.lost ? `lost: ${u.lost_reason}` : u.condition === "stopped" ? `offline in order: ${u.stopped}` : `last status ${fmt(u.age_s, 0)} s ago`);
    setText(c[1].firstChild, u.mode || "—");
    c[1].children[1].classList.toggle("hidden", !!u.armed);
    c[1].children[2].classList.toggle("hidden", !u.paused);
    c[1].children[3].classList.toggle("hidden", !u.held);  // a safety service holds or steers it
    c[1].children[4].classList.toggle("hidden", !u.avoids);
    setText(c[1].lastChild, u.doing || "");
    c[1].lastChild.classList.toggle("held", !!u.held);
    setTitle(c[1], `autopilot mode ${u.mode || "?"}; doing: ${u.doing || "?"}`);
    const hs = health(u);
    const hkey = hs.map((h) => h[0]).join(" ");
    if (c[2].dataset.key !== hkey) {  // one span per problem: the cell wraps between them only
      c[2].dataset.key = hkey; c[2].innerHTML = "";
      const box = el("div", { class: "hbox" });
      hs.forEach((h, k) => box.append(...(k ? [" "] : []), el("span", { text: h[0] })));
      c[2].append(box);
    }
    setClass(c[2], "health " + (hs.some((h) => h[1] === "crit") ? "crit" : hs.some((h) => h[1] === "low") ? "low" : "okc"));
    setTitle(c[2], hs.map((h) => h[2]).join("; "));
    setText(c[3], fmt(u.rel_alt, 1));
    setText(c[4], fmt(u.speed, 1));
    setText(c[5], `${fmt(u.battery_v, 1)} V ${fmt(u.battery_pct, 0)} %`);
    setClass(c[5], u.battery_pct != null && u.battery_pct < 15 ? "crit" : u.battery_pct != null && u.battery_pct < 30 ? "low" : "");
    const en = u.energy || {}, left = en.left_at_landing_pct;
    setText(c[6], left == null ? "—" : fmt(left, 0) + " %");
    setClass(c[6], left != null && left < 10 ? "crit" : left != null && left < 20 ? "low" : "");
    setTitle(c[6], en.capacity_j ? `pack ${fmt(en.capacity_j / 1000, 0)} kJ (${en.capacity_measured ? "measured in flight" : "configured"}); predicted ${fmt((en.predicted_j || 0) / 1000, 1)} kJ, flown ${fmt(en.flown_j / 1000, 1)} kJ` : "needs a plan with predicted energy");
    setText(c[7], u.link_quality == null ? "—" : fmt(u.link_quality * 100, 0) + " %");
    const gl = u.ground_link;
    // the UAV's best link to another UAV; the ground link's losses are in the health column
    setClass(c[7], u.link_quality == null ? "" : u.link_quality <= 0 ? "crit" : u.link_quality < 1 - S.weak_link_fraction ? "low" : "");
    setTitle(c[7], "best link to another UAV (distance against the range)" + (gl ? `; ground: ${gl.rtt_ms == null ? "no answer" : fmt(gl.rtt_ms, 1) + " ms"}, ${fmt(gl.loss * 100, 0)} % lost of the last ${gl.samples} pings` : ""));
    setText(c[8], u.step == null ? "—" : String(u.step));
    const off = u.condition === "stopped";
    for (const b of c[COLS - 1].children) b.disabled = !TOKEN || !u.alive;
    setClass(r, (u.lost ? "lost " : "") + (off ? "stopped " : "") + (selected === u.id ? "sel" : ""));
  });
  for (const id of Object.keys(rows)) if (!seen.has(id)) { rows[id].remove(); delete rows[id]; }
}

function stepRow(t) {
  const out = [];
  const bar = el("div", { class: "step-bar" }, el("div"));
  const fin = t.state === "finished" || t.state === "ended";
  // without the task's size (no assignment seen) the bar stays empty rather than guess
  bar.firstChild.style.width = fin ? "100%" : t.steps_total ? `${Math.min(100, 100 * t.steps_done / t.steps_total)}%` : "0%";
  bar.classList.toggle("done", t.state === "finished");
  bar.classList.toggle("ended", t.state === "ended");
  const label = t.state === "finished" ? "✔ finished" : t.state === "ended" ? "ended (not completed)"
    : `step ${t.current_step}${t.steps_total ? " / " + t.steps_total : ""}${t.state === "paused" ? " · paused" : ""}`;
  out.push(el("div", { class: "step-row", "data-task": t.task, "data-state": t.state }, el("b", { text: t.task }),
    el("span", { class: "step-state", text: label }), bar));
  if (!fin && t.waiting_for.length) {
    out.push(el("div", { class: "waiting", text: `waiting for ${t.waiting_for.join(", ")} (arrived: ${t.arrived.join(", ") || "none"})` }));
  }
  return out;
}

function renderTask() {
  const te = S.task_errors || {}, box = $("#task-errors");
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
  const st = $("#steps"), tasks = Object.values(S.steps || {}).sort((a, b) => natural(a.task, b.task));
  const tkey = JSON.stringify(tasks);
  if (st.dataset.key !== tkey) {
    st.dataset.key = tkey; st.innerHTML = "";
    for (const t of tasks) st.append(...stepRow(t));
  }
  // the controls act on a running (or paused) task only: a finished one cannot be paused
  const active = activeTasks(), sel = $("#task-select");
  const ids = active.map((t) => t.task).join(",");
  if (sel.dataset.ids !== ids) {
    const keep = sel.value; sel.dataset.ids = ids; sel.innerHTML = "";
    for (const t of active) sel.append(el("option", { value: t.task, text: t.task }));
    if (active.some((t) => t.task === keep)) sel.value = keep;
  }
  sel.classList.toggle("hidden", active.length < 2);
  const cur = active.find((t) => t.task === sel.value);
  for (const b of document.querySelectorAll("button[data-task]")) {
    const k = b.dataset.task;
    b.disabled = !TOKEN || !cur || (k === "pause" && cur.state === "paused") || (k === "resume" && cur.state !== "paused");
  }
  $("#task-none").classList.toggle("hidden", !!cur);
}

function who(g) {
  const u = g.uavs || [g.uav];
  return u.length <= 3 ? u.join(", ") : `${u.slice(0, 2).join(", ")} +${u.length - 2} more`;
}
function eventItem(e) {
  const t = new Date(e.t * 1000).toLocaleTimeString([], { hour12: false });
  return el("li", { class: "sev-" + e.severity, "data-id": String(e.id) }, el("span", { class: "t", text: t }),
    `${e.severity.toUpperCase()} ${who(e)} ${e.kind}: ${e.text}`, e.count > 1 ? el("span", { class: "count", text: `×${e.count}` }) : "");
}
function renderEvents() {
  const groups = S.events || {};
  // warnings and worse of the last minutes stay pinned above the log until dismissed
  const al = $("#alerts"), pins = (S.alerts || []).map((id) => groups[id]).filter((g) => g && !dismissedGroups.has(`${g.id}:${g.count}`));
  const akey = pins.map((g) => `${g.id}:${g.count}`).join(",");
  if (al.dataset.key !== akey) {
    al.dataset.key = akey; al.innerHTML = "";
    for (const g of pins.slice(0, 6)) {
      const li = eventItem(g);
      li.append(el("button", { class: "ghost x", title: "dismiss", text: "×", onclick: () => { dismissedGroups.add(`${g.id}:${g.count}`); al.dataset.key = ""; renderEvents(); } }));
      al.append(li);
    }
    if (pins.length > 6) al.append(el("li", { class: "muted", text: `+${pins.length - 6} more warnings below` }));
  }
  const only = $("#only-warn").checked, ul = $("#events");
  const evs = Object.values(groups).filter((e) => !only || e.severity !== "info").sort((a, b) => b.t - a.t || b.id - a.id).slice(0, 120);
  const key = evs.map((e) => `${e.id}:${e.count}`).join(",");
  if (ul.dataset.key === key) return;
  ul.dataset.key = key; ul.innerHTML = "";
  for (const e of evs) ul.append(eventItem(e));
}
function renderAcks() {
  const ul = $("#acks"), acks = Object.values(S.acks || {}).sort((a, b) => b.t - a.t);
  const key = acks.map((a) => a.cmd_id + a.state).join(",");
  if (ul.dataset.key === key) return;
  ul.dataset.key = key; ul.innerHTML = "";
  for (const a of acks) {
    const t = new Date(a.t * 1000).toLocaleTimeString([], { hour12: false });
    // whatever the agent calls the state (done, held, refused...), it is shown as it said it
    ul.append(el("li", { class: "ack-" + ackClass(a.state), "data-state": a.state }, el("span", { class: "t", text: t }),
      `${a.uav} ${a.cmd_id}: ${a.state}${a.reason ? " — " + a.reason : ""}`));
  }
}

// ------------------------------------------------------------------ application panels (GUI APIs)
function renderApps() {
  const box = $("#apps");
  for (const c of [...box.children]) {
    const app = c.id.slice(4);
    if (!S.gui[app]) { c.remove(); dirtyApps.delete(app); }
  }
  for (const app of [...dirtyApps]) {
    const spec = S.gui[app];
    if (!spec) { dirtyApps.delete(app); continue; }
    let card = document.getElementById("app-" + app);
    const focus = document.activeElement;
    // never redraw an input from under the operator's fingers: wait until it loses focus
    if (card && focus && card.contains(focus) && ["INPUT", "SELECT"].includes(focus.tagName)) continue;
    dirtyApps.delete(app);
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
    if (w.type === "number") { for (const k of ["min", "max", "step"]) if (w[k] != null) inp.setAttribute(k, w[k]); }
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
      pts: s.x.map((x, i) => [x, s.y[i]]) })), { xlabel: w.xlabel, ylabel: w.ylabel }));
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
  const body = { widget: w.id, values: currentValues(app, spec) };
  if (value !== null) body.value = value;
  const { status, data } = await post(`/api/gui/${app}/event`, body);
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
// a tick's label with as many decimals as its step needs: 0, 0.005, 0.01 (never "0, 0, 0.01")
const tickLabel = (v, step) => {
  const d = Math.max(0, Math.min(6, -Math.floor(Math.log10(step) + 1e-9)));
  return (Math.abs(v) < step / 1e6 ? 0 : v).toFixed(d);
};
function linePlot(c, series, opt = {}) {
  const { g, w, h } = setupCanvas(c);
  g.clearRect(0, 0, w, h);
  const L = 48, R = 8, T = 8, B = 22;
  let x0 = Infinity, x1 = -Infinity, y0 = 0, y1 = -Infinity;
  for (const s of series) for (const [x, y] of s.pts) { x0 = Math.min(x0, x); x1 = Math.max(x1, x); y0 = Math.min(y0, y); y1 = Math.max(y1, y); }
  if (!Number.isFinite(x0)) { g.fillStyle = css("--muted"); g.font = "11px sans-serif"; g.fillText("no data yet", L, h / 2); return; }
  if (x1 - x0 < 1e-9) x1 = x0 + 1; if (y1 - y0 < 1e-12) y1 = y0 + 1;
  const X = (x) => L + (x - x0) / (x1 - x0) * (w - L - R), Y = (y) => h - B - (y - y0) / (y1 - y0) * (h - T - B);
  g.strokeStyle = css("--grid-major"); g.fillStyle = css("--muted"); g.font = "10px sans-serif"; g.lineWidth = 1;
  const ys_ = niceStep(y1 - y0, 4);
  const yTicks = [];
  for (let y = Math.ceil(y0 / ys_) * ys_; y <= y1 + ys_ * 1e-6; y += ys_) {
    const lbl = tickLabel(y, ys_); yTicks.push(lbl);
    g.beginPath(); g.moveTo(L, Y(y)); g.lineTo(w - R, Y(y)); g.stroke(); g.fillText(lbl, L - 4 - g.measureText(lbl).width, Y(y) + 3);
  }
  const xs_ = niceStep(x1 - x0, Math.max(2, Math.floor((w - L - R) / 70)));
  for (let x = Math.ceil(x0 / xs_) * xs_; x <= x1 + xs_ * 1e-6; x += xs_) {
    const lbl = opt.xfmt ? opt.xfmt(x, xs_) : tickLabel(x, xs_);
    g.fillText(lbl, X(x) - g.measureText(lbl).width / 2, h - 8);
  }
  c.dataset.yticks = yTicks.join("|");
  if (opt.xlabel) g.fillText(opt.xlabel, w - R - g.measureText(opt.xlabel).width, h - B - 4);
  if (opt.ylabel) g.fillText(opt.ylabel, L + 4, T + 8);
  for (const s of series) {
    if (s.pts.length < 1) continue;
    g.strokeStyle = s.color; g.lineWidth = s.width || 1.8; g.setLineDash(s.dash ? [5, 4] : []);
    // at most about one vertex per pixel column: a whole flight's curve costs what the plot is wide
    g.beginPath();
    let lastX = -Infinity;
    const n = s.pts.length;
    for (let i = 0; i < n; i++) {
      const px = X(s.pts[i][0]);
      if (i && i < n - 1 && px - lastX < 1) continue;
      const py = Y(s.pts[i][1]);
      if (i) g.lineTo(px, py); else g.moveTo(px, py);
      lastX = px;
    }
    g.stroke();
  }
  g.setLineDash([]);
  if (!opt.legend) {  // a plot of an application: names inline, wrapped, never past the edge
    let lx = L + 8, ly = T + 20;
    for (const s of series) {
      if (!s.name) continue;
      const wd = g.measureText(s.name).width;
      if (lx + wd > w - R) { lx = L + 8; ly += 12; }
      g.fillStyle = s.color; g.fillText(s.name, lx, ly); lx += wd + 10;
    }
  }
}
// Flown energy over the whole flight (decimated on the monitor, never cut) against the plan's
// prediction for the part of the route flown so far (the monitor matches each position to the
// route: flight progress, not the clock). Both curves end now, so the gap is the model's error
// on the legs actually flown; a UAV that waits makes no progress and is predicted no energy.
function drawEnergy(list) {
  const raw = [];
  let peak = 0;
  for (const u of list) {
    const en = u.energy || {};
    const pts = (EN[u.id] || []).slice();
    if (en.t != null && (!pts.length || en.t > pts[pts.length - 1][0])) pts.push([en.t, en.flown_j, en.predicted_so_far_j]);
    for (const p of pts) peak = Math.max(peak, p[1]);
    const one = { u, pts, pred: null };
    if (en.predicted_j != null) {
      const p = pts.filter((q) => q.length > 2 && q[2] != null).map((q) => [q[0], q[2]]);
      if (p.length) { one.pred = p; for (const q of p) peak = Math.max(peak, q[1]); }
    }
    raw.push(one);
  }
  const kj = peak >= 1000, unit = kj ? "kJ" : "J", k = kj ? 1 / 1000 : 1;
  const series = [];
  let span = 0;
  for (const { u, pts, pred } of raw) {
    const wide = selected === u.id ? 3 : 1.6;
    series.push({ name: u.id, color: u.color, width: wide, pts: pts.map(([t, e]) => [t, e * k]) });
    if (pred) series.push({ color: u.color, dash: true, width: wide, pts: pred.map(([t, e]) => [t, e * k]) });
    if (pts.length) span = Math.max(span, pts[pts.length - 1][0]);
  }
  const xfmt = span >= 1200 ? (x) => `${(x / 60).toFixed(0)} min` : (x, st) => `${tickLabel(x, st)} s`;
  linePlot($("#energy"), series, { legend: true, ylabel: `${unit}: flown — / predicted - -`, xfmt });
  window.energyPlot = { unit, series: series.map((s) => ({ name: s.name || "", dash: !!s.dash, first: s.pts[0], last: s.pts[s.pts.length - 1], n: s.pts.length })) };
  $("#energy-unit").textContent = unit;
  const lg = $("#energy-legend"), key = raw.map((r) => r.u.id + r.u.color).join(",");
  if (lg.dataset.key !== key) {
    lg.dataset.key = key; lg.innerHTML = "";
    for (const { u } of raw) lg.append(el("span", { class: "lg" }, el("i", { style: `background:${u.color}` }), u.id));
  }
  raw.forEach(({ u }, i) => {  // figures in the tooltips: no re-layout of the legend per frame
    const en = u.energy || {};
    lg.children[i].title = `${u.id}: flown ${fmt(en.flown_j / 1000, 2)} kJ` + (en.predicted_j != null ? `, predicted ${fmt((en.predicted_so_far_j || 0) / 1000, 2)} kJ for the route flown so far, ${fmt(en.predicted_j / 1000, 2)} kJ for the whole plan` : "");
  });
}

// ------------------------------------------------------------------ map
const map = $("#map");
function toScreen(e, n, w, h) { return [w / 2 + (e - view.cx) * view.scale, h / 2 - (n - view.cy) * view.scale]; }
function toWorld(x, y, w, h) { return [view.cx + (x - w / 2) / view.scale, view.cy - (y - h / 2) / view.scale]; }
function extent() {
  const pts = [];
  for (const u of uavs()) if (u.east != null) { pts.push([u.east, u.north]); }
  if (S.plan) {
    for (const r of S.plan.routes) for (const p of r.points) pts.push(p);
    for (const t of S.plan.targets) pts.push(t);
    for (const p of S.plan.geofence) pts.push(p);
  }
  for (const spec of Object.values(S.gui || {})) for (const o of spec.overlays) for (const p of o.points) pts.push(p);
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
window.mapView = view;
function keepInView(list) {
  const r = map.getBoundingClientRect();
  for (const u of list) {
    if (u.east == null || u.lost || u.condition === "stopped") continue;
    const [x, y] = toScreen(u.east, u.north, r.width, r.height);
    if (x < 40 || y < 40 || x > r.width - 90 || y > r.height - 40) { fit(); return; }
  }
}
const tileCache = new Map();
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
  if (tileCache.size > 400) tileCache.clear();
  for (let tx = tx0; tx <= tx1; tx++) for (let tyy = ty0; tyy <= ty1; tyy++) {
    const url = S.tiles_url.replace("{z}", z).replace("{x}", tx).replace("{y}", tyy);
    let img = tileCache.get(url);
    if (!img) { img = new Image(); img.referrerPolicy = "no-referrer"; img.onload = () => drawMap(); img.src = url; tileCache.set(url, img); }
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
  g.globalAlpha = S.tiles_url ? 0.45 : 1;
  for (let pass = 0; pass < 2; pass++) {
    const s = pass ? step : step / 5;
    g.strokeStyle = css(pass ? "--grid-major" : "--grid");
    g.beginPath();
    for (let e = Math.ceil(e0 / s) * s; e <= e1; e += s) { const [x] = toScreen(e, 0, w, h); g.moveTo(x, 0); g.lineTo(x, h); }
    for (let n = Math.ceil(n0 / s) * s; n <= n1; n += s) { const [, y] = toScreen(0, n, w, h); g.moveTo(0, y); g.lineTo(w, y); }
    g.stroke();
  }
  g.globalAlpha = 1;
  // home
  const [hx, hy] = toScreen(0, 0, w, h);
  g.strokeStyle = css("--muted"); g.lineWidth = 1.5;
  g.beginPath(); g.arc(hx, hy, 7, 0, 2 * Math.PI); g.moveTo(hx - 11, hy); g.lineTo(hx + 11, hy); g.moveTo(hx, hy - 11); g.lineTo(hx, hy + 11); g.stroke();
  g.fillStyle = css("--muted"); g.font = "10px sans-serif"; g.fillText("H", hx - 16, hy - 8);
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
function poly(g, pts, w, h, close, minPx = 0) {
  // minPx: skip vertices closer than that to the last one drawn (a 600-point trail at low zoom)
  g.beginPath();
  let lx = 0, ly = 0;
  const n = pts.length;
  for (let i = 0; i < n; i++) {
    const [x, y] = toScreen(pts[i][0], pts[i][1], w, h);
    if (i && i < n - 1 && minPx && Math.abs(x - lx) + Math.abs(y - ly) < minPx) continue;
    if (i) g.lineTo(x, y); else g.moveTo(x, y);
    lx = x; ly = y;
  }
  if (close) g.closePath();
}
const overlaps = (a, b) => a.x < b.x + b.w && b.x < a.x + a.w && a.y < b.y + b.h && b.y < a.y + a.h;
// UAV labels: each takes the first free place around its marker; one that finds none is folded
// into the nearest label as "+N", so twenty UAVs at home do not pile their labels up.
function placeLabels(g, list, w, h) {
  const placed = [], hidden = new Map();
  const order = list.filter((u) => u.east != null).sort((a, b) => (b.id === selected) - (a.id === selected));
  for (const u of order) {
    const [x, y] = toScreen(u.east, u.north, w, h);
    g.font = "bold 11px sans-serif";
    const name = u.lost ? `${u.id} LOST` : u.condition === "stopped" ? `${u.id} off` : u.id;
    const detail = `${fmt(u.rel_alt, 0)} m · ${fmt(u.speed, 1)} m/s`;
    const bw = Math.max(g.measureText(name).width, (g.font = "10px sans-serif", g.measureText(detail).width)) + 4, bh = 26;
    const spots = [[x + 12, y - 15], [x - 12 - bw, y - 15], [x + 12, y - 30], [x - 12 - bw, y - 30], [x + 12, y], [x - 12 - bw, y], [x - bw / 2, y - 42], [x - bw / 2, y + 14]];
    const spot = spots.map(([bx, by]) => ({ x: bx, y: by, w: bw, h: bh }))
      .find((b) => b.x >= 0 && b.y >= 0 && b.x + b.w <= w && b.y + b.h <= h && !placed.some((p) => overlaps(p, b)));
    if (spot) placed.push({ ...spot, id: u.id, name, detail, lost: u.lost, cx: x, cy: y, more: 0 });
    else hidden.set(u.id, [x, y]);
  }
  for (const [, [x, y]] of hidden) {
    let best = null, bd = Infinity;
    for (const p of placed) { const d = Math.hypot(p.cx - x, p.cy - y); if (d < bd) { bd = d; best = p; } }
    if (best) best.more++;
  }
  for (const p of placed) {
    g.font = "bold 11px sans-serif"; g.fillStyle = p.lost ? css("--bad") : css("--text");
    g.fillText(p.name + (p.more ? ` +${p.more}` : ""), p.x + 2, p.y + 11);
    g.font = "10px sans-serif"; g.fillStyle = css("--muted"); g.fillText(p.detail, p.x + 2, p.y + 23);
  }
  window.mapLabels = placed.map(({ x, y, w, h, id, more }) => ({ x, y, w, h, id, more }));
}
function drawMap(list) {
  if (!S || !S.uavs) return;
  list = list || uavs();
  const { g, w, h } = setupCanvas(map);
  g.clearRect(0, 0, w, h);
  drawTiles(g, w, h);
  drawGrid(g, w, h);
  const plan = S.plan;
  if (plan && plan.geofence.length >= 3) {
    g.strokeStyle = css("--bad"); g.lineWidth = 2; g.setLineDash([10, 5]); poly(g, plan.geofence, w, h, true); g.stroke(); g.setLineDash([]);
  }
  // application overlays under the fleet
  for (const spec of Object.values(S.gui || {})) for (const o of spec.overlays) {
    g.strokeStyle = o.color; g.fillStyle = o.color; g.lineWidth = 2;
    if (o.type === "polygon") { poly(g, o.points, w, h, true); g.globalAlpha = 0.15; g.fill(); g.globalAlpha = 1; g.stroke(); }
    else if (o.type === "line") { poly(g, o.points, w, h, false); g.stroke(); }
    else for (const p of o.points) { const [x, y] = toScreen(p[0], p[1], w, h); g.beginPath(); g.rect(x - 3.5, y - 3.5, 7, 7); g.fill(); }
    if (o.label && o.points.length) { const [x, y] = toScreen(o.points[0][0], o.points[0][1], w, h); g.font = "11px sans-serif"; g.fillText(o.label, x + 6, y - 6); }
  }
  const color = {};
  for (const u of list) color[u.id] = u.color;
  if (plan) {
    for (const r of plan.routes) {
      g.strokeStyle = color[r.uav] || css("--accent"); g.lineWidth = 1.5; g.setLineDash([6, 5]); g.globalAlpha = 0.8;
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
  for (const u of list) if (u.east != null) pos[u.id] = [u.east, u.north];
  // links, coloured by quality; pairs far out of range are not drawn (they would hide the rest)
  for (const [pair, [q, cls]] of Object.entries(S.links || {})) {
    const [ia, ib] = pair.split("|"), a = pos[ia], b = pos[ib]; if (!a || !b) continue;
    if (cls === "broken" && Math.hypot(a[0] - b[0], a[1] - b[1]) > 1.25 * S.comm_range_m) continue;
    const [x0, y0] = toScreen(a[0], a[1], w, h), [x1, y1] = toScreen(b[0], b[1], w, h);
    g.strokeStyle = css(cls === "good" ? "--good" : cls === "weak" ? "--weak" : "--bad");
    g.lineWidth = cls === "broken" ? 1 : 1 + 2 * q; g.globalAlpha = cls === "broken" ? 0.35 : 0.8;
    if (cls === "broken") g.setLineDash([3, 4]);
    g.beginPath(); g.moveTo(x0, y0); g.lineTo(x1, y1); g.stroke(); g.setLineDash([]); g.globalAlpha = 1;
  }
  const gr = S.graph || {};
  if (gr.breaks_in_s != null && gr.break_link) {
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
  for (const u of list) {
    if (u.east == null) continue;
    const c = u.color, off = u.condition === "stopped";
    if (u.trail.length > 1) { g.strokeStyle = c; g.lineWidth = 1.5; g.globalAlpha = 0.55; poly(g, u.trail, w, h, false, 1.5); g.stroke(); g.globalAlpha = 1; }
    const [x, y] = toScreen(u.east, u.north, w, h);
    const a = (u.heading || 0) * Math.PI / 180;
    g.save(); g.translate(x, y); g.rotate(a); g.globalAlpha = off ? 0.45 : 1;
    g.beginPath(); g.moveTo(0, -11); g.lineTo(7, 8); g.lineTo(0, 4); g.lineTo(-7, 8); g.closePath();
    g.fillStyle = u.lost ? css("--bad") : c; g.fill();
    g.strokeStyle = selected === u.id ? css("--text") : "rgba(0,0,0,.6)"; g.lineWidth = selected === u.id ? 2.5 : 1; g.stroke();
    g.restore();
    if (u.lost) { g.strokeStyle = css("--bad"); g.lineWidth = 2; g.beginPath(); g.arc(x, y, 15, 0, 2 * Math.PI); g.stroke(); }
  }
  placeLabels(g, list, w, h);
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
$("#task-select").addEventListener("change", () => renderTask());
window.addEventListener("resize", () => { drawMap(); if (S) drawEnergy(uavs()); });

// theme and settings
$("#theme-btn").addEventListener("click", () => {
  document.body.classList.toggle("light");
  try { localStorage.setItem("couav-theme", document.body.classList.contains("light") ? "light" : "dark"); } catch (e) { /* private mode */ }
  drawMap(); if (S) drawEnergy(uavs());
});
try { if (localStorage.getItem("couav-theme") === "light") document.body.classList.add("light"); } catch (e) { /* private mode */ }
$("#settings-btn").addEventListener("click", async () => {
  const inp = el("input", { type: "text", style: "width:100%", placeholder: "https://tiles.example/{z}/{x}/{y}.png (empty: grid only)" });
  inp.value = (S && S.tiles_url) || "";
  const local = S && S.local_tiles ? " This monitor serves local tiles at /tiles/{z}/{x}/{y}.png." : "";
  if (!(await confirmDialog("Map tiles", "An XYZ tile source drawn under the grid; empty for the grid alone." + local, inp))) return;
  const { status, data } = await post("/api/settings", { tiles_url: inp.value.trim() || null });
  toast(status === 200 ? (data.tiles_url ? "tiles: " + data.tiles_url : "grid only") : data.error, status === 200 ? "good" : "bad");
});
$("#alert").addEventListener("click", (ev) => { dismissed = ev.target.dataset.key || ""; ev.target.classList.add("hidden"); });
updateFollow();
connect();
