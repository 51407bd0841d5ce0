// odos view's page: one Server-Sent Events stream (/api/stream) carries the path increments, the
// pose, the time series already decimated by the server to this page's plot width, the TF tree
// and the nodes. EventSource reconnects by itself (and sends the last event id, so the path
// continues from where it was); the page also reopens the stream itself if the browser gives up.
"use strict";

const QUERY = new URLSearchParams(location.search);
const TOKEN = QUERY.get("token");
// Optional in the URL: ns (the robot), window (s, 1 to 600) and path_points (the page's cap on
// each path, at most the server's): e.g. /?ns=robot2&window=60
const URL_WINDOW = Math.min(Math.max(Number(QUERY.get("window")) || 30, 1), 600);
const URL_PATH_POINTS = Math.max(Math.floor(Number(QUERY.get("path_points")) || 0), 0);
const COLOURS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf"];

const state = {
  config: null, ns: "", epoch: "", es: null, lastId: "", paused: false, zoom: null,
  window: URL_WINDOW, paths: null, pose: null, truth: null, charts: {},
  outline: null, frames: 0, drawPending: false, reconnectTimer: null, store: {}, width: 0,
};

// Every structure the page keeps has a cap fixed when it is made: memory stays bounded however
// long the page is open. A path lives in one Float64Array (x, y interleaved, NaN for a break)
// allocated once at its cap; when full, every other point is dropped in place (the newest
// kept), as the server does with its own path.
class PathStore {
  constructor(capacity) {
    this.capacity = Math.max(4, capacity);
    this.xy = new Float64Array(2 * this.capacity);
    this.length = 0;
  }

  clear() { this.length = 0; }

  push(x, y) {
    if (this.length === this.capacity) this.thin();
    const i = 2 * this.length++;
    this.xy[i] = x === null ? NaN : x;
    this.xy[i + 1] = y === null ? NaN : y;
  }

  thin() {
    const last = this.length - 1, xy = this.xy;
    let k = 0;
    for (let i = 0; i <= last; i += 2, k++) { xy[2 * k] = xy[2 * i]; xy[2 * k + 1] = xy[2 * i + 1]; }
    if (last % 2) { xy[2 * k] = xy[2 * last]; xy[2 * k + 1] = xy[2 * last + 1]; k++; }
    this.length = k;
  }

  forEach(fn) { for (let i = 0; i < this.length; i++) fn(this.xy[2 * i], this.xy[2 * i + 1]); }

  points() {  // [[x, y], ...], null for a break (what the tests and the console read)
    const out = [];
    this.forEach((x, y) => out.push(x === x && y === y ? [x, y] : [null, null]));
    return out;
  }
}

function newPaths() {
  const server = (state.config && state.config.path_points) || 20000;
  const cap = URL_PATH_POINTS ? Math.min(URL_PATH_POINTS, server) : server;
  if (state.paths && state.paths.odom.capacity === Math.max(4, cap)) {
    state.paths.odom.clear(); state.paths.truth.clear();  // the same memory, reused
  } else {
    state.paths = { odom: new PathStore(cap), truth: new PathStore(cap) };
  }
}

// The most points a series holds on the page: the server sends at most 4 (M4) per bucket,
// width / 2 buckets a window, plus a partial bucket at each edge.
function seriesCap() { return 4 * (Math.floor(state.width / 2) + 2); }

function url(path, params = {}) {
  const q = new URLSearchParams(params);
  if (TOKEN) q.set("token", TOKEN);
  const s = q.toString();
  return s ? `${path}?${s}` : path;
}

async function postJSON(path, body) {
  const r = await fetch(url(path), {
    method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body),
  });
  const data = await r.json();
  if (!r.ok) throw new Error(data.error || r.statusText);
  return data;
}

function say(text) { document.getElementById("message").textContent = text || ""; }

function setConn(up, text) {
  const el = document.getElementById("conn");
  el.className = "conn " + (up ? "up" : "down");
  el.textContent = text;
}

// --- configuration and the stream ---------------------------------------------------------------

