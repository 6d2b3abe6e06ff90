// wrenchflow dashboard: frames arrive over the WebSocket at ~30 Hz (decimated by the
// server); each plot keeps the last HISTORY frames and is redrawn on <canvas> by hand.
"use strict";

const HISTORY = 300; // 10 s at 30 Hz
const COLORS = ["#f85149", "#3fb950", "#58a6ff", "#d29922", "#bc8cff", "#39c5cf", "#ff7b72", "#a5d6ff"];
const AXES = ["fx", "fy", "fz", "mx", "my", "mz"];

const state = {
  frames: 0,
  t: [],          // frame time, s
  wrench: [],     // [6] or null per frame
  truth: [],
  tau: [],
  fnorm: [],
  limit: [],
  stopped: [],
  events: [],
  estimatorsKey: "",
  ws: null,
};

function $(id) { return document.getElementById(id); }

function push(arr, v) { arr.push(v); if (arr.length > HISTORY) arr.shift(); }

function fmt(x, d = 2) { return (x === null || x === undefined || !isFinite(x)) ? "–" : Number(x).toFixed(d); }

// Sizes the canvas backing store to its CSS box (sharp on any display) and returns the
// 2-D context with the CSS-pixel transform.
function ctx2d(canvas) {
  const r = canvas.getBoundingClientRect();
  const dpr = window.devicePixelRatio || 1;
  const w = Math.max(1, Math.round(r.width * dpr)), h = Math.max(1, Math.round(r.height * dpr));
  if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
  const c = canvas.getContext("2d");
  c.setTransform(dpr, 0, 0, dpr, 0, 0);
  c.clearRect(0, 0, r.width, r.height);
  return [c, r.width, r.height];
}

