// tb3-bridge live view: one WebSocket to the bridge, one canvas. No libraries, no network
// beyond the page's own server. window.tb3view holds the page's state (the tests read it).
"use strict";

const $ = (id) => document.getElementById(id);
const canvas = $("map");
const ctx = canvas.getContext("2d");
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
  ws.onopen = () => { S.connected = S.everConnected = true; conn(); };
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
  el.textContent = S.connected ? "live" : S.everConnected ? "disconnected, retrying…" : "connecting…";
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
