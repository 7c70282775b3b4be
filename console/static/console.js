// coldpick operator console. No framework: fetch, a canvas, and the DOM.
// Video delay = time the frame is drawn - time it was captured, both on the page's clock. The server
// stamps each JPEG with its capture time on the server's monotonic clock; /api/time samples give the
// offset between the two clocks (the sample with the smallest round trip wins, error <= RTT/2).
"use strict";

const $ = (id) => document.getElementById(id);
const state = {
  csrf: null, user: null, seq: -1, shownSeq: null, frameSize: null, mode: null,
  eventsAfter: 0, version: -1, clockOffsetMs: null, clockRttMs: null, running: false,
};
const stats = {
  frames: 0, delays: [], serverAges: [], drawTimes: [], delayP50: null, delayP95: null, serverAgeP50: null,
  fps: 0, errors: 0,
};
window.coldpickStats = stats;

// ---- HTTP ---------------------------------------------------------------------------------
async function api(path, body) {
  const opts = { credentials: "same-origin", headers: {} };
  if (body !== undefined) {
    opts.method = "POST";
    opts.headers["Content-Type"] = "application/json";
    if (state.csrf) opts.headers["X-CSRF-Token"] = state.csrf;
    opts.body = JSON.stringify(body);
  }
  const res = await fetch(path, opts);
  if (res.status === 401 && path !== "/api/login") { showLogin("session ended; log in again"); }
  return res;
}

// ---- login --------------------------------------------------------------------------------
function showLogin(message) {
  state.running = false;
  $("app").hidden = true;
  $("login").hidden = false;
  $("login-error").textContent = message || "";
}

async function boot() {
  const res = await api("/api/session");
  const s = await res.json();
  if (s.authenticated) { start(s.user, s.csrf); } else { showLogin(""); }
}

$("login-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const res = await api("/api/login", { user: $("login-user").value, password: $("login-password").value });
  const body = await res.json();
  $("login-password").value = "";
  if (res.ok) { start(body.user, body.csrf); } else { $("login-error").textContent = body.error; }
});

$("logout").addEventListener("click", async () => {
  await api("/api/logout", {});
  state.csrf = null;
  showLogin("logged out");
});

function start(user, csrf) {
  state.user = user; state.csrf = csrf; state.running = true;
  $("login").hidden = true; $("app").hidden = false;
  $("who").textContent = user;
  syncClock().then(() => { frameLoop(); });
  stateLoop();
  setInterval(syncClock, 10000);
  setInterval(reportStats, 5000);
}

// ---- clock sync and video -----------------------------------------------------------------
async function syncClock() {
  let best = null;
  for (let i = 0; i < 5; i++) {
    const t0 = performance.now();
    const res = await api("/api/time");
    if (!res.ok) return;
    const t1 = performance.now();
    const { t_server } = await res.json();
    const rtt = t1 - t0;
    if (best === null || rtt < best.rtt) best = { rtt, offset: t_server * 1000 - (t0 + t1) / 2 };
  }
  state.clockOffsetMs = best.offset;
  state.clockRttMs = best.rtt;
}

function percentile(values, p) {
  if (!values.length) return null;
  const v = [...values].sort((a, b) => a - b);
  return v[Math.min(v.length - 1, Math.floor(p / 100 * v.length))];
}

