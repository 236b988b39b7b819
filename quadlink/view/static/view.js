// quadlink's fleet view: one websocket, read-only; the same drawing live and over a log.
// Live, the newest frame is drawn; in a replay, the frame at the slider's time.
"use strict";

const SVGNS = "http://www.w3.org/2000/svg";
const TRAIL_S = 10;        // map trails [s of mission time]
const PLOT_S = 60;         // error plots
const KEEP_S = 75;         // live frames kept in the page
const STALE_S = 0.5;       // link age drawn as bad
const DRAW_HZ = 12.5;      // redraws a second at most (>= 10 Hz, the view's promise)
const COLORS = ["#d81b60", "#1e88e5", "#43a047", "#fb8c00", "#8e24aa", "#00897b", "#6d4c41",
  "#3949ab", "#c0ca33", "#f4511e", "#546e7a", "#5e35b1"];

const S = {
  hello: null, plan: null, frames: [], pre: null, events: [], ended: null,
  replayT: 0, playing: false, speed: 1, dirty: true, lastTick: null, bounds: null, drawn: -1e9,
};
window.quadlinkView = S;  // for tests and the curious: the page's whole state

// ------------------------------------------------------------------ the link
function connect() {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const ws = new WebSocket(`${proto}//${location.host}/ws${location.search}`);
  ws.onopen = () => setBadge("link", "connected", "ok");
  ws.onmessage = (m) => { onMessage(JSON.parse(m.data)); S.dirty = true; };
  ws.onclose = () => {
    setBadge("link", S.ended ? "flight over" : "not connected", S.ended ? "" : "bad");
    if (!S.ended) setTimeout(connect, 1000);
  };
}

function onMessage(m) {
  switch (m.type) {
    case "hello": reset(m); break;
    case "plan": S.plan = m; S.bounds = null; break;
    case "frame": addFrame(m); break;
    case "history": m.frames.forEach(addFrame); break;
    case "event": S.events.push(m); addEvent(m); break;
    case "end": S.ended = m; setBadge("link", "flight over", ""); break;
  }
}

function reset(hello) {
  S.hello = hello; S.plan = null; S.frames = []; S.pre = null; S.events = []; S.ended = null;
  S.bounds = null;
  document.getElementById("events").replaceChildren();
  document.getElementById("title").textContent = `quadlink: ${hello.name}`;
  setBadge("mode", hello.mode === "replay" ? "replay" : "live", "");
  document.getElementById("replay").hidden = hello.mode !== "replay";
  buildTable(hello);
  buildLegend(hello);
}

// messages.NUM_COLUMNS: one row of numbers a vehicle, null where unknown
function expand(f) {
  const vs = S.hello ? S.hello.vehicles : [];
  const xyz = (a, b, c) => (a === null ? null : [a, b, c]);
  f.v = f.num.map((r, i) => ({
    n: vs[i] ? vs[i].name : `#${i}`, p: xyz(r[0], r[1], r[2]), yaw: r[3], d: xyz(r[4], r[5], r[6]),
    e: r[7], tilt: r[8], age: r[9], rx: r[10], sp: r[11], bat: r[12],
    mode: f.mode[i], armed: f.armed[i], state: f.state[i], alert: f.alert[i],
  }));
  delete f.num;
  return f;
}

function addFrame(f) {
  if (f.num) expand(f);
  if (f.t === null || f.t === undefined) { S.pre = f; return; }
  const fr = S.frames;
  if (fr.length && f.t <= fr[fr.length - 1].t) {
    if (f.t < fr[fr.length - 1].t - 1e-9) fr.length = 0;  // a new mission clock
    else { fr[fr.length - 1] = f; return; }
  }
  fr.push(f);
  if (S.hello && S.hello.mode !== "replay") {
    let cut = 0;
    while (cut < fr.length && fr[cut].t < f.t - KEEP_S) cut++;
    if (cut > 0) fr.splice(0, cut);
  } else if (fr.length === 1 || S.replayT === fr[fr.length - 2].t) {
    S.replayT = f.t;  // a replay opens at its end
  }
}

