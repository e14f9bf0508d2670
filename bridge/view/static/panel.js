// tb3-bridge live view: the side panel (pose, error, devices, commands, the view, replay).
// Plain functions over the state of view.js (window.tb3view), called from its frame().
"use strict";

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
    // the reason it is down in red; a connected device's past trouble in grey
    if (err) rows.push(`<tr><td colspan="4" class="${ok ? "past" : "err"}">${ok ? "last: " : ""}${esc(String(err))}</td></tr>`);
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
