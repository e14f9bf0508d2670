// tb3-bridge live view: the canvas layers (map, grid, scale, path, particles, scan, poses).
// Plain functions over the state of view.js (window.tb3view), called from its frame().
"use strict";

const ROBOT_RADIUS_M = 0.105; // TurtleBot3 Burger footprint
const CHI2_95_2D = 5.991; // 95 % of a 2-D Gaussian lies inside this Mahalanobis² (χ², 2 dof)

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
