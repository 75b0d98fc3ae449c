// The operator page: reads the ECU over one WebSocket, changes it through the same HTTP API
// scripts use (POST /api/config, /api/guidance, ... with the token as a Bearer header).
"use strict";

const CAMS = ["left_camera", "right_camera", "ground_camera"];
// history row columns (see ecu.ui.bridge.UiBridge.history)
const C = {seq: 0, t: 1, est: 2, left: 3, right: 4, u: 5, cmd: 6, opt: 7, gnss: 8, wheel: 9,
           lat: 10, neutral: 11, canopy: 12};
const KEEP_S = 600;                 // history kept in the page (s)
const TUNE = [                      // the tuning form: dotted config paths
  ["hitch.pid.kp", "Kp"], ["hitch.pid.ki", "Ki"], ["hitch.pid.kd", "Kd"],
  ["hitch.pid.ki_hold", "Ki hold (true integral), 1/s"],
  ["hitch.pid.output_limit", "output limit"], ["hitch.pid.integral_limit", "integral limit"],
  ["hitch.pid.n_integral", "N (integral samples)"], ["hitch.pid.m_derivative", "M (derivative samples)"],
  ["hitch.pwm.volts_per_unit", "PWM sensitivity, V/unit"], ["hitch.pwm.centre_voltage", "PWM centre (offset), V"],
  ["hitch.j1939_percent_per_unit", "J1939 sensitivity, %/unit"],
  ["hitch.canopen_percent_per_unit", "CANopen sensitivity, %/unit"],
  ["rows.left.mount_offset_cm", "left camera offset, cm"], ["rows.right.mount_offset_cm", "right camera offset, cm"],
  ["rows.min_plant_px", "min plant px"], ["rows.agree_px", "fusion agree px"],
  ["plants.hue_min_deg", "hue min, deg"], ["plants.hue_max_deg", "hue max, deg"],
  ["plants.sat_lo_pct", "saturation low, %"], ["plants.val_lo_pct", "value low, %"],
  ["rows.crop", "crop", ["generic", "soy", "corn"]], ["plants.method", "plant method", ["index", "thesis"]],
];

const ui = {state: null, history: [], views: {}, frames: 0, states: 0, lastChange: null};
window.ecuUi = ui;                  // for the browser test and curious operators
const $ = id => document.getElementById(id);

// ---------------------------------------------------------------- token
function token() { return localStorage.getItem("ecu-token") || ""; }
function setToken(t) {
  if (t) localStorage.setItem("ecu-token", t); else localStorage.removeItem("ecu-token");
  $("token-state").textContent = t ? "token set" : "no token: changes are refused";
}
const frag = new URLSearchParams(location.hash.slice(1));
if (frag.get("token")) { setToken(frag.get("token")); history.replaceState(null, "", location.pathname); }

async function post(path, body) {
  const r = await fetch(path, {method: "POST", body: JSON.stringify(body || {}),
    headers: {"Content-Type": "application/json", "Authorization": "Bearer " + token()}});
  let j = {};
  try { j = await r.json(); } catch (e) { j = {error: r.statusText}; }
  return {ok: r.ok, status: r.status, body: j};
}

function say(text, ok) {
  const m = $("tune-msg");
  m.textContent = text;
  m.className = "msg " + (ok ? "ok" : "err");
}

async function change(path, body, what) {
  const r = await post(path, body);
  if (r.ok) {
    ui.lastChange = r.body;
    say(`${what}: ` + (r.body.changed ? (r.body.changed.join("\n") || "nothing changed")
        : r.body.saved ? `saved to ${r.body.saved} (previous kept as ${r.body.previous})`
        : JSON.stringify(r.body)), true);
  } else {
    say(`${what} refused (${r.status}): ` + (r.body.problems ? r.body.problems.join("\n")
        : r.body.error), false);
  }
  return r;
}

