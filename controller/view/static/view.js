// The SPOTT page: draws what spott-view sends over its WebSocket (docs/view.md) and
// sends the user's goals (a click) and obstacles (a drag) back.
"use strict";

const WALL = [119, 119, 119], UNREACHED = [8, 8, 12], BLOCKED = [40, 40, 48];
const RAMP = [[48, 18, 59], [65, 69, 171], [42, 143, 190], [72, 200, 122], [222, 226, 58]];
const BEARINGS = 16;

// what the tests and the benchmark read (window.spott)
const stats = window.spott = {
  firstPaint: null, frames: 0, frameTimes: [], latencies: [], drawnPose: null,
  goal: null, steerReplies: [], fieldsDrawn: 0, errors: 0,
};

const world = document.getElementById("world");
const ctx = world.getContext("2d");
const st = {
  map: null, S: 5, wallLayer: null, sonarLayer: null, fieldLayer: null, fieldMsg: null,
  fields: {}, frame: null, planner: null, path: null, trajectory: [], goals: [],
  drag: null, dirty: true,
};

// -- decoding ---------------------------------------------------------------------------

function bytes(v) {
  const s = atob(v.b64), out = new Uint8Array(s.length);
  for (let i = 0; i < s.length; i++) out[i] = s.charCodeAt(i);
  return out;
}
function bits(v, n) {
  const b = bytes(v), out = new Uint8Array(n);
  for (let i = 0; i < n; i++) out[i] = (b[i >> 3] >> (7 - (i & 7))) & 1;
  return out;
}
function ramp(t) {
  t = Math.max(0, Math.min(1, t)) * (RAMP.length - 1);
  const i = Math.min(RAMP.length - 2, Math.floor(t)), f = t - i, a = RAMP[i], b = RAMP[i + 1];
  return [a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f, a[2] + (b[2] - a[2]) * f];
}
function layer(w, h, paint) {
  const c = document.createElement("canvas");
  c.width = w; c.height = h;
  const g = c.getContext("2d"), img = g.createImageData(w, h);
  paint(img.data);
  g.putImageData(img, 0, 0);
  return c;
}

// log V on a ramp from the least finite value (far) to 0 (the goal)
function fieldLayer(msg) {
  const [h, w] = msg.shape, lv = new Float32Array(bytes(msg.log_v).buffer);
  const blocked = bits(msg.blocked, h * w);
  let lo = 0;
  for (let i = 0; i < lv.length; i++) if (lv[i] > -1e30 && lv[i] < lo) lo = lv[i];
  return layer(w, h, d => {
    for (let i = 0; i < h * w; i++) {
      const c = blocked[i] ? BLOCKED : lv[i] <= -1e30 ? UNREACHED : ramp(lo < 0 ? 1 - lv[i] / lo : 1);
      d[4 * i] = c[0]; d[4 * i + 1] = c[1]; d[4 * i + 2] = c[2]; d[4 * i + 3] = 255;
    }
  });
}

function setMap(m) {
  const [h, w] = m.shape;
  st.map = m;
  st.S = Math.max(1, Math.floor(Math.min(1000 / w, 640 / h)));
  world.width = w * st.S; world.height = h * st.S;
  const wall = bits(m.blocked, h * w);
  st.wallLayer = layer(w, h, d => {
    for (let i = 0; i < h * w; i++) if (wall[i]) {
      d[4 * i] = WALL[0]; d[4 * i + 1] = WALL[1]; d[4 * i + 2] = WALL[2]; d[4 * i + 3] = 255;
    }
  });
}

function setSonarMap(m) {
  if (!m) return;
  const [h, w] = m.shape, q = new Int8Array(bytes(m.logodds).buffer), s = m.scale;
  st.sonarLayer = layer(w, h, d => {
    for (let i = 0; i < h * w; i++) {
      const l = q[i] * s;
      if (l > 0) { d[4 * i] = 255; d[4 * i + 1] = 60; d[4 * i + 2] = 40; d[4 * i + 3] = Math.min(230, 60 * l); }
      else if (l < 0) { d[4 * i] = 200; d[4 * i + 1] = 230; d[4 * i + 2] = 255; d[4 * i + 3] = Math.min(50, -12 * l); }
    }
  });
}