// ------------------------------------------------------------------ time
function isReplay() { return S.hello && S.hello.mode === "replay"; }

function frameAt(t) {  // the newest frame at or before t
  const fr = S.frames;
  let lo = 0, hi = fr.length - 1, best = -1;
  while (lo <= hi) {
    const mid = (lo + hi) >> 1;
    if (fr[mid].t <= t) { best = mid; lo = mid + 1; } else hi = mid - 1;
  }
  return best < 0 ? (fr.length ? fr[0] : null) : fr[best];
}

function framesBetween(t0, t1) {
  return S.frames.filter((f) => f.t >= t0 && f.t <= t1);
}

function current() {
  if (!S.frames.length) return { frame: S.pre, t: null };
  if (isReplay()) { const f = frameAt(S.replayT); return { frame: f, t: f ? f.t : null }; }
  const f = S.frames[S.frames.length - 1];
  return { frame: S.pre && !S.frames.length ? S.pre : f, t: f.t };
}

// ------------------------------------------------------------------ drawing
function el(tag, attrs, parent) {
  const e = document.createElementNS(SVGNS, tag);
  for (const k in attrs) e.setAttribute(k, attrs[k]);
  if (parent) parent.appendChild(e);
  return e;
}

function color(i) { return i === 0 ? "#111827" : COLORS[(i - 1) % COLORS.length]; }

function fmt(x, d) { return x === null || x === undefined ? "-" : Number(x).toFixed(d); }

function setBadge(id, text, cls) {
  const b = document.getElementById(id);
  b.textContent = text;
  b.className = `badge ${cls || ""}`;
}

function computeBounds(frame) {
  // The formation and its path fill the map; the geofence is drawn where it falls inside.
  let xs = [], ys = [];
  if (S.plan) for (const p of S.plan.ref) { xs.push(p[1]); ys.push(p[2]); }
  if (frame) for (const v of frame.v) if (v.p && v.p[0] !== null) { xs.push(v.p[0]); ys.push(v.p[1]); }
  if (!xs.length) { xs = [-5, 5]; ys = [-5, 5]; }
  let x0 = Math.min(...xs), x1 = Math.max(...xs), y0 = Math.min(...ys), y1 = Math.max(...ys);
  const span = Math.max(x1 - x0, y1 - y0, 4) * 1.25;
  const cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
  return { x0: cx - span / 2, y0: cy - span / 2, span };
}