// ---------------------------------------------------------------- tuning form
function buildForm() {
  const box = $("fields");
  for (const [path, label, options] of TUNE) {
    const l = document.createElement("label");
    l.textContent = label;
    let inp;
    if (options) {
      inp = document.createElement("select");
      for (const o of options) { const e = document.createElement("option"); e.textContent = o; inp.appendChild(e); }
    } else {
      inp = document.createElement("input");
      inp.type = "number"; inp.step = "any"; inp.inputMode = "decimal";
    }
    inp.dataset.path = path;
    inp.id = "f-" + path.replace(/\./g, "-");
    inp.addEventListener("input", () => inp.classList.add("changed"));
    l.appendChild(inp);
    box.appendChild(l);
  }
}

function fillForm(cfg, force) {
  fillSchedule(cfg["hitch.pid.schedule"], force);
  for (const inp of document.querySelectorAll("#fields [data-path]")) {
    if (!(inp.dataset.path in cfg)) { inp.parentElement.style.display = "none"; continue; }
    if (!inp.dataset.path) continue;
    if (force || !inp.classList.contains("changed")) {
      inp.value = cfg[inp.dataset.path];
      inp.classList.remove("changed");
    }
  }
}

// the gain schedule: a table of rows {speed_mps, kp, ki, kd}
const SCHED = ["speed_mps", "kp", "ki", "kd"];
let schedDirty = false;
function schedRow(r) {
  const tr = $("schedule").tBodies[0].insertRow();
  for (const k of SCHED) {
    const inp = document.createElement("input");
    inp.type = "number"; inp.step = "any"; inp.inputMode = "decimal"; inp.value = r[k]; inp.dataset.key = k;
    inp.addEventListener("input", () => { schedDirty = true; inp.classList.add("changed"); });
    tr.insertCell().appendChild(inp);
  }
  const del = document.createElement("button");
  del.type = "button"; del.textContent = "✕";
  del.addEventListener("click", () => { tr.remove(); schedDirty = true; });
  tr.insertCell().appendChild(del);
}
function fillSchedule(rows, force) {
  if (schedDirty && !force) return;
  $("schedule").tBodies[0].innerHTML = "";
  for (const r of rows || []) schedRow(r);
  schedDirty = false;
}
function schedule() {
  return [...$("schedule").tBodies[0].rows].map(tr => Object.fromEntries(
    [...tr.querySelectorAll("input")].map(i => [i.dataset.key, Number(i.value)])));
}

function formPatch() {
  const patch = {};
  if (schedDirty) patch.hitch = {pid: {schedule: schedule()}};
  for (const inp of document.querySelectorAll("#fields .changed")) {
    const parts = inp.dataset.path.split(".");
    let node = patch;
    for (const p of parts.slice(0, -1)) node = node[p] = node[p] || {};
    node[parts[parts.length - 1]] = inp.tagName === "SELECT" ? inp.value : Number(inp.value);
  }
  return patch;
}

// ---------------------------------------------------------------- rendering
const fmt = (v, nd = 1) => v === null || v === undefined || !isFinite(v) ? "–" : v.toFixed(nd);

function row(table, cells, cls) {
  const tr = table.insertRow();
  cells.forEach((c, i) => { const td = tr.insertCell(); td.textContent = c; if (i === 1 && cls) td.className = cls; });
}

