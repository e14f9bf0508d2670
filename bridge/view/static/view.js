// tb3-bridge live view: one WebSocket to the bridge, one canvas. No libraries, no network
// beyond the page's own server. window.tb3view holds the page's state (the tests read it).
"use strict";

const $ = (id) => document.getElementById(id);
const canvas = $("map");
const ctx = canvas.getContext("2d");
const ROBOT_RADIUS_M = 0.105; // TurtleBot3 Burger footprint
const CHI2_95_2D = 5.991; // 95 % of a 2-D Gaussian lies inside this Mahalanobis² (χ², 2 dof)
const TELEOP_PERIOD_MS = 100; // well inside the bridge's 0.5 s velocity deadman
const TELEOP_LINEAR = 0.15; // m/s (Burger's limit: 0.22)
const TELEOP_ANGULAR = 1.0; // rad/s
const LIDAR_SILENT_S = 1.0;
const MIN_FRAME_MS = 50;
const TRAIL = 3000; // estimates kept for the path drawn behind the robot (10 min at 5 Hz)

const S = (window.tb3view = {
  connected: false, mode: null, teleop: false, hello: null, map: null, mapImage: null,
  mapDrawn: false, robots: {}, robotList: [], selected: null, frames: 0, dirty: true,
  view: { cx: 0, cy: 0, scale: 40 }, fitted: false, follow: true, posing: false,
  sent: [], refused: [], viewStats: null, replay: null, markers: {}, held: new Set(),
  lastDrive: null,
});

// ---- geometry ---------------------------------------------------------------------------
function size() { return { w: canvas.clientWidth, h: canvas.clientHeight }; }
function worldToScreen(x, y) {
  const { w, h } = size(), v = S.view;
  return { x: w / 2 + (x - v.cx) * v.scale, y: h / 2 - (y - v.cy) * v.scale };
}
function screenToWorld(px, py) {
  const { w, h } = size(), v = S.view;
  return { x: v.cx + (px - w / 2) / v.scale, y: v.cy - (py - h / 2) / v.scale };
}
S.worldToScreen = worldToScreen;
S.screenToWorld = screenToWorld;
const wrap = (a) => Math.atan2(Math.sin(a), Math.cos(a));
const deg = (a) => (a * 180) / Math.PI;
const fmt = (v, d = 2) => (v === null || v === undefined || !isFinite(v) ? "–" : v.toFixed(d));
const now = () => performance.now() / 1000;

function robot(ns) {
  if (!S.robots[ns]) {
    S.robots[ns] = { ns, pose: null, poses: [], trail: [], scan: null, particles: null, status: null,
      truth: null, truths: [], odom: null, poseTimes: [], scanTimes: [], lastScanAt: 0 };
  }
  return S.robots[ns];
}

// ---- data in ----------------------------------------------------------------------------
function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  S.ws = ws;
  ws.onopen = () => { S.connected = true; conn(); };
  ws.onclose = () => {
    S.connected = false; conn();
    setTimeout(connect, 1000);
  };
  ws.onmessage = (ev) => {
    let msg;
    try { msg = JSON.parse(ev.data); } catch (e) { return; }
    try { handle(msg); } catch (e) { console.error("tb3view: bad message", msg.t, e); }
    S.dirty = true;
  };
}

function conn() {
  const el = $("conn");
  el.textContent = S.connected ? "live" : "disconnected, retrying…";
  el.className = "conn " + (S.connected ? "on" : "off");
}