async function frameLoop() {
  const canvas = $("video");
  const ctx = canvas.getContext("2d");
  while (state.running) {
    let res;
    try {
      res = await api(`/api/frame?after=${state.seq}`);
    } catch (err) {
      stats.errors++;
      await new Promise((r) => setTimeout(r, 1000));
      continue;
    }
    if (res.status === 204) continue;
    if (!res.ok) { stats.errors++; await new Promise((r) => setTimeout(r, 1000)); continue; }
    const seq = Number(res.headers.get("X-Frame-Seq"));
    const tCaptureMs = Number(res.headers.get("X-Capture-T")) * 1000;
    const serverAgeMs = (Number(res.headers.get("X-Server-T")) * 1000) - tCaptureMs;
    const [w, h] = (res.headers.get("X-Frame-Size") || "0x0").split("x").map(Number);
    const bitmap = await createImageBitmap(await res.blob());
    if (canvas.width !== bitmap.width || canvas.height !== bitmap.height) {
      canvas.width = bitmap.width; canvas.height = bitmap.height;
    }
    ctx.drawImage(bitmap, 0, 0);
    bitmap.close();
    state.seq = seq; state.shownSeq = seq; state.frameSize = [w, h];
    // The next animation frame is when the drawn picture reaches the screen.
    await new Promise((r) => requestAnimationFrame(r));
    const now = performance.now();
    if (state.clockOffsetMs !== null) {
      const delay = now - (tCaptureMs - state.clockOffsetMs);
      stats.delays.push(delay);
      if (stats.delays.length > 200) stats.delays.shift();
      stats.delayP50 = percentile(stats.delays, 50);
      stats.delayP95 = percentile(stats.delays, 95);
    }
    stats.serverAges.push(serverAgeMs);
    if (stats.serverAges.length > 200) stats.serverAges.shift();
    stats.serverAgeP50 = percentile(stats.serverAges, 50);
    stats.drawTimes.push(now);
    if (stats.drawTimes.length > 30) stats.drawTimes.shift();
    if (stats.drawTimes.length > 1) {
      stats.fps = (stats.drawTimes.length - 1) * 1000 / (now - stats.drawTimes[0]);
    }
    stats.frames++;
    stats.lastSeq = seq;
    $("video-overlay").textContent =
      `frame ${seq}  delay ${fmt(stats.delayP50, 0)} ms p50  ${fmt(stats.fps, 1)} fps shown`;
  }
}

async function reportStats() {
  if (!state.running) return;
  await api("/api/client-stats", {
    frames: stats.frames, video_delay_ms_p50: stats.delayP50, video_delay_ms_p95: stats.delayP95,
    server_age_ms_p50: stats.serverAgeP50,
    fps_shown: stats.fps, clock_rtt_ms: state.clockRttMs, errors: stats.errors,
  });
}

$("video").addEventListener("click", (ev) => {
  if (state.mode !== "manual" || state.shownSeq === null) return;
  const r = ev.target.getBoundingClientRect();
  send({ action: "goto", seq: state.shownSeq, u: (ev.clientX - r.left) / r.width, v: (ev.clientY - r.top) / r.height });
});

// ---- state --------------------------------------------------------------------------------
// A long-poll: the server answers when something changed after our version (or after a second), and the
// page asks again at most every STATE_GAP_MS.
const STATE_GAP_MS = 100;
async function stateLoop() {
  while (state.running) {
    try {
      const res = await api(`/api/state?after=${state.version}&events_after=${state.eventsAfter}`);
      if (res.ok) {
        const s = await res.json();
        state.version = s.version;
        render(s);
      }
    } catch (err) {
      stats.errors++;
      await new Promise((r) => setTimeout(r, 1000));
    }
    await new Promise((r) => setTimeout(r, STATE_GAP_MS));
  }
}

function fmt(v, digits) {
  return v === null || v === undefined || Number.isNaN(v) ? "–" : Number(v).toFixed(digits);
}

function badge(id, text, cls) {
  const el = $(id);
  el.textContent = text;
  el.className = "badge " + cls;
}

function kv(el, pairs) {
  el.replaceChildren();
  for (const [k, v, bad] of pairs) {
    const dt = document.createElement("dt"); dt.textContent = k;
    const dd = document.createElement("dd"); dd.textContent = v; if (bad) dd.className = "bad";
    el.append(dt, dd);
  }
}

function scalar(v) {
  if (v === null || v === undefined) return "–";
  if (typeof v === "number") return Number.isInteger(v) ? String(v) : v.toFixed(3);
  if (Array.isArray(v)) return v.length ? v.map(scalar).join(", ") : "none";
  if (typeof v === "object") return JSON.stringify(v);
  return String(v);
}

// The controller's status: the fields an operator looks for first, then whatever else the MCU reports.
const MCU_FIRST = ["state", "position_um", "moving", "homed", "suction_on", "vacuum_kpa", "vacuum_ok", "faults",
  "temperature_c"];