function drawMap(frame, t) {
  const svg = document.getElementById("map");
  const h = S.hello;
  if (!S.bounds || (frame && outside(frame, S.bounds))) S.bounds = computeBounds(frame);
  const b = S.bounds, W = 600, k = W / b.span;
  const X = (x) => (x - b.x0) * k, Y = (y) => W - (y - b.y0) * k;
  svg.replaceChildren();
  const step = niceStep(b.span / 6);
  for (let g = Math.ceil(b.x0 / step) * step; g < b.x0 + b.span; g += step) {
    el("line", { class: "grid", x1: X(g), x2: X(g), y1: 0, y2: W }, svg);
    el("text", { x: X(g) + 2, y: W - 3 }, svg).textContent = fmt(g, step < 1 ? 1 : 0);
  }
  for (let g = Math.ceil(b.y0 / step) * step; g < b.y0 + b.span; g += step) {
    el("line", { class: "grid", x1: 0, x2: W, y1: Y(g), y2: Y(g) }, svg);
    el("text", { x: 2, y: Y(g) - 2 }, svg).textContent = fmt(g, step < 1 ? 1 : 0);
  }
  if (h.fence) {
    const [lo, hi] = h.fence;
    el("rect", { class: "fence", x: X(lo[0]), y: Y(hi[1]), width: (hi[0] - lo[0]) * k, height: (hi[1] - lo[1]) * k }, svg);
  }
  if (S.plan) {
    el("polyline", { class: "refpath", points: S.plan.ref.map((p) => `${X(p[1])},${Y(p[2])}`).join(" ") }, svg);
  }
  if (!frame) return;
  const trail = t === null ? [] : framesBetween(t - TRAIL_S, t);
  const close = closePairs(frame, h.sep);
  frame.v.forEach((v, i) => {
    const c = color(i);
    const pts = trail.map((f) => f.v[i].p).filter((p) => p && p[0] !== null);
    if (pts.length > 1) el("polyline", { class: "trail", stroke: c, points: pts.map((p) => `${X(p[0])},${Y(p[1])}`).join(" ") }, svg);
    if (!v.p || v.p[0] === null) return;
    if (v.d && v.d[0] !== null) {
      el("line", { class: "slotline", stroke: c, x1: X(v.p[0]), y1: Y(v.p[1]), x2: X(v.d[0]), y2: Y(v.d[1]) }, svg);
      el("circle", { class: "slot", stroke: c, cx: X(v.d[0]), cy: Y(v.d[1]), r: 4, "data-slot": v.n }, svg);
    }
    el("circle", { class: `sep${close.has(i) ? " close" : ""}`, stroke: c, cx: X(v.p[0]), cy: Y(v.p[1]), r: Math.max(h.sep / 2 * k, 2) }, svg);
    const g = el("g", {
      class: `vehicle${v.alert ? " alert" : ""}`, "data-vehicle": v.n, "data-x": v.p[0], "data-y": v.p[1], "data-z": v.p[2],
      transform: `translate(${X(v.p[0]).toFixed(1)},${Y(v.p[1]).toFixed(1)}) rotate(${(-(v.yaw || 0) * 180 / Math.PI).toFixed(1)})`,
    }, svg);
    el("polygon", { points: "11,0 -7,-6 -4,0 -7,6", fill: c }, g);
    el("text", { x: X(v.p[0]) + 9, y: Y(v.p[1]) - 8, fill: c, style: `fill:${c}` }, svg).textContent = v.n;
  });
  if (frame.ref && frame.ref[0] !== null) {
    const x = X(frame.ref[0]), y = Y(frame.ref[1]);
    el("path", { id: "refpoint", d: `M${x - 6},${y} L${x + 6},${y} M${x},${y - 6} L${x},${y + 6}`, stroke: "#111827", "stroke-width": 2 }, svg);
  }
}

function outside(frame, b) {
  return frame.v.some((v) => v.p && v.p[0] !== null &&
    (v.p[0] < b.x0 || v.p[0] > b.x0 + b.span || v.p[1] < b.y0 || v.p[1] > b.y0 + b.span));
}

function closePairs(frame, sep) {
  const out = new Set(), v = frame.v;
  for (let i = 0; i < v.length; i++) for (let j = i + 1; j < v.length; j++) {
    const a = v[i].p, b = v[j].p;
    if (!a || !b || a[0] === null || b[0] === null) continue;
    if (Math.hypot(a[0] - b[0], a[1] - b[1], a[2] - b[2]) < sep) { out.add(i); out.add(j); }
  }
  return out;
}

function niceStep(x) {
  const p = Math.pow(10, Math.floor(Math.log10(x))), r = x / p;
  return (r < 1.5 ? 1 : r < 3.5 ? 2 : r < 7.5 ? 5 : 10) * p;
}

function drawAltitude(frame) {
  const svg = document.getElementById("alt");
  const h = S.hello, H = 600;
  svg.replaceChildren();
  let zs = [0, 1];  // the ground, the vehicles and the reference; the fence where it falls inside
  if (S.plan) for (const p of S.plan.ref) zs.push(p[3]);
  if (frame) for (const v of frame.v) if (v.p && v.p[2] !== null) zs.push(v.p[2]);
  const z0 = Math.min(...zs), z1 = Math.max(...zs) * 1.2 + 0.5;
  const Z = (z) => H - 10 - (z - z0) / (z1 - z0) * (H - 20);
  el("line", { class: "axis", x1: 30, x2: 30, y1: Z(z0), y2: Z(z1) }, svg);
  const step = niceStep((z1 - z0) / 6);
  for (let g = Math.ceil(z0 / step) * step; g <= z1; g += step) {
    el("line", { class: "grid", x1: 30, x2: 140, y1: Z(g), y2: Z(g) }, svg);
    el("text", { x: 2, y: Z(g) + 4 }, svg).textContent = fmt(g, step < 1 ? 1 : 0);
  }
  if (h.fence) for (const z of [h.fence[0][2], h.fence[1][2]]) {
    if (z < z0 || z > z1) continue;
    el("line", { class: "fence", x1: 30, x2: 140, y1: Z(z), y2: Z(z) }, svg);
  }
  if (!frame) return;
  if (frame.ref && frame.ref[2] !== null) {
    el("line", { id: "refalt", x1: 30, x2: 140, y1: Z(frame.ref[2]), y2: Z(frame.ref[2]), stroke: "#111827", "stroke-dasharray": "2 2" }, svg);
  }
  const n = frame.v.length;
  frame.v.forEach((v, i) => {
    if (!v.p || v.p[2] === null) return;
    const x = 36 + (i * 100) / Math.max(n, 1);
    el("rect", { class: "altmark", "data-vehicle": v.n, x, y: Z(v.p[2]) - 2, width: Math.max(90 / n, 3), height: 4, fill: color(i) }, svg);
  });
}