function handle(msg) {
  const d = msg.d;
  switch (msg.t) {
    case "hello": return hello(msg);
    case "robots": return setRobots(msg.robots);
    case "view": S.viewStats = d; if (d.replay) S.replay = d.replay; return;
    case "refused": S.refused.push(d); note(d, true); return;
  }
  if (!msg.ns || typeof d !== "object" || d === null) return;
  const r = robot(msg.ns), t = now();
  switch (msg.t) {
    case "pose":
      r.pose = d; r.poses.push(d); if (r.poses.length > 20) r.poses.shift();
      if (d.x !== null && d.y !== null) { r.trail.push([d.x, d.y]); if (r.trail.length > TRAIL) r.trail.shift(); }
      r.poseTimes.push(t); trim(r.poseTimes, t);
      break;
    case "scan":
      r.scan = d; r.lastScanAt = t; r.scanTimes.push(t); trim(r.scanTimes, t);
      break;
    case "particles": r.particles = d; break;
    case "status": r.status = d; break;
    case "odom": r.odom = d; break;
    case "truth":
      r.truth = d; r.truths.push(d);
      while (r.truths.length > 100) r.truths.shift();
      break;
  }
}

function trim(times, t) { while (times.length && t - times[0] > 3) times.shift(); }
function rate(times) {
  if (times.length < 2 || now() - times[times.length - 1] > 2) return 0;
  return (times.length - 1) / (times[times.length - 1] - times[0]);
}

function hello(msg) {
  S.hello = msg; S.mode = msg.mode; S.teleop = !!msg.teleop; S.replay = msg.replay;
  $("mode").textContent = msg.mode;
  document.body.classList.toggle("sim", msg.mode === "sim");
  $("teleop").hidden = !S.teleop;
  $("teleop-off").hidden = S.teleop;
  $("replaybox").hidden = msg.mode !== "replay";
  if (msg.mode === "replay") $("teleop-off").textContent = "A replay has no robot to drive.";
  if (msg.map && (!S.map || S.map.source !== msg.map.source)) {
    S.map = msg.map;
    const img = new Image();
    img.onload = () => { S.mapImage = img; S.dirty = true; if (!S.fitted) fitMap(); };
    img.src = "/map.png?" + encodeURIComponent(msg.map.source || "map");
  }
  setRobots(msg.robots || []);
}

function setRobots(list) {
  S.robotList = list.slice();
  const sel = $("robot");
  if (!list.length) {
    sel.innerHTML = '<option value="">waiting for a bridge…</option>';
    S.selected = null;
    return;
  }
  if (!list.includes(S.selected)) S.selected = list[0];
  sel.innerHTML = "";
  for (const ns of list) {
    const o = document.createElement("option");
    o.value = o.textContent = ns;
    sel.appendChild(o);
  }
  sel.value = S.selected;
}

// ---- commands out -----------------------------------------------------------------------
function send(doc) {
  if (!S.ws || S.ws.readyState !== WebSocket.OPEN) { note("not connected", true); return false; }
  S.ws.send(JSON.stringify(doc));
  S.sent.push(doc);
  if (S.sent.length > 200) S.sent.shift();
  return true;
}

function note(text, bad) {
  const el = $("cmdnote");
  el.textContent = text;
  el.className = "note" + (bad ? " err" : "");
}

function sendPose(x, y, yaw) {
  if (!S.selected) return note("no robot yet", true);
  if (send({ t: "initialpose", ns: S.selected, x, y, yaw }))
    note(`initial pose sent: (${x.toFixed(2)}, ${y.toFixed(2)}, ${deg(yaw).toFixed(0)}°)`);
}

function drive() {
  const h = S.held;
  const lin = TELEOP_LINEAR * ((h.has("up") ? 1 : 0) - (h.has("down") ? 1 : 0));
  const ang = TELEOP_ANGULAR * ((h.has("left") ? 1 : 0) - (h.has("right") ? 1 : 0));
  return { lin, ang };
}

function teleopTick() {
  if (!S.teleop || !S.selected || !S.held.size) return;
  const { lin, ang } = drive();
  send({ t: "cmd_vel", ns: S.selected, linear: lin, angular: ang });
  S.lastDrive = { lin, ang };
  $("drive").textContent = `driving ${lin.toFixed(2)} m/s, ${ang.toFixed(2)} rad/s`;
}