// A time plot of several series. series: [{values: [number|null], color, dash}]
function linePlot(canvas, t, series, opts = {}) {
  const [c, W, H] = ctx2d(canvas);
  const L = 52, R = 8, T = 8, B = 20;
  let lo = Infinity, hi = -Infinity;
  for (const s of series) for (const v of s.values) if (v !== null && isFinite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
  if (opts.extra) for (const v of opts.extra) if (isFinite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
  if (!isFinite(lo)) { lo = -1; hi = 1; }
  if (hi - lo < 1e-6) { hi += 0.5; lo -= 0.5; }
  const pad = 0.08 * (hi - lo); lo -= pad; hi += pad;
  const t0 = t.length ? t[0] : 0, t1 = t.length ? Math.max(t[t.length - 1], t0 + 1e-3) : 1;
  const x = (tt) => L + (W - L - R) * (tt - t0) / (t1 - t0);
  const y = (v) => T + (H - T - B) * (hi - v) / (hi - lo);
  // Shaded spans (e.g. protective stops).
  if (opts.shade) {
    c.fillStyle = "rgba(248,81,73,0.18)";
    for (let i = 0; i < t.length; i++) if (opts.shade[i]) {
      const xa = x(t[i]), xb = i + 1 < t.length ? x(t[i + 1]) : W - R;
      c.fillRect(xa, T, Math.max(1, xb - xa), H - T - B);
    }
  }
  // Grid and labels.
  c.strokeStyle = "#2b333c"; c.fillStyle = "#8a96a3"; c.lineWidth = 1; c.font = "11px system-ui";
  for (let k = 0; k <= 4; k++) {
    const v = lo + (hi - lo) * k / 4, yy = y(v);
    c.beginPath(); c.moveTo(L, yy); c.lineTo(W - R, yy); c.stroke();
    c.fillText(v.toFixed(Math.abs(hi - lo) < 5 ? 2 : 1), 4, yy + 4);
  }
  c.fillText(`${(t1 - t0).toFixed(1)} s`, W - R - 34, H - 5);
  for (const s of series) {
    c.strokeStyle = s.color; c.lineWidth = s.width || 1.5; c.setLineDash(s.dash ? [5, 4] : []);
    c.beginPath();
    let pen = false;
    for (let i = 0; i < t.length; i++) {
      const v = s.values[i];
      if (v === null || v === undefined || !isFinite(v)) { pen = false; continue; }
      if (pen) c.lineTo(x(t[i]), y(v)); else { c.moveTo(x(t[i]), y(v)); pen = true; }
    }
    c.stroke();
  }
  c.setLineDash([]);
}

function barPlot(canvas, edges, counts) {
  const [c, W, H] = ctx2d(canvas);
  const L = 40, R = 8, T = 8, B = 24;
  const n = counts.length, max = Math.max(1, ...counts);
  const bw = (W - L - R) / n;
  c.fillStyle = "#8a96a3"; c.font = "11px system-ui";
  c.fillText(String(max), 4, T + 10); c.fillText("0", 4, H - B);
  for (let i = 0; i < n; i++) {
    const h = (H - T - B) * counts[i] / max;
    c.fillStyle = i === n - 1 ? "#f85149" : "#58a6ff";
    c.fillRect(L + i * bw + 1, H - B - h, bw - 2, h);
    if (i % 4 === 0 || i === n - 1) {
      c.fillStyle = "#8a96a3";
      const e = edges[i];
      const lbl = i === n - 1 ? `≥${label(e)}` : label(e);
      c.fillText(lbl, L + i * bw, H - 8);
    }
  }
}

function label(us) { return us >= 1000 ? `${(us / 1000).toFixed(us >= 10000 ? 0 : 1)} ms` : `${us.toFixed(0)} µs`; }

function legend(el, names) {
  if (el.dataset.n === String(names.length)) return;
  el.dataset.n = String(names.length);
  el.innerHTML = names.map((n, i) => `<span><i style="background:${COLORS[i % COLORS.length]}"></i>${n}</span>`).join("");
}

function col(rows, i) { return rows.map((r) => (r ? r[i] : null)); }

function draw() {
  const t = state.t;
  const fs = [], ms = [];
  for (let i = 0; i < 3; i++) {
    fs.push({ values: col(state.wrench, i), color: COLORS[i] });
    fs.push({ values: col(state.truth, i), color: COLORS[i], dash: true, width: 1 });
    ms.push({ values: col(state.wrench, i + 3), color: COLORS[i] });
    ms.push({ values: col(state.truth, i + 3), color: COLORS[i], dash: true, width: 1 });
  }
  linePlot($("force"), t, fs);
  legend($("force-legend"), AXES.slice(0, 3));
  linePlot($("moment"), t, ms);
  const nj = state.tau.reduce((m, r) => Math.max(m, r ? r.length : 0), 0);
  const ts = [];
  for (let j = 0; j < nj; j++) ts.push({ values: col(state.tau, j), color: COLORS[j % COLORS.length] });
  linePlot($("tau"), t, ts);
  legend($("tau-legend"), Array.from({ length: nj }, (_, j) => `joint ${j + 1}`));
  linePlot($("fnorm"), t, [
    { values: state.fnorm, color: "#dde3ea" },
    { values: state.limit, color: "#f85149", dash: true, width: 1 },
  ], { shade: state.stopped });
}

function renderEstimators(f) {
  const tbody = $("estimators").querySelector("tbody");
  const key = f.estimators.map((e) => e.id).join(",");
  if (key !== state.estimatorsKey) {
    state.estimatorsKey = key;
    tbody.innerHTML = "";
    for (const e of f.estimators) {
      const tr = document.createElement("tr");
      tr.dataset.id = e.id;
      tr.innerHTML = "<td class=id></td><td class=algo></td><td class=role></td><td class=state></td><td class=f></td><td class=d></td><td class=d99></td><td class=seq></td><td><button>make active</button></td>";
      tr.querySelector(".id").textContent = e.id;
      const b = tr.querySelector("button");
      b.id = `swap-${e.id}`;
      b.dataset.estimator = e.id;
      b.addEventListener("click", () => swap(e.id));
      tbody.appendChild(tr);
    }
  }
  for (const e of f.estimators) {
    const tr = tbody.querySelector(`tr[data-id="${CSS.escape(e.id)}"]`);
    if (!tr) continue;
    tr.className = e.active ? "active" : "";
    tr.querySelector(".algo").textContent = e.algorithm || "–";
    tr.querySelector(".role").textContent = e.active ? "active" : "shadow";
    tr.querySelector(".state").textContent = !e.alive ? "lost" : e.warmed_up ? "ready" : "warming up";
    tr.querySelector(".f").textContent = fmt(e.force_norm);
    tr.querySelector(".d").textContent = e.active ? "–" : fmt(e.disagreement, 3);
    tr.querySelector(".d99").textContent = e.active ? "–" : fmt(e.disagreement_p99, 3);
    tr.querySelector(".seq").textContent = e.seq ?? "–";
    tr.querySelector("button").disabled = e.active;
  }
  $("switches").textContent = f.switches.length
    ? "swaps seen: " + f.switches.map((s) => `${s.from} → ${s.to} at seq ${s.seq}`).join(" · ")
    : "";
}

function renderLatency(f) {
  barPlot($("latency"), f.latency.edges_us, f.latency.counts);
  const tbody = $("stages").querySelector("tbody");
  const rows = f.latency.stages.map((s) =>
    `<tr><td>${esc(s.stage)}</td><td>${fmt(s.p50_us, 0)}</td><td>${fmt(s.p99_us, 0)}</td><td>${fmt(s.since_source_p50_us, 0)}</td><td>${fmt(s.since_source_p99_us, 0)}</td></tr>`);
  rows.push(`<tr><td>end to end (here)</td><td></td><td></td><td>${fmt(f.latency.end_to_end_p50_us, 0)}</td><td>${fmt(f.latency.end_to_end_p99_us, 0)}</td></tr>`);
  tbody.innerHTML = rows.join("");
}

function esc(s) { return String(s).replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" }[c])); }

function renderSafety(f) {
  const s = f.safety, el = $("safety");
  el.textContent = s ? s.mode : "UNKNOWN";
  el.className = !s ? "" : s.mode === "RUNNING" ? "running" : s.mode === "PROTECTIVE_STOP" ? "stop" : "";
  $("safety-detail").textContent = s
    ? `|F| ${fmt(s.force_norm, 1)} N of ${fmt(s.force_limit, 1)} N${s.region ? " (" + s.region + ")" : ""} · stop #${s.stop_id}${s.acknowledged ? " (held by the drives)" : ""}`
    : "no safety state yet";
}

function addEvent(e) {
  state.events.push(e);
  if (state.events.length > 100) state.events.shift();
  const li = document.createElement("li");
  li.textContent = `seq ${e.seq}  ${e.cause}  ${e.detail}`;
  const ul = $("events");
  ul.insertBefore(li, ul.firstChild);
  while (ul.children.length > 100) ul.removeChild(ul.lastChild);
}

function onFrame(f) {
  state.frames++;
  push(state.t, f.t);
  push(state.wrench, f.wrench);
  push(state.truth, f.truth);
  push(state.tau, f.tau_ext);
  push(state.fnorm, f.safety ? f.safety.force_norm : null);
  push(state.limit, f.safety ? f.safety.force_limit : null);
  push(state.stopped, !!(f.safety && f.safety.mode === "PROTECTIVE_STOP"));
  $("robot").textContent = f.robot;
  $("active").textContent = f.active ?? "–";
  $("samples").textContent = f.samples;
  $("seq").textContent = f.seq ?? "–";
  $("rate").textContent = fmt(f.rate_hz, 0);
  $("missing").textContent = f.missing;
  $("repeated").textContent = f.repeated;
  $("frames").textContent = state.frames;
  renderSafety(f);
  renderEstimators(f);
  renderLatency(f);
  draw();
}

function swap(id) {
  const el = $("swap-reply");
  el.className = "";
  el.textContent = `swapping to ${id}…`;
  if (!state.ws || state.ws.readyState !== WebSocket.OPEN) {
    el.className = "err"; el.textContent = "not connected"; return;
  }
  state.ws.send(JSON.stringify({ type: "swap", to: id }));
}

function onSwapReply(r) {
  const el = $("swap-reply");
  el.className = r.ok ? "ok" : "err";
  el.textContent = `${r.ok ? "✔" : "✘"} ${r.to}: ${r.text} (${fmt(r.ms, 1)} ms)`;
  el.dataset.ok = String(r.ok);
}

function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  state.ws = ws;
  ws.onopen = () => { $("conn").textContent = "live"; $("conn").className = "kv"; };
  ws.onclose = () => { $("conn").textContent = "disconnected — retrying"; $("conn").className = "kv down"; setTimeout(connect, 1000); };
  ws.onmessage = (m) => {
    let msg;
    try { msg = JSON.parse(m.data); } catch (e) { return; }
    if (msg.type === "frame") onFrame(msg);
    else if (msg.type === "event") addEvent(msg.event);
    else if (msg.type === "hello") { $("robot").textContent = msg.robot; for (const e of msg.events) addEvent(e); }
    else if (msg.type === "swap_reply") onSwapReply(msg);
    else if (msg.type === "error") { $("swap-reply").className = "err"; $("swap-reply").textContent = msg.text; }
  };
}

window.wrenchflowDashboard = state; // for tests and the browser console
connect();