// -- geometry: world metres <-> canvas pixels --------------------------------------------

function toPx(x, y) {
  const m = st.map, [h] = m.shape, r = m.resolution;
  return [(x - m.origin[0]) / r * st.S, (h - (y - m.origin[1]) / r) * st.S];
}
function toWorld(px, py) {
  const m = st.map, [h] = m.shape, r = m.resolution;
  return [m.origin[0] + px / st.S * r, m.origin[1] + (h - py / st.S) * r];
}

// -- drawing ----------------------------------------------------------------------------

function line(pts, color, width, dash) {
  if (!pts || pts.length < 2) return;
  ctx.save();
  ctx.strokeStyle = color; ctx.lineWidth = width; ctx.setLineDash(dash || []);
  ctx.beginPath();
  pts.forEach((p, i) => { const [x, y] = toPx(p[0], p[1]); i ? ctx.lineTo(x, y) : ctx.moveTo(x, y); });
  ctx.stroke();
  ctx.restore();
}
function cross(x, y, color, size) {
  const [px, py] = toPx(x, y);
  ctx.strokeStyle = color; ctx.lineWidth = 3;
  ctx.beginPath();
  ctx.moveTo(px - size, py - size); ctx.lineTo(px + size, py + size);
  ctx.moveTo(px + size, py - size); ctx.lineTo(px - size, py + size);
  ctx.stroke();
}