function stopDriving() {
  const was = S.held.size > 0 || (S.lastDrive && (S.lastDrive.lin || S.lastDrive.ang));
  S.held.clear();
  document.querySelectorAll(".pad button").forEach((b) => b.classList.remove("held"));
  if (S.teleop && S.selected && was) {
    send({ t: "cmd_vel", ns: S.selected, linear: 0, angular: 0 });
    S.lastDrive = { lin: 0, ang: 0 };
    $("drive").textContent = "stopped";
  }
}

function press(key) {
  if (!S.teleop) return;
  if (key === "stop") return stopDriving();
  if (!S.held.has(key)) { S.held.add(key); teleopTick(); }
  document.querySelector(`.pad button[data-key="${key}"]`)?.classList.add("held");
}

function release(key) {
  if (!S.held.has(key)) return;
  S.held.delete(key);
  document.querySelector(`.pad button[data-key="${key}"]`)?.classList.remove("held");
  if (!S.held.size) stopDriving(); else teleopTick();
}

const KEYS = { ArrowUp: "up", KeyW: "up", ArrowDown: "down", KeyS: "down",
  ArrowLeft: "left", KeyA: "left", ArrowRight: "right", KeyD: "right", Space: "stop" };

function keyEvent(ev, down) {
  const key = KEYS[ev.code];
  if (!key || !S.teleop || ev.target.tagName === "SELECT") return;
  ev.preventDefault();
  if (down) press(key); else if (key !== "stop") release(key);
}

// ---- view: pan, zoom, follow, set pose --------------------------------------------------
function fitMap() {
  if (!S.map) return;
  const m = S.map, { w, h } = size(), k = m.known_cells || [0, 0, m.width, m.height];
  const mw = (k[2] - k[0]) * m.resolution, mh = (k[3] - k[1]) * m.resolution;
  S.view.cx = m.origin[0] + k[0] * m.resolution + mw / 2; // origin yaw: 0 on every shipped map
  S.view.cy = m.origin[1] + k[1] * m.resolution + mh / 2;
  S.view.scale = Math.max(1, 0.95 * Math.min(w / mw, h / mh));
  S.fitted = true;
  S.dirty = true;
}

let gesture = null;
canvas.addEventListener("pointerdown", (ev) => {
  canvas.setPointerCapture(ev.pointerId);
  const posing = S.posing || ev.shiftKey;
  gesture = { posing, x0: ev.offsetX, y0: ev.offsetY, x: ev.offsetX, y: ev.offsetY,
    cx: S.view.cx, cy: S.view.cy };
  canvas.classList.add(posing ? "posing" : "dragging");
});
canvas.addEventListener("pointermove", (ev) => {
  if (!gesture) return;
  gesture.x = ev.offsetX; gesture.y = ev.offsetY;
  if (!gesture.posing) {
    const dx = gesture.x - gesture.x0, dy = gesture.y - gesture.y0;
    if (Math.hypot(dx, dy) > 3 && S.follow) { S.follow = false; $("follow").checked = false; }
    S.view.cx = gesture.cx - dx / S.view.scale;
    S.view.cy = gesture.cy + dy / S.view.scale;
  }
  S.dirty = true;
});
function endGesture() {
  if (!gesture) return;
  const g = gesture;
  gesture = null;
  canvas.classList.remove("posing", "dragging");
  if (g.posing) {
    const p = screenToWorld(g.x0, g.y0), q = screenToWorld(g.x, g.y);
    const r = S.robots[S.selected];
    const yaw = Math.hypot(g.x - g.x0, g.y - g.y0) > 8 ? Math.atan2(q.y - p.y, q.x - p.x)
      : (r && r.pose ? r.pose.yaw : 0);
    sendPose(p.x, p.y, yaw);
    setPosing(false);
  }
  S.dirty = true;
}
canvas.addEventListener("pointerup", endGesture);
canvas.addEventListener("pointercancel", () => { gesture = null; S.dirty = true; });
canvas.addEventListener("wheel", (ev) => {
  ev.preventDefault();
  const before = screenToWorld(ev.offsetX, ev.offsetY);
  const k = Math.exp(-ev.deltaY * 0.0015);
  S.view.scale = Math.min(2000, Math.max(0.5, S.view.scale * k));
  const after = screenToWorld(ev.offsetX, ev.offsetY);
  if (!S.follow) { S.view.cx += before.x - after.x; S.view.cy += before.y - after.y; }
  S.dirty = true;
}, { passive: false });

