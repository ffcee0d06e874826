// A stand-in base station for working on the dashboard without building the
// Rust workspace: serves web/ and a fake API with the same JSON shapes (one
// robot mowing a field, alarms turning into reconstructed targets), plus SSE.
// Run: node tests/browser/mock-server.mjs [port]   (operator/pw, viewer/viewer)
// Not used by the acceptance test, which runs against the real demo.
import http from 'node:http';
import fs from 'node:fs';
import path from 'node:path';
import zlib from 'node:zlib';
import crypto from 'node:crypto';
import { fileURLToPath } from 'node:url';

const here = path.dirname(fileURLToPath(import.meta.url));
const web = path.resolve(here, '../../web');
const port = Number(process.argv[2] || process.env.PORT || 8099);
const ACCOUNTS = { operator: { password: 'pw', role: 'operator' }, viewer: { password: 'viewer', role: 'viewer' } };
const sessions = new Map();
const clients = new Set();
const audit = [];
const start = Date.now();
const origin = { lat: 40.1863, lon: -8.4129 };

const robot = { robot_id: 'husky-1', online: true, first_seen_ms: start, last_seen_ms: start, telemetry: null, track: [] };
const coverage = new Set();
const hidden = [
  [-5.5, -3.0, 'compact'],
  [-2.5, 0.2, 'elongated'],
  [0.5, 3.0, 'loop_or_wire'],
  [3.5, 0.0, 'clutter'],
];
const targets = new Map();
let alarmId = 0;

function send(ev) {
  const line = `data: ${JSON.stringify(ev)}\n\n`;
  for (const c of clients) c.write(line);
}
function now() {
  return Date.now();
}

// Lawn-mower path over the demo field: rows 1 m apart, 0.25 m/s (x20).
function poseAt(t) {
  const speed = 0.25 * 20;
  const rowLen = 14;
  const d = (t * speed) % (rowLen * 10);
  const row = Math.floor(d / rowLen);
  const along = d - row * rowLen;
  const east = row % 2 === 0;
  return { x: east ? -7 + along : 7 - along, y: -4.5 + row, yaw: east ? 0 : Math.PI };
}

function tick() {
  const t = (now() - start) / 1000;
  const p = poseAt(t);
  const m = 6367000;
  const tel = {
    t_s: t,
    x_m: p.x,
    y_m: p.y,
    yaw_rad: p.yaw,
    lat_deg: origin.lat + (p.y / m) * (180 / Math.PI),
    lon_deg: origin.lon + (p.x / (6388000 * Math.cos((origin.lat * Math.PI) / 180))) * (180 / Math.PI),
    speed_mps: 0.25,
    mode: 'search',
    progress: Math.min(1, t / 28),
    coverage_fraction: Math.min(1, coverage.size / 60000),
    area_covered_m2: coverage.size * 0.0025,
    mission_id: 1,
    head_height_m: 0.1,
    head_contacts: 0,
    alarms_raised: alarmId,
    stop_reason: null,
  };
  robot.telemetry = tel;
  robot.last_seen_ms = now();
  robot.track.push([p.x, p.y]);
  if (robot.track.length > 2000) robot.track.shift();
  for (let dy = -0.45; dy <= 0.45; dy += 0.05) for (let dx = -0.3; dx <= 0.3; dx += 0.05) coverage.add(`${Math.floor((p.x + dx) / 0.05)},${Math.floor((p.y + dy) / 0.05)}`);
  send({ type: 'telemetry', robot_id: robot.robot_id, telemetry: tel });
  for (const [hx, hy, cls] of hidden) {
    if (Math.hypot(hx - p.x, hy - p.y) < 0.6 && ![...targets.values()].some((x) => Math.hypot(x.x_m - hx, x.y_m - hy) < 0.5)) {
      const id = targets.size + 1;
      alarmId += 1;
      const tgt = { target_id: id, x_m: hx + 0.03, y_m: hy - 0.02, state: 'new', class: null, decision: null, decisions: [], alarms: [], cls, recon: null, created: now() };
      tgt.alarms.push({ robot_id: robot.robot_id, alarm_id: alarmId, x_m: hx, y_m: hy, strength: 0.8, t_s: t, target_id: id });
      targets.set(id, tgt);
      send({ type: 'alarm', robot_id: robot.robot_id, alarm_id: alarmId, target_id: id, x_m: hx, y_m: hy, strength: 0.8 });
      setTimeout(() => {
        tgt.state = 'scanning';
        send({ type: 'scan', robot_id: robot.robot_id, alarm_id: tgt.alarms[0].alarm_id, target_id: id, state: 'scanning', fraction: 0.1 });
      }, 500);
      setTimeout(() => reconstruct(tgt), 2500);
    }
  }
}

function outlineOf(t) {
  const ring = [];
  const [a, b] = t.cls === 'elongated' ? [0.16, 0.03] : [0.12, 0.12];
  for (let k = 0; k < 24; k++) {
    const th = (k / 24) * 2 * Math.PI;
    ring.push([t.x_m + a * Math.cos(th), t.y_m + b * Math.sin(th)]);
  }
  ring.push(ring[0]);
  const poly = [ring];
  if (t.cls === 'loop_or_wire') poly.push(ring.map(([x, y]) => [t.x_m + (x - t.x_m) * 0.6, t.y_m + (y - t.y_m) * 0.6]));
  return [poly];
}