function render(s) {
  const mode = $("mode"), why = $("why");
  if (!s.guidance.engaged) { mode.textContent = "HOLD"; mode.className = "mode hold"; }
  else if (s.hitch.neutral) { mode.textContent = "NEUTRAL"; mode.className = "mode neutral"; }
  else { mode.textContent = "GUIDING"; mode.className = "mode engaged"; }
  why.textContent = s.hitch.neutral ? `hitch in neutral: ${s.hitch.neutral_reason || "—"}` : "";
  $("fused").textContent = fmt(s.row.offset_cm);
  $("fusion").textContent = `${s.row.fusion} ${fmt(s.row.confidence, 2)}`;
  $("command").textContent = fmt(s.hitch.command, 2);
  $("command-unit").textContent = `hitch command, ${s.hitch.unit}`;
  $("optical").textContent = s.speed.optical_mps === null ? "n/a" : fmt(s.speed.optical_mps * 3.6);
  $("latency").textContent = `${fmt(s.latency.p50_ms)} / ${fmt(s.latency.p99_ms)}`;
  for (const side of ["left", "right"]) {
    const e = s.row[side];
    $("cap-" + side).textContent = e ? (e.valid ? `${fmt(e.offset_cm)} cm, conf ${fmt(e.confidence, 2)}`
      : `no row: ${e.reason || "no line"}`) : "(no frame)";
  }
  $("cap-ground").textContent = s.speed.optical_mps === null ? "speed not available" :
    `${fmt(s.speed.optical_mps, 2)} m/s, heading ${fmt(s.speed.heading_deg, 0)}°, ${s.speed.inliers} vectors`;
  const ht = $("health"); ht.innerHTML = "";
  for (const [k, h] of Object.entries(s.health)) row(ht, [k, h.state, h.reason], h.state);
  const bt = $("bus"); bt.innerHTML = "";
  if (!s.bus.fitted) row(bt, ["bus", "not fitted"]);
  else {
    row(bt, ["address", s.bus.address === null ? "none" : `${s.bus.address} (${s.bus.claim_state})`]);
    row(bt, ["claim lost", s.bus.claim_lost ? "YES" : "no"], s.bus.claim_lost ? "failed" : "ok");
    row(bt, ["tractor seen", s.bus.tractor_seen ? "yes" : "no"], s.bus.tractor_seen ? "ok" : "degraded");
    row(bt, ["ground speed out", `${s.bus.gbsd_sent} sent, ${fmt(s.bus.gbsd_rate_hz)} /s`]);
    row(bt, ["frames rx / tx", `${s.bus.rx} / ${s.bus.tx} (errors ${s.bus.rx_errors} / ${s.bus.tx_errors})`]);
    row(bt, ["NAME", Object.entries(s.bus.name).map(([k, v]) => `${k} ${v}`).join(", ")]);
  }
  const tt = $("hitch"); tt.innerHTML = "";
  row(tt, ["output", `${s.hitch.output}${s.hitch.fitted ? "" : " (not fitted)"}`]);
  row(tt, ["watchdog", `${s.hitch.watchdog_s} s` + (s.hitch.counters ? `, trips ${s.hitch.counters.watchdog_trips}` : "")]);
  if (s.hitch.counters) row(tt, ["commands / neutrals", `${s.hitch.counters.commands} / ${s.hitch.counters.neutrals}`]);
  if (s.hitch.firmware) {
    const f = s.hitch.firmware;
    row(tt, ["firmware", `${f.version || "?"} (link ${f.link}), up ${fmt((f.uptime_ms || 0) / 1000, 0)} s`], f.link === "up" ? "ok" : "degraded");
    row(tt, ["board counters", `duty ${f.duty}, timeouts ${f.timeouts}, bad lines ${f.bad_lines}`]);
    row(tt, ["link counters", Object.entries(f.counters).map(([k, v]) => `${k} ${v}`).join(", ")]);
  }
  row(tt, ["PID", `u ${fmt(s.pid.u, 2)} (P ${fmt(s.pid.p, 2)} I ${fmt(s.pid.i, 2)} D ${fmt(s.pid.d, 2)})` +
    `${s.pid.frozen ? " frozen" : ""}, Kp ${fmt(s.pid.kp, 3)}`]);
  const ev = $("events"); ev.innerHTML = "";
  for (const e of s.events.slice().reverse()) {
    const li = document.createElement("li");
    li.textContent = `${e.t_s.toFixed(1)} s ${e.component} ${e.state} ${e.reason}`;
    ev.appendChild(li);
  }
  fillForm(s.config, false);
}