function setPosing(on) {
  S.posing = on;
  $("setpose").classList.toggle("active", on);
  if (on) note("drag on the map: press at the position, drag towards the heading");
}

// ---- drawing ----------------------------------------------------------------------------
let lastDraw = 0;
function frame() {
  requestAnimationFrame(frame);
  const dpr = window.devicePixelRatio || 1, { w, h } = size();
  if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(h * dpr)) {
    canvas.width = Math.round(w * dpr); canvas.height = Math.round(h * dpr);
    if (!S.fitted) fitMap();
    S.dirty = true;
  }
  const t = performance.now();
  if (!S.dirty || t - lastDraw < MIN_FRAME_MS) return; // ≤ 20 redraws a second: data comes at 5-10 Hz
  lastDraw = t;
  S.dirty = false;
  const sel = S.robots[S.selected];
  if (S.follow && sel && sel.pose) { S.view.cx = sel.pose.x; S.view.cy = sel.pose.y; }
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.fillStyle = "#e4e7ec";
  ctx.fillRect(0, 0, w, h);
  drawMap();
  drawGrid(w, h);
  for (const ns of S.robotList) {
    const r = S.robots[ns];
    if (!r) continue;
    const selected = ns === S.selected;
    drawTrail(r, selected);
    if (selected) { drawParticles(r); drawScan(r); }
    if (S.mode === "sim") drawTruth(r);
    drawEstimate(r, selected);
  }
  drawGesture();
  drawScaleBar(h);
  S.frames += 1;
  panel();
}

function drawMap() {
  if (!S.map || !S.mapImage) return;
  const m = S.map, o = worldToScreen(m.origin[0], m.origin[1]);
  ctx.save();
  ctx.translate(o.x, o.y);
  ctx.rotate(-m.origin[2]);
  const k = S.view.scale * m.resolution;
  ctx.scale(k, k);
  ctx.imageSmoothingEnabled = k < 1;
  ctx.drawImage(S.mapImage, 0, -m.height, m.width, m.height);
  ctx.restore();
  S.mapDrawn = true;
}

const STEPS = [0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100];
function gridStep(minPx) { return STEPS.find((s) => s * S.view.scale >= minPx) || 100; }

function drawGrid(w, h) {
  const step = gridStep(48), a = screenToWorld(0, h), b = screenToWorld(w, 0);
  ctx.lineWidth = 1;
  for (let x = Math.ceil(a.x / step) * step; x <= b.x; x += step) {
    const p = worldToScreen(x, 0);
    ctx.strokeStyle = Math.abs(x) < 1e-9 ? "rgba(37,99,235,.35)" : "rgba(80,90,110,.13)";
    ctx.beginPath(); ctx.moveTo(Math.round(p.x) + 0.5, 0); ctx.lineTo(Math.round(p.x) + 0.5, h); ctx.stroke();
  }
  for (let y = Math.ceil(a.y / step) * step; y <= b.y; y += step) {
    const p = worldToScreen(0, y);
    ctx.strokeStyle = Math.abs(y) < 1e-9 ? "rgba(37,99,235,.35)" : "rgba(80,90,110,.13)";
    ctx.beginPath(); ctx.moveTo(0, Math.round(p.y) + 0.5); ctx.lineTo(w, Math.round(p.y) + 0.5); ctx.stroke();
  }
  S.gridStep = step;
}