async function loadConfig() {
  try {
    const r = await fetch(url("/api/config"));
    if (!r.ok) throw new Error(r.statusText);
    state.config = await r.json();
  } catch (e) {
    setConn(false, "reconnecting");
    setTimeout(loadConfig, 1000);
    return;
  }
  state.outline = state.config.outline;
  document.getElementById("set-pose").hidden = !state.config.may_set_pose;
  newPaths();
  if (!state.ns && QUERY.get("ns")) state.ns = QUERY.get("ns");
  if (!state.ns) state.ns = state.config.namespaces.includes(state.config.default_ns)
    ? state.config.default_ns : (state.config.namespaces[0] || state.config.default_ns);
  updateRobots(state.config.namespaces);
  connect();
}

function plotWidth() {
  const el = document.getElementById("plots");
  return Math.max(200, Math.round(el.clientWidth || 600));
}

function connect() {
  if (state.es) state.es.close();
  clearTimeout(state.reconnectTimer);
  state.width = plotWidth();
  const params = { ns: state.ns, window: state.window, width: state.width };
  if (state.lastId) params.last = state.lastId;
  const es = new EventSource(url("/api/stream", params));
  state.es = es;
  es.onopen = () => setConn(true, "live");
  es.onmessage = (ev) => {
    state.lastId = ev.lastEventId;
    onFrame(JSON.parse(ev.data));
  };
  es.onerror = () => {
    setConn(false, "reconnecting");
    if (es.readyState === EventSource.CLOSED) {  // the browser gave up: try again ourselves
      state.reconnectTimer = setTimeout(connect, 1000);
    }
  };
}

function onFrame(f) {
  state.frames += 1;
  if (state.epoch && f.epoch !== state.epoch) {  // odos view restarted: its config may differ
    state.epoch = f.epoch;
    refreshConfig();
  }
  state.epoch = f.epoch;
  if (f.paths) {
    for (const name of ["odom", "truth"]) {
      const p = f.paths[name];
      if (!p) continue;
      const path = state.paths[name];
      if (p.whole) path.clear();
      for (const [x, y] of p.points) path.push(x, y);
    }
  }
  state.pose = f.pose || null;
  state.truth = f.truth || null;
  scheduleDraw();
  if (f.series) {
    const members = mergeSeries(f.series, f.now);
    if (!state.paused && !state.zoom) updateCharts(members, f.now);
  }
  if (f.tf) renderTF(f.tf);
  if (f.nodes) renderNodes(f.nodes);
  if (f.namespaces) updateRobots(f.namespaces);
  renderPose();
}

async function refreshConfig() {
  try {
    const r = await fetch(url("/api/config"));
    if (r.ok) {
      state.config = await r.json();
      state.outline = state.config.outline;
      document.getElementById("set-pose").hidden = !state.config.may_set_pose;
    }
  } catch (e) { /* the stream says when it is back */ }
}

function updateRobots(namespaces) {
  const box = document.getElementById("robot-box");
  const sel = document.getElementById("robot");
  box.hidden = namespaces.length < 2;
  const have = Array.from(sel.options).map((o) => o.value).join(",");
  if (have !== namespaces.join(",")) {
    sel.innerHTML = "";
    for (const ns of namespaces) sel.add(new Option(ns, ns, false, ns === state.ns));
  }
}

// --- the XY view --------------------------------------------------------------------------------

function scheduleDraw() {
  if (state.drawPending) return;
  state.drawPending = true;
  requestAnimationFrame(() => { state.drawPending = false; drawXY(); });
}

function bounds() {
  let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
  const take = (x, y) => {
    if (x === null || y === null || x !== x || y !== y) return;
    if (x < x0) x0 = x; if (x > x1) x1 = x; if (y < y0) y0 = y; if (y > y1) y1 = y;
  };
  for (const name of ["odom", "truth"]) state.paths[name].forEach(take);
  if (state.pose) take(state.pose.x, state.pose.y);
  if (state.truth) take(state.truth.x, state.truth.y);
  if (!isFinite(x0)) { x0 = -1; x1 = 1; y0 = -1; y1 = 1; }
  const margin = 0.3;
  return [x0 - margin, x1 + margin, y0 - margin, y1 + margin];
}