function mcuRows(mcu) {
  const rows = [];
  for (const k of MCU_FIRST.concat(Object.keys(mcu).filter((k) => !MCU_FIRST.includes(k)))) {
    if (!(k in mcu)) continue;
    const v = mcu[k];
    if (k === "position_um" && Array.isArray(v)) {
      rows.push(["position m (x, y, z)", v.map((c) => (c / 1e6).toFixed(3)).join(", "), false]);
    } else if (k === "vacuum_kpa") {
      rows.push(["vacuum kPa", fmt(v, 1), false]);
    } else if (k === "temperature_c") {
      rows.push(["temperature °C", fmt(v, 1), false]);
    } else {
      const bad = (k === "faults" && Array.isArray(v) && v.length > 0) || (k === "state" && /ESTOP|FAULT/.test(v))
        || (k === "host_lost" && v === true);
      rows.push([k.replace(/_/g, " "), scalar(v), bad]);
    }
  }
  return rows;
}

function estopOf(mcu) {
  if (!mcu) return null;
  if ("estop" in mcu) return Boolean(mcu.estop);
  if ("estop_latched" in mcu) return Boolean(mcu.estop_latched);
  if (!("faults" in mcu) && !("state" in mcu)) return null;
  const faults = Array.isArray(mcu.faults) ? mcu.faults : [];
  return mcu.state === "ESTOP" || faults.some((f) => String(f).toUpperCase() === "ESTOP");
}

const STALE_MS = 1000;
// Counters that grow in normal work; any other counter above zero is shown as a fault.
const NEUTRAL_COUNTERS = new Set(["frames", "detections", "picks_ok", "rehomes", "low_confidence", "outside_envelope",
  "empty_frames", "frames_before_settle"]);
const STAGE_ORDER = ["capture", "rectify", "letterbox", "infer", "nms", "locate", "plan"];  // the loop's order
function render(s) {
  if (s.seq === null) return;
  state.mode = s.mode;
  badge("badge-system", s.system_on ? "SYSTEM ON" : "SYSTEM OFF", s.system_on ? "ok" : "bad");
  badge("badge-mode", s.mode === "manual" ? "MANUAL" : "AUTO", s.mode === "manual" ? "warn" : "ok");
  const estop = estopOf(s.mcu);
  badge("badge-estop", estop ? "E-STOP LATCHED" : (estop === null ? "E-STOP ?" : "E-STOP CLEAR"), estop ? "bad" : "ok");
  const faults = s.mcu && Array.isArray(s.mcu.faults) ? s.mcu.faults.filter((f) => f !== "ESTOP") : null;
  badge("badge-fault", faults === null ? "FAULTS ?" : (faults.length ? `FAULT ${faults.join(" ")}` : "NO FAULT"),
    faults && !faults.length ? "ok" : "bad");
  const linkUp = s.link && (s.link.connected ?? true);
  badge("badge-link", s.link ? (linkUp ? "LINK UP" : "LINK DOWN") : "NO LINK", s.link && linkUp ? "ok" : "bad");
  $("btn-auto").classList.toggle("active", s.mode === "auto");
  $("btn-manual").classList.toggle("active", s.mode === "manual");
  $("btn-system-on").classList.toggle("active", s.system_on);
  $("btn-system-off").classList.toggle("active", !s.system_on);
  $("manual").disabled = s.mode !== "manual";
  $("video").classList.toggle("clickable", s.mode === "manual");

  // No new frame while the loop waits on a motion (a pick, a jog): say how old the picture is, and why.
  const stale = $("video-stale");
  stale.hidden = !(s.age_ms > STALE_MS);
  if (!stale.hidden) {
    stale.textContent = `picture ${(s.age_ms / 1000).toFixed(1)} s old`
      + (s.mcu && s.mcu.moving ? ": the gantry is moving; vision resumes after the motion" : "");
  }

  const targetDet = s.target ? s.target.det : null;
  const rows = (s.detections || []).map((d) => {
    const tr = document.createElement("tr");
    if (d.det === targetDet) tr.className = "target";
    else if (!d.xyz_world_m) tr.className = "nolocate";
    const xyz = d.xyz_world_m || [null, null, null];
    for (const v of [d.det, d.cls, fmt(d.conf, 2), fmt(xyz[0], 3), fmt(xyz[1], 3), fmt(xyz[2], 3),
      d.xyxy_px.map((c) => c.toFixed(0)).join(" ")]) {
      const td = document.createElement("td"); td.textContent = v; tr.append(td);
    }
    return tr;
  });
  $("detections").tBodies[0].replaceChildren(...rows);
  $("det-count").textContent = `${rows.length} in frame ${s.seq}`;

  kv($("mcu"), mcuRows(s.mcu || {}));
  kv($("link"), Object.entries(s.link || {}).map(([k, v]) => [k, scalar(v), false]));

  const timing = [];
  const win = s.stage_window_ms || {};
  const stageMs = s.stage_ms || {};
  const stages = STAGE_ORDER.filter((k) => k in stageMs).concat(Object.keys(stageMs).filter((k) => !STAGE_ORDER.includes(k)));
  for (const [stage, ms] of stages.map((k) => [k, stageMs[k]])) {
    const tr = document.createElement("tr");
    const w = win[stage] || {};
    for (const v of [stage, fmt(ms, 1), fmt(w.p50, 1), fmt(w.p95, 1)]) {
      const td = document.createElement("td"); td.textContent = v; tr.append(td);
    }
    timing.push(tr);
  }
  $("timing").tBodies[0].replaceChildren(...timing);
  $("fps").textContent = `${fmt(s.fps, 1)} fps loop`;
  kv($("video-stats"), [
    ["end to end ms", fmt(s.e2e_ms, 1), false],
    ["video delay p50 ms", fmt(stats.delayP50, 0), false],
    ["video delay p95 ms", fmt(stats.delayP95, 0), false],
    ["  of which in server p50", fmt(stats.serverAgeP50, 0), false],
    ["frames shown", String(stats.frames), false],
    ...Object.entries(s.counters || {}).map(([k, v]) => [k, scalar(v), v > 0 && !NEUTRAL_COUNTERS.has(k)]),
  ]);

  const queue = (s.pick_queue || []).map((q) => {
    const li = document.createElement("li");
    const xyz = q.xyz_world_m ? q.xyz_world_m.map((c) => fmt(c, 3)).join(", ") : "–";
    li.textContent = `#${q.det ?? "?"} (${xyz}) ${q.state || ""}`;
    return li;
  });
  $("queue").replaceChildren(...(queue.length ? queue : [Object.assign(document.createElement("li"), { textContent: "empty" })]));

  const list = $("events");
  for (const e of s.events || []) {
    const li = document.createElement("li");
    li.className = e.level;
    li.textContent = `${new Date(e.t_wall * 1000).toLocaleTimeString()}  ${e.message}`;
    list.prepend(li);
    state.eventsAfter = Math.max(state.eventsAfter, e.n);
  }
  while (list.children.length > 200) list.lastChild.remove();
}