function drawPlot(id, frame, t, which) {
  const svg = document.getElementById(id), W = 520, H = 150, L = 34;
  svg.replaceChildren();
  if (t === null) return;
  const fr = framesBetween(t - PLOT_S, t);
  let ymax = 0.05;
  for (const f of fr) for (const i of which) { const e = f.v[i].e; if (e !== null && e > ymax) ymax = e; }
  ymax *= 1.1;
  const X = (tt) => L + (tt - (t - PLOT_S)) / PLOT_S * (W - L - 4), Y = (e) => H - 14 - e / ymax * (H - 22);
  el("line", { class: "axis", x1: L, x2: W, y1: Y(0), y2: Y(0) }, svg);
  el("text", { x: 2, y: Y(ymax / 1.1) + 4 }, svg).textContent = fmt(ymax / 1.1, ymax < 0.1 ? 3 : 2);
  el("text", { x: 2, y: Y(0) + 4 }, svg).textContent = "0";
  el("text", { x: W - 60, y: H - 2 }, svg).textContent = `t = ${fmt(t, 1)} s`;
  for (const i of which) {
    const pts = [];
    for (const f of fr) { const e = f.v[i].e; if (e !== null) pts.push(`${X(f.t).toFixed(1)},${Y(e).toFixed(1)}`); }
    if (pts.length > 1) el("polyline", { class: "errline", "data-vehicle": S.hello.vehicles[i].name, fill: "none", stroke: color(i), "stroke-width": 1.5, points: pts.join(" ") }, svg);
  }
}

// ------------------------------------------------------------------ the table and events
const COLUMNS = ["n", "role", "mode", "armed", "age", "rx", "sp", "e", "tilt", "bat", "state"];

function buildTable(hello) {
  const body = document.querySelector("#vehicles tbody");
  body.replaceChildren();
  hello.vehicles.forEach((v, i) => {
    const tr = document.createElement("tr");
    tr.dataset.vehicle = v.name;
    for (const c of COLUMNS) {
      const td = document.createElement("td");
      td.dataset.col = c;
      if (c === "n") { td.textContent = v.name; td.style.color = color(i); }
      if (c === "role") td.textContent = v.role;
      tr.appendChild(td);
    }
    body.appendChild(tr);
  });
}

function buildLegend(hello) {
  const lg = document.getElementById("legend");
  lg.replaceChildren();
  hello.vehicles.forEach((v, i) => {
    const s = document.createElement("span");
    s.style.setProperty("--c", color(i));
    s.textContent = v.name;
    lg.appendChild(s);
  });
}