function drawXY() {
  if (!state.paths) return;  // before the configuration came
  const canvas = document.getElementById("xy");
  const dpr = window.devicePixelRatio || 1;
  const w = canvas.clientWidth, h = canvas.clientHeight;
  if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(h * dpr)) {
    canvas.width = Math.round(w * dpr);
    canvas.height = Math.round(h * dpr);
  }
  const ctx = canvas.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.clearRect(0, 0, w, h);
  const [x0, x1, y0, y1] = bounds();
  const scale = Math.min(w / (x1 - x0), h / (y1 - y0));
  const ox = (w - (x1 - x0) * scale) / 2 - x0 * scale;
  const oy = (h + (y1 - y0) * scale) / 2 + y0 * scale;
  state.xy = { scale, ox, oy, dpr };  // CSS px = (ox + x * scale, oy - y * scale)
  const px = (x) => ox + x * scale, py = (y) => oy - y * scale;
  // grid, one line per 0.5 or 1 m
  const step = (x1 - x0) > 6 ? 1 : 0.5;
  ctx.strokeStyle = "#eee"; ctx.lineWidth = 1; ctx.fillStyle = "#999"; ctx.font = "10px sans-serif";
  for (let gx = Math.ceil(x0 / step) * step; gx <= x1; gx += step) {
    ctx.beginPath(); ctx.moveTo(px(gx), 0); ctx.lineTo(px(gx), h); ctx.stroke();
    ctx.fillText(gx.toFixed(1), px(gx) + 2, h - 3);
  }
  for (let gy = Math.ceil(y0 / step) * step; gy <= y1; gy += step) {
    ctx.beginPath(); ctx.moveTo(0, py(gy)); ctx.lineTo(w, py(gy)); ctx.stroke();
    ctx.fillText(gy.toFixed(1), 2, py(gy) - 2);
  }
  line(ctx, state.paths.truth, px, py, "#444", 1.5);
  line(ctx, state.paths.odom, px, py, "#1f77b4", 2.5);
  if (state.truth) robot(ctx, state.truth, px, py, scale, "#777");
  if (state.pose) {
    ellipse(ctx, state.pose, px, py, scale);
    robot(ctx, state.pose, px, py, scale, "#2a2");
  }
}

function line(ctx, points, px, py, colour, width) {
  ctx.strokeStyle = colour; ctx.lineWidth = width; ctx.lineJoin = "round";
  ctx.beginPath();
  let pen = false;
  points.forEach((x, y) => {
    if (x !== x || y !== y) { pen = false; return; }
    if (pen) ctx.lineTo(px(x), py(y)); else ctx.moveTo(px(x), py(y));
    pen = true;
  });
  ctx.stroke();
}

function ellipse(ctx, pose, px, py, scale) {
  // 2-sigma ellipse of the (x, y) covariance: eigenvalues and the major axis' angle
  const [a, b, c] = pose.cov;
  const mean = (a + c) / 2, d = Math.sqrt(((a - c) / 2) ** 2 + b * b);
  const l1 = Math.max(mean + d, 0), l2 = Math.max(mean - d, 0);
  const angle = 0.5 * Math.atan2(2 * b, a - c);
  ctx.strokeStyle = "#ff7f0e"; ctx.lineWidth = 1.5;
  ctx.beginPath();
  ctx.ellipse(px(pose.x), py(pose.y), Math.max(2 * Math.sqrt(l1) * scale, 0.5),
    Math.max(2 * Math.sqrt(l2) * scale, 0.5), -angle, 0, 2 * Math.PI);
  ctx.stroke();
}

function robot(ctx, pose, px, py, scale, colour) {
  const o = state.outline || { front: 0.08, back: 0.12, half_width: 0.095 };
  const c = Math.cos(pose.yaw), s = Math.sin(pose.yaw);
  const at = (fx, fy) => [px(pose.x + c * fx - s * fy), py(pose.y + s * fx + c * fy)];
  ctx.strokeStyle = colour; ctx.lineWidth = 1.5;
  ctx.beginPath();
  const corners = [[o.front, o.half_width], [-o.back, o.half_width],
    [-o.back, -o.half_width], [o.front, -o.half_width]];
  corners.forEach(([fx, fy], i) => {
    const [X, Y] = at(fx, fy);
    if (i) ctx.lineTo(X, Y); else ctx.moveTo(X, Y);
  });
  ctx.closePath(); ctx.stroke();
  // heading: an arrow from the base frame forwards
  const [hx, hy] = at(0, 0), [tx, ty] = at(o.front + 0.1, 0);
  ctx.beginPath(); ctx.moveTo(hx, hy); ctx.lineTo(tx, ty); ctx.stroke();
  const [l1, m1] = at(o.front + 0.06, 0.03), [l2, m2] = at(o.front + 0.06, -0.03);
  ctx.beginPath(); ctx.moveTo(l1, m1); ctx.lineTo(tx, ty); ctx.lineTo(l2, m2); ctx.stroke();
}