function drawScaleBar(h) {
  const step = gridStep(90), px = step * S.view.scale, x = 16, y = h - 22;
  ctx.fillStyle = "rgba(255,255,255,.88)";
  ctx.fillRect(x - 8, y - 20, px + 16 + 60, 32);
  ctx.strokeStyle = "#1f2733"; ctx.lineWidth = 2;
  ctx.beginPath(); ctx.moveTo(x, y - 5); ctx.lineTo(x, y); ctx.lineTo(x + px, y); ctx.lineTo(x + px, y - 5); ctx.stroke();
  ctx.fillStyle = "#1f2733"; ctx.font = "12px system-ui, sans-serif";
  ctx.fillText(step >= 1 ? `${step} m` : `${Math.round(step * 100)} cm`, x + px + 8, y);
  ctx.fillStyle = "#6b7482";
  ctx.fillText(`grid ${S.gridStep >= 1 ? S.gridStep + " m" : Math.round(S.gridStep * 100) + " cm"}`, x, y - 8);
}

function drawTrail(r, selected) {
  if (r.trail.length < 2) return;
  ctx.save();
  ctx.strokeStyle = selected ? "rgba(37,99,235,.45)" : "rgba(71,85,105,.35)";
  ctx.lineWidth = 2; ctx.lineJoin = "round";
  ctx.beginPath();
  r.trail.forEach(([x, y], i) => {
    const s = worldToScreen(x, y);
    if (i) ctx.lineTo(s.x, s.y); else ctx.moveTo(s.x, s.y);
  });
  ctx.stroke();
  ctx.restore();
}

function drawParticles(r) {
  const p = r.particles;
  if (!p || !Array.isArray(p.poses)) return;
  const ticks = S.view.scale > 120;
  ctx.fillStyle = "rgba(147,51,234,.55)";
  ctx.strokeStyle = "rgba(147,51,234,.45)";
  ctx.lineWidth = 1;
  for (const q of p.poses) {
    if (!q || q[0] === null) continue;
    const s = worldToScreen(q[0], q[1]);
    ctx.fillRect(s.x - 1.5, s.y - 1.5, 3, 3);
    if (ticks) {
      ctx.beginPath(); ctx.moveTo(s.x, s.y);
      ctx.lineTo(s.x + 7 * Math.cos(q[2]), s.y - 7 * Math.sin(q[2])); ctx.stroke();
    }
  }
}

function laserPose(r) {
  const st = r.status, lp = st && st.estimator && st.estimator.laser_pose;
  if (Array.isArray(lp) && lp.length === 3) return lp;
  if (S.hello && S.hello.laser) return [S.hello.laser.x, S.hello.laser.y, S.hello.laser.yaw];
  const offsets = (S.hello && S.hello.lidar_offsets) || {};
  return [st && st.model in offsets ? offsets[st.model] : 0, 0, 0];
}

function poseNear(r, stamp) {
  let best = r.pose;
  for (const p of r.poses) if (Math.abs(p.stamp - stamp) < Math.abs(best.stamp - stamp)) best = p;
  return best;
}

function drawScan(r) {
  const sc = r.scan;
  if (!sc || !r.pose || !Array.isArray(sc.ranges)) return;
  const mid = sc.stamp + (sc.scan_time || 0) / 2;
  const p = poseNear(r, mid), lp = laserPose(r);
  const c = Math.cos(p.yaw), s = Math.sin(p.yaw);
  const lx = p.x + lp[0] * c - lp[1] * s, ly = p.y + lp[0] * s + lp[1] * c, lth = p.yaw + lp[2];
  ctx.fillStyle = "rgba(220,38,38,.85)";
  const n = sc.ranges.length, rmin = sc.range_min || 0, rmax = sc.range_max || Infinity;
  for (let i = 0; i < n; i++) {
    const d = sc.ranges[i];
    if (d === null || !(d > rmin && d < rmax)) continue;
    const a = lth + sc.angle_min + i * sc.angle_increment;
    const q = worldToScreen(lx + d * Math.cos(a), ly + d * Math.sin(a));
    ctx.fillRect(q.x - 1.5, q.y - 1.5, 3, 3);
  }
}