function fillTable(frame) {
  if (!frame) return;
  const rows = document.querySelectorAll("#vehicles tbody tr");
  frame.v.forEach((v, i) => {
    const tr = rows[i];
    if (!tr) return;
    const tol = S.hello.vehicles[i].tol;
    const cells = tr.children;
    const set = (col, text, cls) => { const td = cells[COLUMNS.indexOf(col)]; td.textContent = text; td.className = cls || ""; };
    set("mode", v.mode || "-");
    set("armed", v.armed === null ? "-" : v.armed ? "yes" : "no", v.armed === false && v.state === "flying" ? "bad" : "");
    set("age", fmt(v.age, 2), v.age !== null && v.age > STALE_S ? "bad" : "");
    set("rx", fmt(v.rx, 0), v.rx !== null && v.rx === 0 ? "bad" : "");
    set("sp", fmt(v.sp, 0));
    set("e", fmt(v.e, 3), v.e !== null && tol !== null && v.e > tol ? "warn" : "");
    set("tilt", v.tilt === null ? "-" : fmt(v.tilt * 180 / Math.PI, 1));
    set("bat", fmt(v.bat, 0), v.bat !== null && v.bat < S.hello.battery_min ? "bad" : "");
    set("state", v.alert || v.state || "-", v.alert ? "bad" : "");
    tr.className = v.alert ? "bad" : "";
  });
}

function addEvent(m) {
  const ol = document.getElementById("events");
  const li = document.createElement("li");
  li.dataset.kind = m.kind;
  li.dataset.t = m.t === null ? "" : m.t;
  li.textContent = `${m.t === null ? "" : `t = ${fmt(m.t, 2)} s  `}${m.vehicle ? `${m.vehicle}: ` : ""}${m.what}`;
  ol.insertBefore(li, ol.firstChild);
}

function markEvents(t) {
  if (!isReplay()) return;
  for (const li of document.querySelectorAll("#events li")) {
    li.classList.toggle("future", li.dataset.t !== "" && Number(li.dataset.t) > t);
  }
}

// ------------------------------------------------------------------ the loop
function render() {
  if (!S.hello) return;
  const { frame, t } = current();
  const clock = document.getElementById("clock");
  clock.dataset.t = t === null ? "" : t;
  clock.textContent = t === null ? "t = - s" : `t = ${fmt(t, 2)} s / ${fmt(S.hello.duration, 0)} s`;
  setBadge("phase", frame ? frame.phase : "-", "");
  const dur = S.hello.duration || 1;
  document.getElementById("progress-bar").style.width = `${Math.min(100, Math.max(0, (t || 0) / dur * 100))}%`;
  drawMap(frame, t);
  drawAltitude(frame);
  const n = S.hello.vehicles.length;
  drawPlot("err-leader", frame, t, [0]);
  drawPlot("err-followers", frame, t, [...Array(n).keys()].slice(1));
  fillTable(frame);
  markEvents(t === null ? 0 : t);
  if (isReplay()) syncSlider();
}

function syncSlider() {
  const s = document.getElementById("slider"), fr = S.frames;
  if (!fr.length) return;
  s.min = fr[0].t; s.max = fr[fr.length - 1].t;
  if (document.activeElement !== s || S.playing) s.value = S.replayT;
}

function tick(now) {
  if (isReplay() && S.playing && S.frames.length) {
    const dt = S.lastTick === null ? 0 : (now - S.lastTick) / 1000;
    const end = S.frames[S.frames.length - 1].t;
    S.replayT = Math.min(end, S.replayT + dt * S.speed);
    if (S.replayT >= end) setPlaying(false);
    S.dirty = true;
  }
  S.lastTick = now;
  requestAnimationFrame(tick);  // first: a drawing error must not stop the loop
  // At most DRAW_HZ: the frames come at 20 Hz, and a browser beside the flight (the same
  // laptop) should take as little of the machine as the view needs.
  if (S.dirty && now - S.drawn >= 1000 / DRAW_HZ) { S.dirty = false; S.drawn = now; render(); }
}

function setPlaying(on) {
  S.playing = on;
  document.getElementById("play").textContent = on ? "Pause" : "Play";
}

document.getElementById("play").addEventListener("click", () => {
  if (!S.playing && S.frames.length && S.replayT >= S.frames[S.frames.length - 1].t) S.replayT = S.frames[0].t;
  setPlaying(!S.playing);
});
document.getElementById("slider").addEventListener("input", (e) => {
  S.replayT = Number(e.target.value); S.dirty = true;
});
document.getElementById("speed").addEventListener("change", (e) => { S.speed = Number(e.target.value); });

connect();
requestAnimationFrame(tick);