function renderPose() {
  const p = state.pose;
  const el = document.getElementById("pose");
  if (!p) { el.textContent = `no odometry on ${state.ns}/odom yet`; return; }
  el.textContent = `${state.ns}: x ${p.x.toFixed(3)} m  y ${p.y.toFixed(3)} m  ` +
    `yaw ${(p.yaw * 180 / Math.PI).toFixed(1)} deg  v ${p.v.toFixed(3)} m/s  ` +
    `w ${p.w.toFixed(3)} rad/s  (${p.frame_id} -> ${p.child_frame_id})`;
}

// --- time plots ---------------------------------------------------------------------------------

// The stream sends each series' completed buckets once ("append") and its newest ones each time
// ("tail"); the page keeps the window's worth (reset when the stream starts anew).
function mergeSeries(series, now) {
  const keep = {};
  const out = [];
  for (const s of series) {
    let st = state.store[s.name];
    if (s.reset || !st) st = { t: [], v: [] };
    for (let i = 0; i < s.append.t.length; i++) { st.t.push(s.append.t[i]); st.v.push(s.append.v[i]); }
    let cut = 0;
    while (cut < st.t.length && st.t[cut] < now - state.window) cut++;
    cut = Math.max(cut, st.t.length - seriesCap());
    if (cut > 0) { st.t.splice(0, cut); st.v.splice(0, cut); }
    keep[s.name] = st;
    out.push(Object.assign({}, s, { t: st.t.concat(s.tail.t), v: st.v.concat(s.tail.v) }));
  }
  state.store = keep;  // series no longer sent are forgotten
  return out;
}

function groupsOf(series) {
  const groups = new Map();
  for (const s of series) {
    if (!groups.has(s.group)) groups.set(s.group, []);
    groups.get(s.group).push(s);
  }
  return groups;
}

function makeChart(group, members) {
  const box = document.createElement("div");
  box.className = "plot";
  box.dataset.group = group;
  const title = document.createElement("div");
  title.className = "title";
  const label = document.createElement("span");
  const units = [...new Set(members.map((m) => m.unit).filter(Boolean))].join(", ");
  label.textContent = members.map((m) => m.name).join(", ") + (units ? ` [${units}]` : "");
  title.appendChild(label);
  if (members[0].name.includes(":")) {  // an added field: it can be removed
    const rm = document.createElement("button");
    rm.textContent = "remove"; rm.title = "stop plotting this field";
    rm.onclick = async () => {
      try { await postJSON("/api/fields/remove", { spec: members[0].name }); } catch (e) { say(e.message); }
      dropChart(group);
    };
    title.appendChild(rm);
  }
  box.appendChild(title);
  const err = document.createElement("div"); err.className = "err"; box.appendChild(err);
  const readout = document.createElement("div"); readout.className = "readout"; box.appendChild(readout);
  document.getElementById("plots").appendChild(box);
  const opts = {
    width: Math.max(200, box.clientWidth - 8), height: 130,
    scales: { x: { time: true } },
    legend: { show: false },
    cursor: { drag: { x: true, y: false, setScale: false } },
    series: [{}].concat(members.map((m, i) => ({
      label: m.name, stroke: COLOURS[i % COLOURS.length], width: 1.5, spanGaps: true,
    }))),
    axes: [{}, { size: 60 }],
    hooks: { setSelect: [(u) => onSelect(u)] },
  };
  const empty = [[]].concat(members.map(() => []));
  const plot = new uPlot(opts, empty, box);
  plot.over.addEventListener("dblclick", () => backToLive());
  return { box, plot, names: members.map((m) => m.name), err, readout, group };
}

function dropChart(group) {
  const c = state.charts[group];
  if (!c) return;
  c.plot.destroy(); c.box.remove();
  delete state.charts[group];
}