function reconstruct(t) {
  const outline = outlineOf(t);
  t.recon = {
    class: t.cls,
    confidence: 0.81,
    reason: `mock: looks ${t.cls}`,
    features: { area_m2: 0.0123, length_m: 0.32, width_m: 0.05, orientation_deg: 12.5, holes: t.cls === 'loop_or_wire' ? 1 : 0, parts: 1, elongation: 6.4, skeleton_branches: 1, skeleton_ends: 2, skeleton_length_m: 0.3, mean_width_m: 0.04, fill: 0.7 },
    depth_m: 0.08,
    method: 'wiener',
    shape: { type: 'MultiPolygon', coordinates: outline },
  };
  t.state = 'reconstructed';
  t.class = t.cls;
  send({ type: 'reconstruction', target_id: t.target_id, class: t.cls, confidence: 0.81 });
  send({ type: 'target', target_id: t.target_id, state: 'reconstructed' });
}

function shapeOf(t) {
  if (!t.recon) return null;
  const f = t.recon.features;
  return { class: t.recon.class, confidence: t.recon.confidence, reason: t.recon.reason, area_m2: f.area_m2, length_m: f.length_m, width_m: f.width_m, orientation_deg: f.orientation_deg, holes: f.holes, parts: f.parts, depth_m: t.recon.depth_m, outline: t.recon.shape.coordinates };
}

// A small grey-scale PNG: three 48x48 panels side by side.
const crcTable = Array.from({ length: 256 }, (_, n) => {
  let c = n;
  for (let k = 0; k < 8; k++) c = c & 1 ? 0xedb88320 ^ (c >>> 1) : c >>> 1;
  return c >>> 0;
});
function crc32(buf) {
  let c = 0xffffffff;
  for (const b of buf) c = crcTable[(c ^ b) & 0xff] ^ (c >>> 8);
  return (c ^ 0xffffffff) >>> 0;
}
function chunk(type, data) {
  const len = Buffer.alloc(4);
  len.writeUInt32BE(data.length);
  const td = Buffer.concat([Buffer.from(type), data]);
  const crc = Buffer.alloc(4);
  crc.writeUInt32BE(crc32(td));
  return Buffer.concat([len, td, crc]);
}
function png() {
  const w = 144;
  const h = 48;
  const raw = Buffer.alloc((w + 1) * h);
  for (let y = 0; y < h; y++) {
    raw[y * (w + 1)] = 0;
    for (let x = 0; x < w; x++) {
      const px = x % 48;
      const r = Math.hypot(px - 24, y - 24);
      const panel = Math.floor(x / 48);
      raw[y * (w + 1) + 1 + x] = panel === 0 ? Math.max(0, 255 - r * 9) : panel === 1 ? (r < 10 ? 230 : 20) : Math.abs(r - 10) < 1 ? 255 : 0;
    }
  }
  const ihdr = Buffer.alloc(13);
  ihdr.writeUInt32BE(w, 0);
  ihdr.writeUInt32BE(h, 4);
  ihdr[8] = 8;
  ihdr[9] = 0;
  return Buffer.concat([Buffer.from([137, 80, 78, 71, 13, 10, 26, 10]), chunk('IHDR', ihdr), chunk('IDAT', zlib.deflateSync(raw)), chunk('IEND', Buffer.alloc(0))]);
}

function userOf(req) {
  const m = /demine_session=([^;]+)/.exec(req.headers.cookie || '');
  return m ? sessions.get(m[1]) : undefined;
}
function json(res, status, body, headers = {}) {
  res.writeHead(status, { 'Content-Type': 'application/json', ...headers });
  res.end(JSON.stringify(body));
}
async function bodyOf(req) {
  let s = '';
  for await (const c of req) s += c;
  try {
    return JSON.parse(s || '{}');
  } catch (_) {
    return null;
  }
}
function requireRole(req, res) {
  const u = userOf(req);
  if (!u) return json(res, 401, { error: 'log in first' }), null;
  if (u.role === 'viewer') return json(res, 403, { error: `${u.username} may not do this: needs the Operator role` }), null;
  return u;
}