function drawRobot(f) {
  const [x, y, th] = f.pose, [px, py] = toPx(x, y), r = f.radius / st.map.resolution * st.S;
  const rim = f.mount_radius;
  for (let i = 0; i < BEARINGS && f.sonar; i++) {            // the 16 sonar rays and echoes
    const a = th + f.bearings[i], range = f.sonar[i];
    const a0 = toPx(x + rim * Math.cos(a), y + rim * Math.sin(a));
    const a1 = toPx(x + (rim + range) * Math.cos(a), y + (rim + range) * Math.sin(a));
    ctx.strokeStyle = f.echoes[i] ? "rgba(255,90,70,0.9)" : "rgba(120,220,140,0.45)";
    ctx.lineWidth = 1;
    ctx.beginPath(); ctx.moveTo(a0[0], a0[1]); ctx.lineTo(a1[0], a1[1]); ctx.stroke();
    if (f.echoes[i]) { ctx.fillStyle = "#ff5a46"; ctx.fillRect(a1[0] - 2, a1[1] - 2, 4, 4); }
  }
  ctx.fillStyle = "rgba(250,250,255,0.85)"; ctx.strokeStyle = "#111"; ctx.lineWidth = 1.5;
  ctx.beginPath(); ctx.arc(px, py, r, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
  ctx.strokeStyle = "#d22"; ctx.lineWidth = 2.5;                // the heading
  ctx.beginPath(); ctx.moveTo(px, py); ctx.lineTo(px + 1.4 * r * Math.cos(th), py - 1.4 * r * Math.sin(th));
  ctx.stroke();
  stats.drawnPose = [x, y, th, px, py];
}

function draw() {
  if (!st.map) return;
  ctx.imageSmoothingEnabled = false;
  ctx.fillStyle = "#000"; ctx.fillRect(0, 0, world.width, world.height);
  const S = st.S;
  if (st.fieldLayer) {
    const f = st.fieldMsg, k = f.factor * S;
    ctx.drawImage(st.fieldLayer, f.origin[0] * S, f.origin[1] * S, f.shape[1] * k, f.shape[0] * k);
    ctx.strokeStyle = "rgba(102,204,255,0.6)"; ctx.lineWidth = 1;      // the window
    ctx.strokeRect(f.origin[0] * S, f.origin[1] * S, f.shape[1] * k, f.shape[0] * k);
  }
  ctx.drawImage(st.wallLayer, 0, 0, world.width, world.height);
  if (st.sonarLayer) ctx.drawImage(st.sonarLayer, 0, 0, world.width, world.height);
  const f = st.frame;
  if (f) {
    (f.obstacles || []).forEach(r => {                  // obstacles the user added
      const [x0, y0] = toPx(r[0], r[3]), [x1, y1] = toPx(r[2], r[1]);
      ctx.strokeStyle = "#f4f"; ctx.lineWidth = 2; ctx.strokeRect(x0, y0, x1 - x0, y1 - y0);
    });
  }
  line(st.trajectory.map(p => [p[1], p[2]]), "#ffa630", 2.5);
  if (st.path) line(st.path.points, "rgba(255,255,255,0.9)", 2, [6, 4]);
  const p = st.planner && st.planner.status;
  ((p && p.intermediate_goals) || []).forEach(g => cross(g.x, g.y, "#6cf", 6));
  if (f && f.command && f.command.goal && f.command.goal.name) cross(f.command.goal.x, f.command.goal.y, "#6cf", 8);
  if (f) { cross(f.goal[0], f.goal[1], "#3f3", 9); stats.goal = f.goal; }
  if (f && f.pose) drawRobot(f);
  if (st.drag) {
    const [a, b] = st.drag;
    ctx.strokeStyle = "#f4f"; ctx.setLineDash([4, 3]); ctx.strokeRect(a[0], a[1], b[0] - a[0], b[1] - a[1]);
    ctx.setLineDash([]);
  }
  if (stats.firstPaint === null) stats.firstPaint = performance.now();
}

function drawPyramid() {
  const box = document.getElementById("pyramid");
  const steering = st.frame && st.frame.command ? st.frame.command.level : null;
  Object.keys(st.fields).sort().forEach(k => {
    const f = st.fields[k];
    let el = document.getElementById("level" + k);
    if (!el) {
      el = document.createElement("div"); el.className = "level"; el.id = "level" + k;
      el.innerHTML = "<canvas></canvas><span></span>";
      box.appendChild(el);
    }
    const c = el.querySelector("canvas"), scale = 240 / (f.shape[1] * f.factor);
    c.width = Math.round(f.shape[1] * f.factor * scale); c.height = Math.round(f.shape[0] * f.factor * scale);
    const g = c.getContext("2d");
    g.imageSmoothingEnabled = false;
    g.drawImage(f.layer, 0, 0, c.width, c.height);
    el.classList.toggle("steers", String(steering) === k);
    el.querySelector("span").textContent =
      `level ${k} (x${f.factor})${f.converged ? " converged" : ""}${String(steering) === k ? " - steers" : ""}`;
  });
}

function text(id, s) { document.getElementById(id).textContent = s; }
function fmt(v, n) { return v === null || v === undefined ? "-" : Number(v).toFixed(n); }

function panel() {
  const f = st.frame, p = st.planner && st.planner.status;
  if (f) {
    text("rule", `${f.rule} (${f.action})`);
    const c = f.command;
    text("command", c ? `level ${c.level ?? "-"}${c.focus ? ", focus" : ""}${c.converged ? ", converged" : ""}` : "-");
    text("robot", f.pose ? `(${fmt(f.pose[0], 2)}, ${fmt(f.pose[1], 2)}) ${fmt(f.pose[2] * 180 / Math.PI, 0)} deg, ` +
      `${fmt(f.distance_m, 1)} m, ${f.collisions} collisions` : "no telemetry yet");
    text("goal", `(${fmt(f.goal[0], 2)}, ${fmt(f.goal[1], 2)})` + (c && c.goal && c.goal.name ? `, steering to ${c.goal.name}` : ""));
    const l = f.link;
    text("link", `telemetry ${l.telemetry_accepted} in, ${l.telemetry_rejected} rejected; ${l.commands} commands; ` +
      `planner ${l.planner_up ? "up" : "down"}, ${l.planner_resends} resends`);
  }
  if (p) {
    text("planner", `${p.rounds === null || p.rounds === undefined ? "" : "round " + p.rounds + ", "}` +
      `${p.sweeps} sweeps (${fmt(p.sweeps_per_second, 0)}/s), ${p.restarts} restarts` + (p.note ? `; ${p.note}` : ""));
    text("levels", (p.levels || []).map(l => `${l.level}${l.converged ? "\u2713" : "\u00b7"}`).join(" ") || "-");
  } else if (st.planner && st.planner.error) {
    text("planner", st.planner.error);
  }
  const lat = stats.latencies.slice(-20), ft = stats.frameTimes, now = performance.now();
  const recent = ft.filter(t => now - t < 2000).length / 2;
  text("latency", lat.length ? `${fmt(lat.reduce((a, b) => a + b, 0) / lat.length, 0)} ms behind the telemetry` : "-");
  text("rate", `${recent.toFixed(1)} frames/s`);
}

function loop() {
  if (st.dirty) {
    st.dirty = false;
    try { draw(); panel(); } catch (e) { stats.errors++; console.error(e); }
  }
  requestAnimationFrame(loop);
}

// -- the socket -------------------------------------------------------------------------

function onField(m) {
  m.layer = fieldLayer(m);
  st.fields[m.level] = m;
  stats.fieldsDrawn++;
  const steering = st.frame && st.frame.command ? st.frame.command.level : 0;
  if (m.level === (steering ?? 0)) { st.fieldMsg = m; st.fieldLayer = m.layer; }
  drawPyramid();
}

function onMessage(m) {
  switch (m.kind) {
    case "hello":
      if (m.map) setMap(m.map);
      st.trajectory = m.trajectory || [];
      setSonarMap(m.sonar_map);
      if (m.frame) st.frame = m.frame;
      if (m.planner) st.planner = m.planner;
      if (m.path) st.path = m.path;
      (m.fields || []).forEach(onField);
      break;
    case "frame":
      st.frame = m;
      if (m.pose) st.trajectory.push([m.t, ...m.pose]);
      stats.frames++;
      stats.frameTimes.push(performance.now());
      if (stats.frameTimes.length > 600) stats.frameTimes.shift();
      const sent = m.robot_unix || m.tele_unix;     // the robot's send time, else its arrival
      if (sent) {
        stats.latencies.push(Date.now() - sent * 1000);
        if (stats.latencies.length > 2000) stats.latencies.shift();
      }
      break;
    case "sonar_map": setSonarMap(m); break;
    case "planner": st.planner = m; break;
    case "field": onField(m); break;
    case "path": st.path = m; break;
    case "controller_lost": text("msg", "the controller is not answering"); break;
    case "steer_reply":
      stats.steerReplies.push(m);
      text("msg", m.ok ? "" : `refused: ${m.message}`);
      break;
  }
  st.dirty = true;
}

let ws = null, seq = 0;
function connect() {
  const token = new URLSearchParams(location.search).get("token");
  const url = `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws` +
    (token ? `?token=${encodeURIComponent(token)}` : "");
  ws = new WebSocket(url);
  ws.onopen = () => { text("conn", "live"); document.getElementById("conn").className = "up"; };
  ws.onmessage = e => onMessage(JSON.parse(e.data));
  ws.onclose = () => {
    text("conn", "reconnecting"); document.getElementById("conn").className = "";
    setTimeout(connect, 1000);
  };
}

function send(req) {
  if (ws && ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify({ ...req, seq: ++seq }));
}

// -- steering: a click sets the goal, a drag adds an obstacle ---------------------------

function at(e) {
  const r = world.getBoundingClientRect();
  return [(e.clientX - r.left) * world.width / r.width, (e.clientY - r.top) * world.height / r.height];
}
world.addEventListener("mousedown", e => { if (st.map) st.drag = [at(e), at(e)]; });
world.addEventListener("mousemove", e => { if (st.drag) { st.drag[1] = at(e); st.dirty = true; } });
world.addEventListener("mouseup", e => {
  if (!st.drag) return;
  const [a] = st.drag, b = at(e);
  st.drag = null; st.dirty = true;
  if (Math.hypot(b[0] - a[0], b[1] - a[1]) < 6) {
    const [x, y] = toWorld(b[0], b[1]);
    send({ type: "set_goal", x, y });
  } else {
    const [x0, y0] = toWorld(a[0], a[1]), [x1, y1] = toWorld(b[0], b[1]);
    send({ type: "add_obstacle", rect: [x0, y0, x1, y1] });
  }
});

connect();
requestAnimationFrame(loop);