function updateCharts(series, now) {
  const groups = groupsOf(series);
  for (const group of Object.keys(state.charts)) if (!groups.has(group)) dropChart(group);
  for (const [group, members] of groups) {
    let c = state.charts[group];
    const names = members.map((m) => m.name);
    if (c && c.names.join() !== names.join()) { dropChart(group); c = null; }
    if (!c) c = state.charts[group] = makeChart(group, members);
    const data = members.length === 1 ? [members[0].t, members[0].v]
      : uPlot.join(members.map((m) => [m.t, m.v]));
    c.last = Object.fromEntries(members.map((m) => [m.name, m.last ? m.last[1] : null]));
    c.plot.batch(() => {
      c.plot.setData(data, false);
      if (now !== undefined && !state.zoom) c.plot.setScale("x", { min: now - state.window, max: now });
      else if (state.zoom) c.plot.setScale("x", { min: state.zoom[0], max: state.zoom[1] });
      autoY(c.plot, members);
    });
    c.err.textContent = members.map((m) => m.error).filter(Boolean).join("; ");
    c.readout.textContent = members.map((m) =>
      `${m.name} ${m.last ? fmt(m.last[1]) : "-"}${m.unit ? " " + m.unit : ""}`).join("   ");
  }
}

function autoY(plot, members) {
  let lo = Infinity, hi = -Infinity;
  for (const m of members) for (const v of m.v) { if (v < lo) lo = v; if (v > hi) hi = v; }
  if (!isFinite(lo)) return;
  const pad = Math.max((hi - lo) * 0.08, 1e-3);
  plot.setScale("y", { min: lo - pad, max: hi + pad });
}

function fmt(v) { return Math.abs(v) >= 100 ? v.toFixed(1) : v.toFixed(4); }

async function onSelect(u) {
  if (u.select.width < 3) return;
  const t0 = u.posToVal(u.select.left, "x"), t1 = u.posToVal(u.select.left + u.select.width, "x");
  u.setSelect({ left: 0, width: 0, top: 0, height: 0 }, false);
  state.zoom = [t0, t1];
  document.getElementById("live").hidden = false;
  try {  // the zoomed range at the resolution the plot has, decimated by the server again
    const r = await fetch(url("/api/series", { ns: state.ns, t0, t1, width: plotWidth() }));
    const data = await r.json();
    const keep = state.zoom;
    state.zoom = null;
    const save = state.paused; state.paused = false;
    updateCharts(data.series);
    state.paused = save; state.zoom = keep;
    for (const c of Object.values(state.charts)) c.plot.setScale("x", { min: t0, max: t1 });
  } catch (e) { say("zoom: " + e.message); }
}

function backToLive() {
  state.zoom = null;
  document.getElementById("live").hidden = true;
}

// --- tables -------------------------------------------------------------------------------------

// The tables are updated in place: a row per frame or node, made once and reused (its cells'
// text changed, never rebuilt), so the DOM holds the same nodes however long the page is open.

function rowsFor(body, count, cells) {
  while (body.rows.length > count) body.lastElementChild.remove();
  while (body.rows.length < count) {
    const tr = document.createElement("tr");
    for (let i = 0; i < cells; i++) tr.appendChild(document.createElement("td"));
    body.appendChild(tr);
  }
  return Array.from(body.rows);
}

function setText(el, text) {  // the cell's one text node changed in place
  const node = el.firstChild;
  if (node && node.nodeType === Node.TEXT_NODE) { if (node.data !== text) node.data = text; }
  else el.textContent = text;
}

function setCell(tr, i, text, cls) {
  const td = tr.cells[i];
  setText(td, text);
  if (td.className !== (cls || "")) td.className = cls || "";
}

function renderTF(rows) {
  const trs = rowsFor(document.querySelector("#tf tbody"), rows.length, 4);
  rows.forEach((r, k) => {
    const tr = trs[k];
    tr.dataset.frame = r.frame;
    tr.className = r.stale ? "stale" : "";
    setCell(tr, 0, r.frame); setCell(tr, 1, r.parent);
    setCell(tr, 2, r.static ? "static" : r.rate.toFixed(1), "num");
    setCell(tr, 3, r.static ? "" : (r.age === null ? "-" : r.age.toFixed(2)) + (r.stale ? " stale" : ""), "num");
  });
}

function flatten(obj, prefix = "", out = []) {
  for (const [k, v] of Object.entries(obj || {})) {
    if (v && typeof v === "object" && !Array.isArray(v)) flatten(v, `${prefix}${k}.`, out);
    else out.push(`${prefix}${k} = ${JSON.stringify(v)}`);
  }
  return out;
}