function truthAt(r, stamp) {
  const t = r.truths;
  if (!t.length) return null;
  for (let i = t.length - 1; i > 0; i--) {
    if (t[i - 1].stamp <= stamp && stamp <= t[i].stamp) {
      const k = (stamp - t[i - 1].stamp) / Math.max(1e-9, t[i].stamp - t[i - 1].stamp);
      return { x: t[i - 1].x + k * (t[i].x - t[i - 1].x), y: t[i - 1].y + k * (t[i].y - t[i - 1].y),
        yaw: t[i - 1].yaw + k * wrap(t[i].yaw - t[i - 1].yaw) };
    }
  }
  return null;
}

function robotShape(x, y, yaw, fill, stroke, dash) {
  const s = worldToScreen(x, y), rad = Math.max(6, ROBOT_RADIUS_M * S.view.scale);
  ctx.save();
  ctx.setLineDash(dash || []);
  ctx.lineWidth = 2;
  ctx.strokeStyle = stroke;
  ctx.fillStyle = fill;
  ctx.beginPath(); ctx.arc(s.x, s.y, rad, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
  ctx.setLineDash([]);
  ctx.beginPath(); ctx.moveTo(s.x, s.y);
  ctx.lineTo(s.x + rad * 1.8 * Math.cos(yaw), s.y - rad * 1.8 * Math.sin(yaw)); ctx.stroke();
  ctx.restore();
  return s;
}

function drawTruth(r) {
  if (!r.truth) return;
  robotShape(r.truth.x, r.truth.y, r.truth.yaw, "rgba(22,163,74,.12)", "#16a34a", [4, 3]);
}

function lidarDown(r) {
  const st = r.status, src = st && st.estimator && st.estimator.pose_source;
  return src === "odometry" || (r.pose && r.poseTimes.length > 1 && now() - r.lastScanAt > LIDAR_SILENT_S
    && now() - r.poseTimes[r.poseTimes.length - 1] < LIDAR_SILENT_S);
}

function drawEstimate(r, selected) {
  const p = r.pose;
  if (!p || p.x === null) return;
  const odo = lidarDown(r);
  const color = odo ? "#ea580c" : "#2563eb";
  const c = p.covariance || [];
  const xx = c[0] || 0, xy = c[1] || 0, yy = c[7] || 0, tt = c[35] || 0;
  const s = worldToScreen(p.x, p.y);
  const a = (xx + yy) / 2, b = Math.sqrt(((xx - yy) / 2) ** 2 + xy * xy);
  const k = Math.sqrt(CHI2_95_2D) * S.view.scale;
  const r1 = k * Math.sqrt(Math.max(0, a + b)), r2 = k * Math.sqrt(Math.max(0, a - b));
  const ang = 0.5 * Math.atan2(2 * xy, xx - yy);
  ctx.save();
  ctx.fillStyle = odo ? "rgba(234,88,12,.12)" : "rgba(37,99,235,.12)";
  ctx.strokeStyle = color; ctx.lineWidth = 1.5;
  ctx.beginPath(); ctx.ellipse(s.x, s.y, Math.max(r1, 1), Math.max(r2, 1), -ang, 0, 2 * Math.PI);
  ctx.fill(); ctx.stroke();
  const sd = Math.min(Math.PI, 2 * Math.sqrt(tt)), rad = Math.max(16, 0.4 * S.view.scale);
  ctx.beginPath(); ctx.moveTo(s.x, s.y);
  ctx.arc(s.x, s.y, rad, -p.yaw - sd, -p.yaw + sd); ctx.closePath();
  ctx.fillStyle = odo ? "rgba(234,88,12,.18)" : "rgba(37,99,235,.18)"; ctx.fill();
  ctx.restore();
  const m = robotShape(p.x, p.y, p.yaw, odo ? "rgba(234,88,12,.55)" : "rgba(37,99,235,.55)", color);
  S.markers[r.ns] = { x: m.x, y: m.y, wx: p.x, wy: p.y, yaw: p.yaw, odometry: odo };
  if (S.robotList.length > 1) {
    ctx.fillStyle = "#1f2733"; ctx.font = (selected ? "600 " : "") + "12px system-ui, sans-serif";
    ctx.fillText(r.ns, m.x + 12, m.y - 12);
  }
}

function drawGesture() {
  if (!gesture || !gesture.posing) return;
  ctx.save();
  ctx.strokeStyle = "#16a34a"; ctx.fillStyle = "#16a34a"; ctx.lineWidth = 3;
  ctx.beginPath(); ctx.arc(gesture.x0, gesture.y0, 6, 0, 2 * Math.PI); ctx.fill();
  ctx.beginPath(); ctx.moveTo(gesture.x0, gesture.y0); ctx.lineTo(gesture.x, gesture.y); ctx.stroke();
  ctx.restore();
}

// ---- side panel -------------------------------------------------------------------------
let lastPanel = 0;
function panel() {
  const t = now();
  if (t - lastPanel < 0.2) return;
  lastPanel = t;
  const r = S.robots[S.selected];
  $("banner").hidden = true;
  if (!r) return;
  const p = r.pose, st = r.status;
  if (p) {
    const c = p.covariance || [];
    $("est").textContent = `(${fmt(p.x)}, ${fmt(p.y)}) m, ${fmt(deg(p.yaw), 0)}°`;
    $("sigma").textContent = `${fmt(Math.sqrt(c[0]) * 100, 1)} / ${fmt(Math.sqrt(c[7]) * 100, 1)} cm / ${fmt(deg(Math.sqrt(c[35])), 1)}°`;
  }
  const odo = lidarDown(r);
  $("source").innerHTML = odo ? '<span class="warn">odometry only (lidar down)</span>'
    : ((st && st.estimator && st.estimator.pose_source) || "–");
  if (odo) { $("banner").hidden = false; $("banner").textContent = "lidar down: the pose comes from odometry alone"; }
  if (r.truth) {
    $("truth").textContent = `(${fmt(r.truth.x)}, ${fmt(r.truth.y)}) m, ${fmt(deg(r.truth.yaw), 0)}°`;
    const tr = p && truthAt(r, p.stamp);
    if (tr) {
      S.error = { position_m: Math.hypot(p.x - tr.x, p.y - tr.y), yaw_rad: Math.abs(wrap(p.yaw - tr.yaw)) };
      $("error").textContent = `${fmt(S.error.position_m * 100, 1)} cm, ${fmt(deg(S.error.yaw_rad), 1)}°`;
    }
  }
  $("rate").textContent = `pose ${fmt(rate(r.poseTimes), 1)} · scan ${fmt(rate(r.scanTimes), 1)} Hz`;
  health(st);
  viewStats();
  replayPanel();
}

function health(st) {
  if (!st) return;
  if (!Object.keys(st.devices || {}).length) {
    $("devices").innerHTML = `<tr><td class="note">no devices (${esc(String(st.command || S.mode))})</td></tr>`;
  } else healthDevices(st);
  healthRest(st);
}

function healthDevices(st) {
  const rows = ['<tr><th>device</th><th>state</th><th>rate</th><th>restarts</th></tr>'];
  for (const [name, d] of Object.entries(st.devices || {})) {
    const ok = !!d.connected;
    rows.push(`<tr><td>${esc(name)}</td><td class="${ok ? "ok" : "bad"}">${ok ? "connected" : "DOWN"}</td>` +
      `<td>${fmt(d.rate_hz, 1)} Hz</td><td>${d.restarts ?? 0}</td></tr>`);
    const err = d.last_error || d.last_failure;
    if (err) rows.push(`<tr><td colspan="4" class="err">${esc(String(err))}</td></tr>`);
  }
  $("devices").innerHTML = rows.join("");
}

function healthRest(st) {
  const lat = (st.pose && st.pose.latency_ms) || {};
  $("latency").textContent = `${fmt(lat.p50, 0)} / ${fmt(lat.p99, 0)} ms`;
  const e = st.estimator || {};
  $("filter").textContent = `${e.particles ?? "–"} · ${fmt(e.ess, 0)}` + (e.initializations !== undefined ? ` · ${e.initializations} init` : "");
  const inb = (st.zenoh && st.zenoh.inbound) || {};
  const parts = [];
  for (const [src, c] of Object.entries(inb)) {
    const rej = Object.values(c.rejected || {}).reduce((a, b) => a + b, 0);
    parts.push(`${esc(src)} ${c.accepted}✓${rej ? ` <span class="bad">${rej}✗</span>` : ""}`);
  }
  $("inbound").innerHTML = parts.join(" · ") || "none yet";
  const last = Object.entries(inb).map(([s, c]) => c.last_error && `${s}: ${c.last_error}`).filter(Boolean);
  if (last.length && !$("cmdnote").textContent) note(last[last.length - 1], true);
}

function viewStats() {
  const v = S.viewStats;
  if (!v) return;
  $("viewstats").textContent = `${v.clients.length} browser${v.clients.length === 1 ? "" : "s"}, ${v.dropped} dropped`;
}

function replayPanel() {
  const r = S.replay;
  if (!r) return;
  $("play").textContent = r.paused ? "Play" : "Pause";
  const sel = $("speed");
  if (document.activeElement !== sel && r.speed !== null && Number(sel.value) !== r.speed) {
    if (![...sel.options].some((o) => Number(o.value) === r.speed)) {
      sel.add(new Option(`${r.speed}×`, String(r.speed)));
    }
    sel.value = String(r.speed);
  }
  $("replaystate").textContent = `scan ${r.done} / ${r.total} · log ${fmt(r.log_s, 1)} s · ${r.speed}×` +
    (r.finished ? " · finished" : r.paused ? " · paused" : "");
}

function esc(s) {
  return s.replace(/[&<>"]/g, (ch) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" }[ch]));
}