const plots = {
  offset: new Plot($("plot-offset"), [{label: "fused", color: "#4fc3f7", col: C.est},
    {label: "left", color: "#aed581", col: C.left}, {label: "right", color: "#ffb74d", col: C.right}], C.t),
  control: new Plot($("plot-control"), [{label: "u", color: "#ce93d8", col: C.u},
    {label: "command", color: "#fff176", col: C.cmd}], C.t),
  speed: new Plot($("plot-speed"), [{label: "optical", color: "#4dd0e1", col: C.opt},
    {label: "GNSS", color: "#f48fb1", col: C.gnss}, {label: "wheel", color: "#bcaaa4", col: C.wheel}], C.t),
  latency: new Plot($("plot-latency"), [{label: "capture → command", color: "#ef9a9a", col: C.lat}], C.t),
  canopy: new Plot($("plot-canopy"), [{label: "estimated", color: "#a5d6a7", col: C.canopy}], C.t),
};
ui.plots = plots;

function drawPlots() {
  const h = ui.history;
  if (!h.length) return;
  const back = Number($("scroll").value);
  const tEnd = h[h.length - 1][C.t] - back;
  $("scroll-s").textContent = back ? `${back} s ago` : "live";
  const canopy = h.some(r => r[C.canopy] !== null);     // only once the ECU estimates it
  $("plot-canopy").style.display = canopy ? "" : "none";
  for (const [k, p] of Object.entries(plots)) if (k !== "canopy" || canopy) p.draw(h, tEnd, 60);
}

function showView(index, data) {
  const cam = CAMS[index];
  if (!cam) return;
  const url = URL.createObjectURL(new Blob([data], {type: "image/jpeg"}));
  const img = $("cam-" + cam);
  img.onload = () => { URL.revokeObjectURL(url); ui.views[cam] = (ui.views[cam] || 0) + 1; ui.frames++; };
  img.src = url;
}

// ---------------------------------------------------------------- the stream
function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  ws.binaryType = "arraybuffer";
  ws.onopen = () => ws.send(JSON.stringify({width: Math.min(640, Math.round(innerWidth * (devicePixelRatio || 1) / (innerWidth > 900 ? 3 : 2)))}));
  ws.onmessage = ev => {
    if (typeof ev.data !== "string") {
      const b = new Uint8Array(ev.data);
      showView(b[0], b.subarray(1));
      return;
    }
    const m = JSON.parse(ev.data);
    if (m.type !== "state") return;
    ui.state = m.state; ui.states++;
    if (m.history.length) {
      const last = ui.history.length ? ui.history[ui.history.length - 1][C.seq] : 0;
      for (const r of m.history) if (r[C.seq] > last) ui.history.push(r);
      const t0 = ui.history[ui.history.length - 1][C.t] - KEEP_S;
      while (ui.history.length && ui.history[0][C.t] < t0) ui.history.shift();
    }
    render(m.state);
    drawPlots();
  };
  ws.onclose = () => { $("mode").textContent = "disconnected"; $("mode").className = "mode unknown"; setTimeout(connect, 1000); };
}

// ---------------------------------------------------------------- controls
buildForm();
setToken(token());
$("token-form").addEventListener("submit", ev => { ev.preventDefault(); setToken($("token").value.trim()); $("token").value = ""; });
$("tune-form").addEventListener("submit", ev => {
  ev.preventDefault();
  const patch = formPatch();
  if (!Object.keys(patch).length) { say("nothing changed in the form", false); return; }
  change("/api/config", patch, "apply").then(r => {
    if (!r.ok) return;
    for (const i of document.querySelectorAll("#tune-form .changed")) i.classList.remove("changed");
    schedDirty = false;
  });
});
$("undo").addEventListener("click", () => change("/api/config/undo", {}, "undo").then(r => { if (r.ok && ui.state) fillForm(ui.state.loaded, true); }));
$("save").addEventListener("click", () => change("/api/config/save", {}, "save"));
$("hold").addEventListener("click", () => change("/api/guidance", {action: "hold"}, "neutral"));
$("engage").addEventListener("click", () => change("/api/guidance", {action: "engage"}, "engage"));
$("sched-add").addEventListener("click", () => {
  const rows = schedule(), last = rows[rows.length - 1];
  schedRow(last ? {...last, speed_mps: last.speed_mps + 1} : {speed_mps: 0, kp: 1, ki: 4, kd: 0.5});
  schedDirty = true;
});
$("scroll").addEventListener("input", drawPlots);
addEventListener("resize", drawPlots);
connect();