function renderNodes(rows) {
  rows = rows.filter((r) => !state.ns || r.ns === state.ns);
  const trs = rowsFor(document.querySelector("#nodes tbody"), rows.length, 7);
  rows.forEach((r, k) => {
    const tr = trs[k];
    tr.dataset.service = r.service;
    tr.className = r.health !== "ok" ? "unhealthy" : "";
    setCell(tr, 0, r.service); setCell(tr, 1, String(r.pid), "num"); setCell(tr, 2, r.health);
    setCell(tr, 3, r.uptime_s === undefined ? "" : r.uptime_s.toFixed(0), "num");
    setCell(tr, 4, Object.entries(r.rates || {}).map(([key, v]) => `${key} ${v}`).join("\n"));
    setCell(tr, 5, Object.entries(r.rejected || {}).map(([key, v]) => `${key}: ${v}`).join("\n") || "none");
    let det = tr.cells[6].firstElementChild;
    if (!det) {
      det = document.createElement("details");
      det.appendChild(document.createElement("summary"));
      det.appendChild(document.createElement("pre"));
      tr.cells[6].appendChild(det);
    }
    const id = `${r.ns}/${r.service}/${r.instance}`;
    if (det.dataset.id !== id) { det.dataset.id = id; det.open = false; }  // another node's row now
    setText(det.firstElementChild,
      Object.entries(r.counters || {}).map(([key, v]) => `${key}=${v}`).join(", ") || "parameters");
    setText(det.lastElementChild, flatten(r.parameters).join("\n"));
  });
}

// --- controls -----------------------------------------------------------------------------------

document.getElementById("pause").onclick = (ev) => {
  state.paused = !state.paused;
  ev.target.textContent = state.paused ? "resume" : "pause";
};
document.getElementById("live").onclick = backToLive;
(function windowFromURL() {
  const sel = document.getElementById("window");
  const value = String(URL_WINDOW);
  if (!Array.from(sel.options).some((o) => o.value === value)) sel.add(new Option(`${value} s`, value));
  sel.value = value;
})();
document.getElementById("window").onchange = (ev) => {
  state.window = Number(ev.target.value);
  connect();
};
document.getElementById("robot").onchange = (ev) => {
  state.ns = ev.target.value;
  newPaths();
  state.lastId = "";
  for (const g of Object.keys(state.charts)) dropChart(g);
  connect();
};
document.getElementById("add-field").onsubmit = async (ev) => {
  ev.preventDefault();
  const input = document.getElementById("field");
  try {
    await postJSON("/api/fields", { spec: input.value });
    input.value = ""; say("");
  } catch (e) { say(e.message); }
};
document.getElementById("set-pose").onsubmit = async (ev) => {
  ev.preventDefault();
  const out = document.getElementById("sp-result");
  const v = (id) => Number(document.getElementById(id).value);
  try {
    const r = await postJSON("/api/set_pose",
      { ns: state.ns, x: v("sp-x"), y: v("sp-y"), yaw: v("sp-yaw") });
    out.textContent = r.result;
  } catch (e) { out.textContent = e.message; }
};
window.addEventListener("resize", () => {
  for (const c of Object.values(state.charts)) c.plot.setSize({ width: Math.max(200, c.box.clientWidth - 8), height: 130 });
  scheduleDraw();
});

// what the tests (and a curious user, in the console) can ask the page
window.odosView = {
  state,
  path(name) { return state.paths[name].points(); },
  sizes() {  // what the page holds, against its caps
    const series = Object.values(state.store).map((s) => s.t.length);
    return {
      path: state.paths.odom.length, truth: state.paths.truth.length,
      path_cap: state.paths.odom.capacity, series: Math.max(0, ...series), series_cap: seriesCap(),
      tf_rows: document.querySelectorAll("#tf tbody tr").length,
      node_rows: document.querySelectorAll("#nodes tbody tr").length,
      charts: Object.keys(state.charts).length,
    };
  },
  lastPlotted(name) {
    for (const c of Object.values(state.charts)) {
      const i = c.names.indexOf(name);
      if (i < 0) continue;
      const ys = c.plot.data[i + 1];
      for (let k = ys.length - 1; k >= 0; k--) if (ys[k] !== null && ys[k] !== undefined) return ys[k];
    }
    return null;
  },
};

loadConfig();