// ---- commands -----------------------------------------------------------------------------
// The verdict line ends with the click-to-verdict time: what the operator waited for the loop's answer.
async function send(cmd) {
  const out = $("cmd-result");
  out.textContent = `${cmd.action}…`; out.className = "";
  const t0 = performance.now();
  try {
    const res = await api("/api/command", cmd);
    const body = await res.json();
    const ms = performance.now() - t0;
    out.textContent = `${cmd.action}: ${body.ok ? "ok" : (body.status || "refused")} ${body.message || body.error || ""}`
      + ` (${ms.toFixed(0)} ms)`;
    out.className = body.ok ? "ok" : "bad";
    return body;
  } catch (err) {
    out.textContent = `${cmd.action}: ${err}`; out.className = "bad";
    return null;
  }
}

$("btn-estop").addEventListener("click", () => send({ action: "estop" }));
$("btn-stop").addEventListener("click", () => send({ action: "stop" }));
$("btn-reset").addEventListener("click", () => send({ action: "reset" }));
$("btn-auto").addEventListener("click", () => send({ action: "mode", mode: "auto" }));
$("btn-manual").addEventListener("click", () => send({ action: "mode", mode: "manual" }));
$("btn-system-on").addEventListener("click", () => send({ action: "system", on: true }));
$("btn-system-off").addEventListener("click", () => send({ action: "system", on: false }));
$("btn-home").addEventListener("click", () => send({ action: "home" }));
$("btn-suction-on").addEventListener("click", () => send({ action: "suction", on: true }));
$("btn-suction-off").addEventListener("click", () => send({ action: "suction", on: false }));
for (const b of document.querySelectorAll(".jog button")) {
  b.addEventListener("click", () => send({
    action: "jog", axis: b.dataset.axis, step_m: Number(b.dataset.dir) * Number($("jog-step").value),
  }));
}
window.coldpickSend = send;  // for the console bench's timed commands
document.addEventListener("keydown", (ev) => {
  if (ev.key === "Escape" && state.running) send({ action: "stop" });
});

boot();