// ---- wiring -----------------------------------------------------------------------------
$("robot").addEventListener("change", (ev) => { stopDriving(); S.selected = ev.target.value; S.dirty = true; });
$("follow").addEventListener("change", (ev) => { S.follow = ev.target.checked; S.dirty = true; });
$("fit").addEventListener("click", () => { S.follow = false; $("follow").checked = false; fitMap(); });
$("setpose").addEventListener("click", () => setPosing(!S.posing));
$("global").addEventListener("click", () => {
  if (S.selected && send({ t: "global", ns: S.selected })) note("global localization sent");
});
$("play").addEventListener("click", () => send({ t: "replay", action: S.replay && S.replay.paused ? "play" : "pause" }));
$("step").addEventListener("click", () => send({ t: "replay", action: "step" }));
$("speed").addEventListener("change", (ev) => send({ t: "replay", action: "speed", speed: Number(ev.target.value) }));
document.querySelectorAll(".pad button").forEach((b) => {
  const key = b.dataset.key;
  b.addEventListener("pointerdown", (ev) => { ev.preventDefault(); press(key); });
  for (const up of ["pointerup", "pointerleave", "pointercancel"]) b.addEventListener(up, () => release(key));
});
window.addEventListener("keydown", (ev) => { if (!ev.repeat) keyEvent(ev, true); else if (KEYS[ev.code] && S.teleop) ev.preventDefault(); });
window.addEventListener("keyup", (ev) => keyEvent(ev, false));
window.addEventListener("blur", stopDriving);
document.addEventListener("visibilitychange", () => { if (document.hidden) stopDriving(); });
window.addEventListener("resize", () => { S.dirty = true; });
setInterval(teleopTick, TELEOP_PERIOD_MS);
setInterval(() => { S.dirty = true; }, 250); // the panel's rates and "lidar down" age with time
conn();
connect();
requestAnimationFrame(frame);