const server = http.createServer(async (req, res) => {
  const url = new URL(req.url, 'http://x');
  const p = url.pathname;
  const files = { '/': ['index.html', 'text/html; charset=utf-8'], '/app.js': ['app.js', 'text/javascript; charset=utf-8'], '/style.css': ['style.css', 'text/css; charset=utf-8'] };
  if (req.method === 'GET' && files[p]) {
    res.writeHead(200, { 'Content-Type': files[p][1] });
    return res.end(fs.readFileSync(path.join(web, files[p][0])));
  }
  if (p === '/healthz') return json(res, 200, { status: 'ok', base_id: 'mock', schema_version: 1 });
  if (p === '/api/login' && req.method === 'POST') {
    const b = (await bodyOf(req)) || {};
    const a = ACCOUNTS[b.username];
    if (!a || a.password !== b.password) return json(res, 401, { error: 'wrong user name or password' });
    const token = crypto.randomBytes(16).toString('hex');
    sessions.set(token, { username: b.username, role: a.role });
    audit.unshift({ at_ms: now(), who: b.username, action: 'login', detail: '' });
    return json(res, 200, { username: b.username, role: a.role }, { 'Set-Cookie': `demine_session=${token}; HttpOnly; SameSite=Strict; Path=/` });
  }
  if (p === '/api/logout' && req.method === 'POST') return json(res, 200, { ok: true }, { 'Set-Cookie': 'demine_session=; Path=/; Max-Age=0' });
  if (p === '/api/me') {
    const u = userOf(req);
    return u ? json(res, 200, u) : json(res, 401, { error: 'not logged in' });
  }
  if (p === '/api/robots') {
    return json(res, 200, { robots: [{ ...robot, link: 'up', track: robot.track }] });
  }
  let m = /^\/api\/robots\/([^/]+)\/(pause|resume|abort)$/.exec(p);
  if (m && req.method === 'POST') {
    const u = requireRole(req, res);
    if (!u) return;
    audit.unshift({ at_ms: now(), who: u.username, action: 'command', detail: `robot ${m[1]} cmd 7: {"action":"${m[2]}"}` });
    setTimeout(() => send({ type: 'ack', robot_id: m[1], cmd_id: 7, accepted: true, detail: '' }), 300);
    return json(res, 200, { cmd_id: 7, robot_id: m[1] });
  }
  if (p === '/api/missions' && req.method === 'POST') {
    const u = requireRole(req, res);
    if (!u) return;
    const b = await bodyOf(req);
    if (!b || !Array.isArray(b.field) || b.field.length < 3) return json(res, 422, { error: 'field must be a polygon' });
    audit.unshift({ at_ms: now(), who: u.username, action: 'command', detail: `robot ${b.robot_id} cmd 8: {"action":"start_mission","vertices":${b.field.length}}` });
    return json(res, 200, { cmd_id: 8, mission_id: now() });
  }
  if (p === '/api/targets') {
    const list = [...targets.values()].map((t) => ({ target_id: t.target_id, x_m: t.x_m, y_m: t.y_m, state: t.state, class: t.class, decision: t.decision, confidence: t.recon ? t.recon.confidence : null, outline: t.recon ? t.recon.shape.coordinates : null }));
    return json(res, 200, { targets: list });
  }
  m = /^\/api\/targets\/(\d+)(\/image\.png|\/decision)?$/.exec(p);
  if (m) {
    const t = targets.get(Number(m[1]));
    if (!t) return json(res, 404, { error: 'target not found' });
    if (m[2] === '/image.png') {
      if (!t.recon) return json(res, 404, { error: 'reconstruction image not found' });
      res.writeHead(200, { 'Content-Type': 'image/png' });
      return res.end(png());
    }
    if (m[2] === '/decision' && req.method === 'POST') {
      const u = requireRole(req, res);
      if (!u) return;
      const b = (await bodyOf(req)) || {};
      if (!['avoid', 'ignore'].includes(b.decision)) return json(res, 422, { error: 'bad decision' });
      t.decision = b.decision;
      t.state = 'decided';
      t.decisions.push({ decision: b.decision, decided_by: u.username, note: b.note || '', decided_ms: now() });
      audit.unshift({ at_ms: now(), who: u.username, action: 'decision', detail: `target ${t.target_id}: ${b.decision}; note: ${b.note || ''}` });
      send({ type: 'decision', target_id: t.target_id, decision: b.decision, by: u.username });
      return json(res, 200, { target_id: t.target_id, decision: b.decision, decided_by: u.username });
    }
    const last = t.decisions[t.decisions.length - 1];
    return json(res, 200, {
      target_id: t.target_id,
      state: t.state,
      x_m: t.x_m,
      y_m: t.y_m,
      shape: shapeOf(t),
      reconstruction: t.recon,
      decision: t.decision,
      decided_by: last ? last.decided_by : null,
      decisions: t.decisions,
      alarms: t.alarms,
      links: { image: `/api/targets/${t.target_id}/image.png` },
    });
  }
  if (p === '/api/coverage') return json(res, 200, { cell_m: 0.05, cells: [...coverage].map((k) => k.split(',').map(Number)) });
  if (p === '/api/audit') return json(res, 200, { audit: audit.slice(0, 200) });
  if (p === '/api/events') {
    res.writeHead(200, { 'Content-Type': 'text/event-stream', 'Cache-Control': 'no-cache', Connection: 'keep-alive' });
    res.write(': hello\n\n');
    clients.add(res);
    req.on('close', () => clients.delete(res));
    return;
  }
  json(res, 404, { error: 'no such route' });
});

setInterval(tick, 200);
server.listen(port, '127.0.0.1', () => console.log(`mock base station on http://127.0.0.1:${port}/`));
