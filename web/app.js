// The dashboard's behaviour: talks to the base station's JSON API and its
// server-sent events, draws the field map on a canvas, and fills the target,
// robot and audit panels. Plain browser JavaScript with no dependencies, so the
// base station can embed it and serve it offline.
'use strict';

(() => {
  // ---------------------------------------------------------------- state --
  const S = {
    me: null, // {username, role}
    robots: new Map(), // robot_id -> {robot_id, online, link, last_seen_ms, telemetry, track, ack}
    targets: new Map(), // target_id -> row of /api/targets
    coverage: { cell_m: 0.05, cells: [] },
    coveragePath: null,
    audit: [],
    selected: null, // target id
    detail: null, // /api/targets/{id}
    imageVersion: new Map(), // target id -> counter bumped on each reconstruction
    missions: {}, // robot_id -> field polygon sent from this browser
    draft: [], // field polygon being drawn or loaded
    drawing: false,
    photo: null, // {img, x0, x1, y0, y1}
    geo: null, // {x, y, lat, lon}: one telemetry fix for the local-frame -> WGS84 mapping
    view: { cx: 0, cy: 0, scale: 40 }, // centre (m) and pixels per metre
    userMoved: false,
    live: false,
  };

  const ROLE_RANK = { viewer: 0, operator: 1, admin: 2 };
  const KEEP_OUT_M = 0.3; // HRATC: a wheel within 0.3 m of a mine sets it off
  const POLL_MS = 4000;
  const COVERAGE_POLL_MS = 6000;
  const LS_USER = 'demine.user';
  const LS_PHOTO = 'demine.photo';
  const LS_MISSIONS = 'demine.missions';

  // HRATC judge colours as the convention: yellow = alarm not examined yet,
  // green = detected and reconstructed, blue = treated as a mine (keep out),
  // magenta = judged a false alarm (ignored), grey = cleared.
  const STATE_STYLE = {
    new: { color: '#f2c200', label: 'new alarm (not examined)' },
    scanning: { color: '#26a6e0', label: 'shape scan in progress' },
    reconstructed: { color: '#1f9d3a', label: 'reconstructed, awaiting decision' },
    avoid: { color: '#1d4ed8', label: 'decided: avoid (keep-out zone)' },
    ignore: { color: '#c2189a', label: 'decided: ignore (clutter)' },
    cleared: { color: '#8a8f98', label: 'cleared' },
  };
  const CLASS_LABEL = {
    elongated: 'elongated (strip, UXO-like)',
    compact: 'compact (mine-like)',
    loop_or_wire: 'loop or wire',
    clutter: 'clutter',
    none: 'not classified yet',
  };
  const ROBOT_COLORS = ['#e8590c', '#7048e8', '#0c8599', '#c92a2a', '#2b8a3e', '#5c940d'];

  const $ = (id) => document.getElementById(id);
  const el = (tag, attrs = {}, ...children) => {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs)) {
      if (v === undefined || v === null || v === false) continue;
      if (k === 'class') e.className = v;
      else if (k === 'text') e.textContent = v;
      else if (k.startsWith('on')) e.addEventListener(k.slice(2), v);
      else if (k === 'dataset') Object.assign(e.dataset, v);
      else e.setAttribute(k, v === true ? '' : v);
    }
    for (const c of children) if (c !== null && c !== undefined) e.append(c);
    return e;
  };
  const fmt = (v, digits = 2) => (typeof v === 'number' && Number.isFinite(v) ? v.toFixed(digits) : '—');
  const pct = (v) => (typeof v === 'number' && Number.isFinite(v) ? `${(v * 100).toFixed(1)} %` : '—');
  const two = (n) => String(n).padStart(2, '0');
  const timeOf = (ms) => {
    if (!ms) return '—';
    const d = new Date(ms);
    return `${two(d.getHours())}:${two(d.getMinutes())}:${two(d.getSeconds())}`;
  };
  const dateTimeOf = (ms) => {
    if (!ms) return '—';
    const d = new Date(ms);
    return `${d.getFullYear()}-${two(d.getMonth() + 1)}-${two(d.getDate())} ${timeOf(ms)}`;
  };
  const ago = (ms) => {
    if (!ms) return 'never';
    const s = Math.max(0, (Date.now() - ms) / 1000);
    if (s < 2) return 'just now';
    if (s < 120) return `${Math.round(s)} s ago`;
    if (s < 7200) return `${Math.round(s / 60)} min ago`;
    return timeOf(ms);
  };
  const canOperate = () => !!S.me && (ROLE_RANK[S.me.role] ?? 0) >= ROLE_RANK.operator;
  const targetStyleKey = (t) => (t.state === 'decided' ? (t.decision === 'ignore' ? 'ignore' : 'avoid') : t.state in STATE_STYLE ? t.state : 'new');

  // ------------------------------------------------------------------ API --
  class ApiError extends Error {
    constructor(status, message) {
      super(message);
      this.status = status;
    }
  }

  async function api(path, { method = 'GET', body } = {}) {
    const init = { method, credentials: 'same-origin', headers: {} };
    if (body !== undefined) {
      init.headers['Content-Type'] = 'application/json';
      init.body = JSON.stringify(body);
    }
    let res;
    try {
      res = await fetch(path, init);
    } catch (e) {
      linkLost();
      throw new ApiError(0, 'the base station does not answer');
    }
    const type = res.headers.get('content-type') || '';
    const data = type.includes('json') ? await res.json().catch(() => null) : null;
    if (!res.ok) {
      if (res.status === 401 && S.me && method !== 'GET') sessionLost();
      throw new ApiError(res.status, (data && data.error) || `${res.status} ${res.statusText}`);
    }
    return data;
  }

  let toastTimer = 0;
  function toast(message, kind = 'info') {
    const t = $('toast');
    t.textContent = message;
    t.dataset.kind = kind;
    t.hidden = false;
    clearTimeout(toastTimer);
    toastTimer = setTimeout(() => (t.hidden = true), kind === 'error' ? 7000 : 3500);
  }

  // ---------------------------------------------------------------- login --
  function showLogin(message) {
    $('login').hidden = false;
    const err = $('login-error');
    err.hidden = !message;
    err.textContent = message || '';
    setTimeout(() => $('login-user').focus(), 0);
  }

  function setUser(me) {
    S.me = me;
    if (me) {
      localStorage.setItem(LS_USER, me.username);
      $('login').hidden = true;
      $('whoami').textContent = `${me.username} (${me.role}${(ROLE_RANK[me.role] ?? 0) < ROLE_RANK.operator ? ', read-only' : ''})`;
      $('whoami').dataset.role = me.role;
      $('logout').hidden = false;
    } else {
      localStorage.removeItem(LS_USER);
      $('whoami').textContent = '';
      $('logout').hidden = true;
    }
    applyRole();
  }

  function sessionLost() {
    setUser(null);
    showLogin('Your session has ended (the base station may have restarted): log in again.');
  }

  // Operators' controls carry class op-only: a viewer sees them disabled with
  // a tooltip saying why.
  function applyRole() {
    const ok = canOperate();
    const why = S.me ? `Only operators can do this: you are logged in as ${S.me.username} (${S.me.role}).` : 'Log in as an operator to do this.';
    for (const b of document.querySelectorAll('.op-only')) {
      b.disabled = !ok || b.dataset.busy === '1' || b.dataset.blocked === '1';
      if (!ok) b.title = why;
      else if (b.dataset.tip) b.title = b.dataset.tip;
      else b.removeAttribute('title');
    }
    document.body.dataset.role = S.me ? S.me.role : 'none';
  }

  $('login-form').addEventListener('submit', async (ev) => {
    ev.preventDefault();
    const btn = $('login-submit');
    btn.disabled = true;
    try {
      const me = await api('/api/login', { method: 'POST', body: { username: $('login-user').value.trim(), password: $('login-pass').value } });
      $('login-pass').value = '';
      setUser(me);
      refreshAll();
    } catch (e) {
      showLogin(e.status === 401 ? 'Wrong user name or password.' : `Cannot log in: ${e.message}`);
    } finally {
      btn.disabled = false;
    }
  });

  $('logout').addEventListener('click', async () => {
    try {
      await api('/api/logout', { method: 'POST' });
    } catch (_) {
      /* the session may already be gone */
    }
    setUser(null);
    showLogin();
  });

  // ----------------------------------------------------------------- tabs --
  function showTab(name) {
    for (const b of document.querySelectorAll('.tabs [role=tab]')) b.setAttribute('aria-selected', String(b.dataset.tab === name));
    for (const p of document.querySelectorAll('.panel')) p.hidden = p.id !== `panel-${name}`;
    if (name === 'audit') loadAudit();
  }
  for (const b of document.querySelectorAll('.tabs [role=tab]')) b.addEventListener('click', () => showTab(b.dataset.tab));

  // ------------------------------------------------------------ geodesy --
  // The local frame is east/north metres around an origin; one telemetry fix
  // (x, y, lat, lon) pins it, and WGS84 radii of curvature scale it.
  function radii(latDeg) {
    const a = 6378137.0;
    const e2 = 6.69437999014e-3;
    const s = Math.sin((latDeg * Math.PI) / 180);
    const w = 1 - e2 * s * s;
    return { m: (a * (1 - e2)) / Math.pow(w, 1.5), n: a / Math.sqrt(w) };
  }
  function toLatLon(x, y) {
    const g = S.geo;
    if (!g) return null;
    const { m, n } = radii(g.lat);
    const lat = g.lat + (((y - g.y) / m) * 180) / Math.PI;
    const lon = g.lon + (((x - g.x) / (n * Math.cos((g.lat * Math.PI) / 180))) * 180) / Math.PI;
    return { lat, lon };
  }
  function fromLatLon(lat, lon) {
    const g = S.geo;
    if (!g) return null;
    const { m, n } = radii(g.lat);
    return {
      x: g.x + (((lon - g.lon) * Math.PI) / 180) * n * Math.cos((g.lat * Math.PI) / 180),
      y: g.y + (((lat - g.lat) * Math.PI) / 180) * m,
    };
  }
  function noteFix(t) {
    if (!t || !Number.isFinite(t.lat_deg) || !Number.isFinite(t.lon_deg) || !Number.isFinite(t.x_m)) return;
    if (t.lat_deg === 0 && t.lon_deg === 0) return;
    S.geo = { x: t.x_m, y: t.y_m, lat: t.lat_deg, lon: t.lon_deg };
  }

  // ----------------------------------------------------------- map view --
  const canvas = $('map');
  const ctx = canvas.getContext('2d');
  let dirty = false;
  const redraw = () => {
    if (!dirty) {
      dirty = true;
      requestAnimationFrame(draw);
    }
  };
  const size = () => ({ w: canvas.clientWidth, h: canvas.clientHeight });
  const toScreen = (x, y) => {
    const { w, h } = size();
    return [(x - S.view.cx) * S.view.scale + w / 2, h / 2 - (y - S.view.cy) * S.view.scale];
  };
  const toWorld = (sx, sy) => {
    const { w, h } = size();
    return [(sx - w / 2) / S.view.scale + S.view.cx, S.view.cy - (sy - h / 2) / S.view.scale];
  };
  // A canvas transform that maps world metres to CSS pixels (y up).
  const worldTransform = (dpr) => {
    const { w, h } = size();
    const k = S.view.scale * dpr;
    ctx.setTransform(k, 0, 0, -k, (w / 2 - S.view.cx * S.view.scale) * dpr, (h / 2 + S.view.cy * S.view.scale) * dpr);
  };

  function resize() {
    const dpr = window.devicePixelRatio || 1;
    const { w, h } = size();
    canvas.width = Math.max(1, Math.round(w * dpr));
    canvas.height = Math.max(1, Math.round(h * dpr));
    if (!S.userMoved) fit();
    redraw();
  }
  new ResizeObserver(resize).observe(canvas);

  function zoomAt(factor, sx, sy) {
    const [wx, wy] = toWorld(sx, sy);
    S.view.scale = Math.min(4000, Math.max(2, S.view.scale * factor));
    const [nx, ny] = toWorld(sx, sy);
    S.view.cx += wx - nx;
    S.view.cy += wy - ny;
    S.userMoved = true;
    redraw();
  }

  function bounds() {
    let b = null;
    const add = (x, y, pad = 0) => {
      if (!Number.isFinite(x) || !Number.isFinite(y)) return;
      if (!b) b = { x0: x - pad, x1: x + pad, y0: y - pad, y1: y + pad };
      else {
        b.x0 = Math.min(b.x0, x - pad);
        b.x1 = Math.max(b.x1, x + pad);
        b.y0 = Math.min(b.y0, y - pad);
        b.y1 = Math.max(b.y1, y + pad);
      }
    };
    for (const r of S.robots.values()) {
      if (r.telemetry) add(r.telemetry.x_m, r.telemetry.y_m, 1);
      for (const p of r.track || []) add(p[0], p[1]);
    }
    for (const t of S.targets.values()) add(t.x_m, t.y_m, 0.5);
    const c = S.coverage.cell_m;
    if (S.coverage.bbox) {
      add(S.coverage.bbox.i0 * c, S.coverage.bbox.j0 * c);
      add((S.coverage.bbox.i1 + 1) * c, (S.coverage.bbox.j1 + 1) * c);
    }
    for (const f of Object.values(S.missions)) for (const p of f) add(p[0], p[1]);
    for (const p of S.draft) add(p[0], p[1]);
    return b;
  }

  function fit() {
    const b = bounds();
    const { w, h } = size();
    if (!b || w < 10 || h < 10) return false;
    const margin = 1.5; // m around everything seen
    const bw = Math.max(8, b.x1 - b.x0 + 2 * margin);
    const bh = Math.max(6, b.y1 - b.y0 + 2 * margin);
    S.view.cx = (b.x0 + b.x1) / 2;
    S.view.cy = (b.y0 + b.y1) / 2;
    S.view.scale = Math.min(w / bw, h / bh);
    redraw();
    return true;
  }
  const autoFit = () => {
    if (!S.userMoved) fit();
  };

  // Coverage: one Path2D in world metres, rows of adjacent cells merged.
  function buildCoverage() {
    const c = S.coverage.cell_m || 0.05;
    const cells = S.coverage.cells.slice().sort((a, b) => a[1] - b[1] || a[0] - b[0]);
    const path = new Path2D();
    let bbox = null;
    let run = null;
    const flush = () => {
      if (run) path.rect(run.i0 * c, run.j * c, (run.i1 - run.i0 + 1) * c, c);
    };
    for (const [i, j] of cells) {
      if (!bbox) bbox = { i0: i, i1: i, j0: j, j1: j };
      else {
        bbox.i0 = Math.min(bbox.i0, i);
        bbox.i1 = Math.max(bbox.i1, i);
        bbox.j0 = Math.min(bbox.j0, j);
        bbox.j1 = Math.max(bbox.j1, j);
      }
      if (run && run.j === j && i === run.i1 + 1) run.i1 = i;
      else if (!(run && run.j === j && i <= run.i1)) {
        flush();
        run = { i0: i, i1: i, j };
      }
    }
    flush();
    S.coveragePath = cells.length ? path : null;
    S.coverage.bbox = bbox;
  }

  function niceStep(m) {
    const p = Math.pow(10, Math.floor(Math.log10(m)));
    for (const k of [1, 2, 5, 10]) if (k * p >= m) return k * p;
    return 10 * p;
  }

  function polygonPath(rings) {
    const path = new Path2D();
    for (const ring of rings) {
      ring.forEach((p, i) => (i ? path.lineTo(p[0], p[1]) : path.moveTo(p[0], p[1])));
      path.closePath();
    }
    return path;
  }

  function outlineRadius(t) {
    let r = 0;
    for (const poly of t.outline || []) for (const ring of poly) for (const p of ring) r = Math.max(r, Math.hypot(p[0] - t.x_m, p[1] - t.y_m));
    return Math.min(r, 2);
  }

  function layerOn(id) {
    return $(id).checked;
  }

  function draw() {
    dirty = false;
    const dpr = window.devicePixelRatio || 1;
    const { w, h } = size();
    const px = 1 / S.view.scale; // one CSS pixel in metres
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = '#eef1ea';
    ctx.fillRect(0, 0, canvas.width, canvas.height);

    worldTransform(dpr);
    // Orthophoto (image rows run top to bottom: flip it back for a y-up frame).
    if (S.photo && S.photo.img && layerOn('layer-photo')) {
      const p = S.photo;
      ctx.save();
      ctx.translate(p.x0, p.y1);
      ctx.scale(1, -1);
      ctx.globalAlpha = 0.85;
      ctx.drawImage(p.img, 0, 0, p.x1 - p.x0, p.y1 - p.y0);
      ctx.restore();
    }
    // Grid: 1 m lines, stronger every 5 m, when they are far enough apart.
    const [wx0, wy1] = toWorld(0, 0);
    const [wx1, wy0] = toWorld(w, h);
    const step = niceStep(40 * px);
    ctx.lineWidth = px;
    for (let x = Math.floor(wx0 / step) * step; x <= wx1; x += step) {
      ctx.strokeStyle = Math.abs(x) < step / 2 ? 'rgba(0,0,0,0.35)' : 'rgba(0,0,0,0.08)';
      ctx.beginPath();
      ctx.moveTo(x, wy0);
      ctx.lineTo(x, wy1);
      ctx.stroke();
    }
    for (let y = Math.floor(wy0 / step) * step; y <= wy1; y += step) {
      ctx.strokeStyle = Math.abs(y) < step / 2 ? 'rgba(0,0,0,0.35)' : 'rgba(0,0,0,0.08)';
      ctx.beginPath();
      ctx.moveTo(wx0, y);
      ctx.lineTo(wx1, y);
      ctx.stroke();
    }
    // Mission fields sent from here.
    ctx.setLineDash([6 * px, 4 * px]);
    ctx.lineWidth = 1.5 * px;
    for (const [id, f] of Object.entries(S.missions)) {
      if (f.length < 3) continue;
      ctx.strokeStyle = robotColor(id);
      ctx.stroke(polygonPath([f]));
    }
    ctx.setLineDash([]);
    // Coverage so far.
    if (S.coveragePath && layerOn('layer-coverage')) {
      ctx.fillStyle = 'rgba(46, 139, 87, 0.28)';
      ctx.fill(S.coveragePath);
    }
    // Keep-out zones around targets decided avoid.
    // The canvas lists the keep-out zones it draws (for assistive tools and tests).
    const keepOut = [];
    if (layerOn('layer-keepout')) {
      for (const t of S.targets.values()) {
        if (t.decision !== 'avoid') continue;
        keepOut.push(t.target_id);
        const r = KEEP_OUT_M + outlineRadius(t);
        ctx.beginPath();
        ctx.arc(t.x_m, t.y_m, r, 0, 2 * Math.PI);
        ctx.fillStyle = 'rgba(220, 38, 38, 0.16)';
        ctx.fill();
        ctx.setLineDash([5 * px, 3 * px]);
        ctx.strokeStyle = '#dc2626';
        ctx.lineWidth = 2 * px;
        ctx.stroke();
        ctx.setLineDash([]);
      }
    }
    canvas.dataset.keepout = keepOut.join(' ');
    // Reconstructed outlines.
    if (layerOn('layer-outlines')) {
      for (const t of S.targets.values()) {
        if (!t.outline) continue;
        for (const poly of t.outline) {
          const path = polygonPath(poly);
          ctx.fillStyle = 'rgba(20, 20, 20, 0.35)';
          ctx.fill(path, 'evenodd');
          ctx.strokeStyle = '#111';
          ctx.lineWidth = 1.2 * px;
          ctx.stroke(path);
        }
      }
    }
    // Tracks.
    if (layerOn('layer-tracks')) {
      ctx.lineWidth = 2 * px;
      ctx.lineJoin = 'round';
      for (const r of S.robots.values()) {
        const tr = r.track || [];
        if (tr.length < 2) continue;
        ctx.strokeStyle = robotColor(r.robot_id);
        ctx.globalAlpha = 0.6;
        ctx.beginPath();
        tr.forEach((p, i) => (i ? ctx.lineTo(p[0], p[1]) : ctx.moveTo(p[0], p[1])));
        ctx.stroke();
        ctx.globalAlpha = 1;
      }
    }
    // Draft field polygon.
    if (S.draft.length) {
      ctx.strokeStyle = '#0b5cad';
      ctx.fillStyle = 'rgba(11, 92, 173, 0.08)';
      ctx.lineWidth = 2 * px;
      ctx.setLineDash([8 * px, 4 * px]);
      const path = new Path2D();
      S.draft.forEach((p, i) => (i ? path.lineTo(p[0], p[1]) : path.moveTo(p[0], p[1])));
      if (!S.drawing) path.closePath();
      else if (hover) path.lineTo(hover[0], hover[1]);
      ctx.fill(path);
      ctx.stroke(path);
      ctx.setLineDash([]);
      for (const p of S.draft) {
        ctx.beginPath();
        ctx.arc(p[0], p[1], 4 * px, 0, 2 * Math.PI);
        ctx.fillStyle = '#0b5cad';
        ctx.fill();
      }
    }

    // Screen-space symbols.
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    for (const t of S.targets.values()) drawTarget(t);
    for (const r of S.robots.values()) drawRobot(r);
    drawScaleBar(w, h);
  }

  function robotColor(id) {
    const ids = [...S.robots.keys()].sort();
    let k = ids.indexOf(id);
    if (k < 0) k = [...id].reduce((a, ch) => a + ch.charCodeAt(0), 0);
    return ROBOT_COLORS[k % ROBOT_COLORS.length];
  }

  // Marker fill = state (judge colours), marker shape = class.
  function drawTarget(t) {
    const [sx, sy] = toScreen(t.x_m, t.y_m);
    const color = STATE_STYLE[targetStyleKey(t)].color;
    const sel = S.selected === t.target_id;
    const r = sel ? 9 : 7;
    ctx.save();
    ctx.translate(sx, sy);
    // Zoomed in, the outline is the information: let it show through.
    if (t.outline && S.view.scale > 120) ctx.globalAlpha = 0.55;
    ctx.lineWidth = sel ? 3 : 1.5;
    ctx.strokeStyle = sel ? '#000' : '#fff';
    ctx.fillStyle = color;
    ctx.beginPath();
    markerPath(ctx, t.class || 'none', r);
    ctx.fill();
    ctx.stroke();
    if (t.class === 'loop_or_wire') {
      ctx.beginPath();
      ctx.arc(0, 0, r * 0.45, 0, 2 * Math.PI);
      ctx.fillStyle = '#fff';
      ctx.fill();
    }
    ctx.fillStyle = '#111';
    ctx.font = '600 11px system-ui, sans-serif';
    ctx.textAlign = 'left';
    ctx.textBaseline = 'middle';
    ctx.lineWidth = 3;
    ctx.strokeStyle = 'rgba(255,255,255,0.85)';
    ctx.strokeText(String(t.target_id), r + 3, -r);
    ctx.fillText(String(t.target_id), r + 3, -r);
    ctx.restore();
  }

  function markerPath(g, cls, r) {
    switch (cls) {
      case 'elongated':
        g.rect(-r * 1.25, -r * 0.55, r * 2.5, r * 1.1);
        break;
      case 'compact':
      case 'loop_or_wire':
        g.arc(0, 0, r, 0, 2 * Math.PI);
        break;
      case 'clutter': {
        const a = r * 0.95;
        const b = r * 0.38;
        g.moveTo(-a, -a + b);
        g.lineTo(-a + b, -a);
        g.lineTo(0, -b);
        g.lineTo(a - b, -a);
        g.lineTo(a, -a + b);
        g.lineTo(b, 0);
        g.lineTo(a, a - b);
        g.lineTo(a - b, a);
        g.lineTo(0, b);
        g.lineTo(-a + b, a);
        g.lineTo(-a, a - b);
        g.lineTo(-b, 0);
        g.closePath();
        break;
      }
      default:
        g.moveTo(0, -r * 1.1);
        g.lineTo(r, r * 0.8);
        g.lineTo(-r, r * 0.8);
        g.closePath();
    }
  }

  function drawRobot(r) {
    const t = r.telemetry;
    if (!t || !Number.isFinite(t.x_m)) return;
    const [sx, sy] = toScreen(t.x_m, t.y_m);
    const yaw = Number.isFinite(t.yaw_rad) ? t.yaw_rad : 0;
    const up = r.link === 'up';
    // Body at true size when zoomed in (a Husky is ~1 m x 0.7 m), never under 14 px.
    const len = Math.max(14, 0.99 * S.view.scale);
    const wid = Math.max(10, 0.67 * S.view.scale);
    ctx.save();
    ctx.translate(sx, sy);
    ctx.rotate(-yaw);
    ctx.globalAlpha = up ? 0.85 : 0.5;
    ctx.fillStyle = up ? robotColor(r.robot_id) : '#777';
    ctx.strokeStyle = '#111';
    ctx.lineWidth = 1.5;
    if (!up) ctx.setLineDash([3, 2]);
    ctx.beginPath();
    ctx.moveTo(len / 2, 0);
    ctx.lineTo(-len / 2, wid / 2);
    ctx.lineTo(-len / 3, 0);
    ctx.lineTo(-len / 2, -wid / 2);
    ctx.closePath();
    ctx.fill();
    ctx.stroke();
    ctx.restore();
    ctx.save();
    ctx.font = '600 12px system-ui, sans-serif';
    ctx.textAlign = 'center';
    ctx.textBaseline = 'top';
    ctx.lineWidth = 3;
    ctx.strokeStyle = 'rgba(255,255,255,0.9)';
    const label = r.robot_id + (up ? '' : ` (${r.link})`);
    ctx.strokeText(label, sx, sy + len / 2 + 3);
    ctx.fillStyle = '#111';
    ctx.fillText(label, sx, sy + len / 2 + 3);
    ctx.restore();
  }

  function drawScaleBar(w, h) {
    // The longest 1-2-5 length that fits in 120 px.
    const most = 120 / S.view.scale;
    const p = Math.pow(10, Math.floor(Math.log10(most)));
    const m = [5, 2, 1].map((k) => k * p).find((v) => v <= most) || p;
    const len = m * S.view.scale;
    const x = 14;
    const y = h - 18;
    ctx.save();
    ctx.fillStyle = 'rgba(255,255,255,0.8)';
    ctx.fillRect(x - 6, y - 20, len + 60, 30);
    ctx.strokeStyle = '#111';
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.moveTo(x, y - 6);
    ctx.lineTo(x, y);
    ctx.lineTo(x + len, y);
    ctx.lineTo(x + len, y - 6);
    ctx.stroke();
    ctx.fillStyle = '#111';
    ctx.font = '12px system-ui, sans-serif';
    ctx.textBaseline = 'bottom';
    ctx.fillText(m >= 1 ? `${m} m` : `${Math.round(m * 100)} cm`, x + len + 6, y + 2);
    ctx.restore();
    canvas.dataset.scale = S.view.scale.toFixed(3);
  }

  // ------------------------------------------------- map interaction --
  const pointers = new Map();
  let drag = null;
  let pinch = null;
  let hover = null;

  canvas.addEventListener('pointerdown', (ev) => {
    canvas.setPointerCapture(ev.pointerId);
    pointers.set(ev.pointerId, [ev.offsetX, ev.offsetY]);
    if (pointers.size === 1) drag = { x: ev.offsetX, y: ev.offsetY, moved: false };
    else if (pointers.size === 2) {
      const [a, b] = [...pointers.values()];
      pinch = { d: Math.hypot(a[0] - b[0], a[1] - b[1]), scale: S.view.scale };
      drag = null;
    }
  });
  canvas.addEventListener('pointermove', (ev) => {
    const prev = pointers.get(ev.pointerId);
    showCursor(ev.offsetX, ev.offsetY);
    if (!prev) {
      if (S.drawing) {
        hover = toWorld(ev.offsetX, ev.offsetY);
        redraw();
      }
      return;
    }
    pointers.set(ev.pointerId, [ev.offsetX, ev.offsetY]);
    if (pinch && pointers.size === 2) {
      const [a, b] = [...pointers.values()];
      const d = Math.hypot(a[0] - b[0], a[1] - b[1]);
      if (pinch.d > 0) zoomAt((pinch.scale * (d / pinch.d)) / S.view.scale, (a[0] + b[0]) / 2, (a[1] + b[1]) / 2);
      return;
    }
    if (drag) {
      const dx = ev.offsetX - prev[0];
      const dy = ev.offsetY - prev[1];
      if (Math.hypot(ev.offsetX - drag.x, ev.offsetY - drag.y) > 4) drag.moved = true;
      if (drag.moved) {
        S.view.cx -= dx / S.view.scale;
        S.view.cy += dy / S.view.scale;
        S.userMoved = true;
        redraw();
      }
    }
  });
  const pointerEnd = (ev) => {
    pointers.delete(ev.pointerId);
    if (pointers.size < 2) pinch = null;
    if (ev.type === 'pointerup' && drag && !drag.moved && pointers.size === 0) mapClick(ev.offsetX, ev.offsetY);
    if (pointers.size === 0) drag = null;
  };
  canvas.addEventListener('pointerup', pointerEnd);
  canvas.addEventListener('pointercancel', pointerEnd);
  canvas.addEventListener('pointerleave', () => ($('cursor').textContent = cursorText(null)));
  canvas.addEventListener(
    'wheel',
    (ev) => {
      ev.preventDefault();
      zoomAt(Math.exp(-ev.deltaY * 0.0015), ev.offsetX, ev.offsetY);
    },
    { passive: false },
  );
  canvas.addEventListener('dblclick', (ev) => {
    ev.preventDefault();
    if (S.drawing) finishDrawing();
  });
  canvas.addEventListener('keydown', (ev) => {
    const { w, h } = size();
    const k = { '+': 1.25, '=': 1.25, '-': 0.8 }[ev.key];
    if (k) zoomAt(k, w / 2, h / 2);
    if (ev.key === 'Escape' && S.drawing) cancelDrawing();
  });
  $('zoom-in').addEventListener('click', () => zoomAt(1.4, size().w / 2, size().h / 2));
  $('zoom-out').addEventListener('click', () => zoomAt(1 / 1.4, size().w / 2, size().h / 2));
  $('zoom-fit').addEventListener('click', () => {
    S.userMoved = false;
    fit();
  });
  $('layers-toggle').addEventListener('click', () => {
    const box = $('layers');
    box.hidden = !box.hidden;
    $('layers-toggle').setAttribute('aria-expanded', String(!box.hidden));
  });
  for (const id of ['layer-coverage', 'layer-tracks', 'layer-outlines', 'layer-keepout', 'layer-photo']) $(id).addEventListener('change', redraw);

  function cursorText(w) {
    if (!w) return 'x — y —';
    const ll = toLatLon(w[0], w[1]);
    const xy = `x ${w[0].toFixed(2)} m  y ${w[1].toFixed(2)} m`;
    return ll ? `${xy}  ·  ${ll.lat.toFixed(7)}°, ${ll.lon.toFixed(7)}°` : `${xy}  ·  lat/lon: waiting for a GPS fix`;
  }
  function showCursor(sx, sy) {
    $('cursor').textContent = cursorText(toWorld(sx, sy));
  }

  function mapClick(sx, sy) {
    if (S.drawing) {
      const p = toWorld(sx, sy);
      S.draft.push([+p[0].toFixed(3), +p[1].toFixed(3)]);
      updateFieldInfo();
      redraw();
      return;
    }
    let best = null;
    let bestD = 14;
    for (const t of S.targets.values()) {
      const [tx, ty] = toScreen(t.x_m, t.y_m);
      const d = Math.hypot(tx - sx, ty - sy);
      if (d < bestD) {
        best = t;
        bestD = d;
      }
    }
    if (best) selectTarget(best.target_id);
  }

  // ------------------------------------------------------- orthophoto --
  function loadPhoto() {
    try {
      const saved = JSON.parse(localStorage.getItem(LS_PHOTO) || 'null');
      if (!saved || !saved.src) return;
      const img = new Image();
      img.onload = () => {
        S.photo = { img, ...saved.corners };
        redraw();
      };
      img.src = saved.src;
      for (const k of ['x0', 'x1', 'y0', 'y1']) $(`photo-${k}`).value = saved.corners[k];
    } catch (_) {
      localStorage.removeItem(LS_PHOTO);
    }
  }
  $('photo-apply').addEventListener('click', () => {
    const corners = {};
    for (const k of ['x0', 'x1', 'y0', 'y1']) corners[k] = parseFloat($(`photo-${k}`).value);
    if (!Object.values(corners).every(Number.isFinite) || corners.x1 <= corners.x0 || corners.y1 <= corners.y0) {
      toast('The corners must be numbers with right > left and top > bottom.', 'error');
      return;
    }
    const file = $('photo-file').files[0];
    const use = (src) => {
      const img = new Image();
      img.onload = () => {
        S.photo = { img, ...corners };
        try {
          localStorage.setItem(LS_PHOTO, JSON.stringify({ src, corners }));
        } catch (_) {
          toast('The image is too large to keep in this browser; it shows until you reload.', 'error');
        }
        redraw();
      };
      img.onerror = () => toast('That file is not an image this browser can show.', 'error');
      img.src = src;
    };
    if (file) {
      const reader = new FileReader();
      reader.onload = () => use(reader.result);
      reader.readAsDataURL(file);
    } else if (S.photo) use(S.photo.img.src);
    else toast('Pick an image file first.', 'error');
  });
  $('photo-clear').addEventListener('click', () => {
    S.photo = null;
    localStorage.removeItem(LS_PHOTO);
    $('photo-file').value = '';
    redraw();
  });

  function renderLegend() {
    const ul = $('legend');
    ul.textContent = '';
    for (const s of Object.values(STATE_STYLE)) ul.append(el('li', {}, el('span', { class: 'swatch', style: `background:${s.color}` }), s.label));
    for (const [cls, label] of Object.entries(CLASS_LABEL)) {
      const c = el('canvas', { width: 22, height: 18, class: 'glyph' });
      const g = c.getContext('2d');
      g.translate(11, 9);
      g.fillStyle = '#555';
      g.beginPath();
      markerPath(g, cls, 6);
      g.fill();
      if (cls === 'loop_or_wire') {
        g.beginPath();
        g.arc(0, 0, 2.7, 0, 2 * Math.PI);
        g.fillStyle = '#fff';
        g.fill();
      }
      ul.append(el('li', {}, c, label));
    }
    ul.append(el('li', {}, el('span', { class: 'swatch keepout' }), `keep-out zone (${KEEP_OUT_M} m beyond the outline)`));
    ul.append(el('li', {}, el('span', { class: 'swatch coverage' }), 'swept by a coil (5 cm cells)'));
  }

  // --------------------------------------------------------- targets --
  function upsertTarget(row) {
    const old = S.targets.get(row.target_id) || {};
    S.targets.set(row.target_id, { ...old, ...row });
  }

  // Rows are kept per target and updated in place, so a click that starts
  // while an event arrives still lands on the same element.
  const targetRows = new Map();
  function renderTargets() {
    const body = $('target-list');
    const hideDone = $('hide-done').checked;
    const rows = [...S.targets.values()].sort((a, b) => a.target_id - b.target_id);
    $('target-count').textContent = String(rows.length);
    $('no-targets').hidden = rows.length > 0;
    for (const [id, tr] of targetRows) {
      if (!S.targets.has(id)) {
        tr.remove();
        targetRows.delete(id);
      }
    }
    let prev = null;
    for (const t of rows) {
      let tr = targetRows.get(t.target_id);
      if (!tr) {
        const id = t.target_id;
        tr = el(
          'tr',
          {
            class: 'target-row',
            tabindex: 0,
            dataset: { targetId: String(id) },
            onclick: () => selectTarget(id),
            onkeydown: (ev) => {
              if (ev.key === 'Enter' || ev.key === ' ') {
                ev.preventDefault();
                selectTarget(id);
              }
            },
          },
          el('td', { text: String(id) }),
          el('td', {}, el('span', { class: 'dot' }), el('span', { class: 'target-state' })),
          el('td', { class: 'target-class' }),
          el('td', { class: 'target-conf' }),
          el('td', { class: 'decision' }),
        );
        targetRows.set(id, tr);
      }
      const key = targetStyleKey(t);
      tr.classList.toggle('selected', t.target_id === S.selected);
      tr.hidden = hideDone && (t.state === 'decided' || t.state === 'cleared') && t.target_id !== S.selected;
      tr.dataset.state = t.state;
      tr.dataset.decision = t.decision || '';
      const [, stateTd, classTd, confTd, decTd] = tr.children;
      stateTd.firstChild.style.background = STATE_STYLE[key].color;
      stateTd.lastChild.textContent = t.state;
      classTd.textContent = t.class ? t.class.replace(/_/g, ' ') : '—';
      confTd.textContent = typeof t.confidence === 'number' ? t.confidence.toFixed(2) : '—';
      decTd.textContent = t.decision || '—';
      decTd.className = `decision ${t.decision || ''}`;
      const want = prev ? prev.nextSibling : body.firstChild;
      if (want !== tr) body.insertBefore(tr, want);
      prev = tr;
    }
  }

  async function loadTargets() {
    const data = await api('/api/targets');
    const seen = new Set();
    for (const row of data.targets || []) {
      seen.add(row.target_id);
      upsertTarget(row);
    }
    for (const id of [...S.targets.keys()]) if (!seen.has(id)) S.targets.delete(id);
    renderTargets();
    autoFit();
    redraw();
  }

  function selectTarget(id) {
    S.selected = id;
    renderTargets();
    showTab('target');
    redraw();
    loadDetail(true);
  }

  let detailSeq = 0;
  async function loadDetail(fresh = false) {
    const id = S.selected;
    if (id === null) return;
    const seq = ++detailSeq;
    if (fresh) {
      $('target-empty').hidden = true;
      $('target-detail').hidden = false;
      $('target-id').textContent = String(id);
    }
    try {
      const d = await api(`/api/targets/${id}`);
      if (seq !== detailSeq || S.selected !== id) return;
      S.detail = d;
      renderDetail(fresh);
    } catch (e) {
      if (e.status === 404) toast(`Target ${id} is gone.`, 'error');
    }
  }

  function renderDetail(fresh) {
    const d = S.detail;
    if (!d) return;
    const row = S.targets.get(d.target_id);
    if (row) {
      row.state = d.state;
      row.decision = d.decision;
    }
    $('target-id').textContent = String(d.target_id);
    const badge = $('target-state');
    badge.textContent = d.state;
    badge.dataset.state = d.state;
    badge.style.background = STATE_STYLE[targetStyleKey(d)].color;
    const ll = toLatLon(d.x_m, d.y_m);
    $('target-pos').textContent = `x ${fmt(d.x_m)} m, y ${fmt(d.y_m)} m` + (ll ? ` · ${ll.lat.toFixed(7)}°, ${ll.lon.toFixed(7)}°` : '');

    // Image: only once a reconstruction exists (the route answers 404 before).
    const img = $('target-image');
    const hasRecon = !!(d.shape || d.reconstruction);
    if (hasRecon) {
      const v = S.imageVersion.get(d.target_id) || 0;
      const src = `${d.links && d.links.image ? d.links.image : `/api/targets/${d.target_id}/image.png`}?v=${v}`;
      if (img.dataset.src !== src) {
        img.dataset.src = src;
        img.onload = () => {
          img.hidden = false;
          $('target-image-note').textContent = 'Raw detector grid · reconstruction estimate · outline';
        };
        img.onerror = () => {
          img.hidden = true;
          $('target-image-note').textContent = 'The reconstruction image could not be loaded.';
        };
        img.src = src;
      }
    } else {
      img.hidden = true;
      img.removeAttribute('src');
      img.dataset.src = '';
      $('target-image-note').textContent = d.state === 'scanning' ? 'Shape scan in progress: the image appears when the reconstruction is done.' : 'No reconstruction yet.';
    }

    const shape = d.shape;
    const kv = $('target-shape');
    kv.textContent = '';
    const add = (dl, k, v) => dl.append(el('dt', { text: k }), el('dd', { text: v }));
    if (shape) {
      add(kv, 'class', CLASS_LABEL[shape.class] || shape.class);
      add(kv, 'confidence', fmt(shape.confidence, 2));
      add(kv, 'size', `${fmt(shape.length_m * 100, 1)} × ${fmt(shape.width_m * 100, 1)} cm`);
      add(kv, 'area', `${fmt(shape.area_m2 * 1e4, 1)} cm²`);
      add(kv, 'orientation', `${fmt(shape.orientation_deg, 0)}°`);
      add(kv, 'parts / holes', `${shape.parts} / ${shape.holes}`);
      add(kv, 'depth', shape.depth_m === null || shape.depth_m === undefined ? 'unknown' : `${fmt(shape.depth_m * 100, 1)} cm`);
      $('target-reason').textContent = shape.reason || '';
    } else {
      add(kv, 'class', 'not reconstructed yet');
      $('target-reason').textContent = '';
    }
    const feats = $('target-features');
    feats.textContent = '';
    const f = d.reconstruction && d.reconstruction.features;
    $('target-features-box').hidden = !f;
    if (f) {
      for (const [k, v] of Object.entries(f)) add(feats, k, typeof v === 'number' ? String(+v.toFixed(4)) : String(v));
      if (d.reconstruction.method) add(feats, 'method', typeof d.reconstruction.method === 'string' ? d.reconstruction.method : JSON.stringify(d.reconstruction.method));
    }

    const last = (d.decisions || [])[d.decisions.length - 1];
    $('target-decision').textContent = last
      ? `Decided ${last.decision.toUpperCase()} by ${last.decided_by} at ${dateTimeOf(last.decided_ms)}${last.note ? ` — “${last.note}”` : ''}`
      : 'No decision yet.';
    $('target-decision').dataset.decision = last ? last.decision : '';
    if (fresh) $('decision-note').value = '';
    for (const b of [$('decide-avoid'), $('decide-ignore')]) b.dataset.tip = `Record the decision for target ${d.target_id}; robots with an alarm on it are told.`;
    applyRole();

    // History: alarms, decisions and audit lines about this target, newest first.
    const items = [];
    for (const a of d.alarms || []) items.push({ key: a.t_s, when: `t=${fmt(a.t_s, 1)} s`, text: `alarm ${a.alarm_id} from ${a.robot_id}, strength ${fmt(a.strength, 2)} at (${fmt(a.x_m)}, ${fmt(a.y_m)})`, kind: 'alarm', order: 0 });
    for (const x of d.decisions || []) items.push({ key: x.decided_ms, when: dateTimeOf(x.decided_ms), text: `${x.decided_by} decided ${x.decision}${x.note ? `: ${x.note}` : ''}`, kind: 'decision', order: 1 });
    const prefix = `target ${d.target_id}:`;
    for (const a of S.audit) if (a.detail && a.detail.startsWith(prefix)) items.push({ key: a.at_ms, when: dateTimeOf(a.at_ms), text: `audit: ${a.who} ${a.action} — ${a.detail}`, kind: 'audit', order: 2 });
    const hist = $('target-history');
    hist.textContent = '';
    items.sort((a, b) => b.order - a.order || b.key - a.key);
    for (const it of items) hist.append(el('li', { class: it.kind }, el('time', { text: it.when }), ' ', it.text));
    renderTargets();
    redraw();
  }

  async function decide(decision) {
    const id = S.selected;
    if (id === null || !canOperate()) return;
    const buttons = [$('decide-avoid'), $('decide-ignore')];
    for (const b of buttons) b.dataset.busy = '1';
    applyRole();
    try {
      await api(`/api/targets/${id}/decision`, { method: 'POST', body: { decision, note: $('decision-note').value.trim() } });
      const t = S.targets.get(id);
      if (t) {
        t.state = 'decided';
        t.decision = decision;
      }
      toast(`Target ${id}: ${decision} recorded.`);
      $('decision-note').value = '';
      await Promise.allSettled([loadAudit(), loadTargets()]);
      await loadDetail();
    } catch (e) {
      toast(`Decision not recorded: ${e.message}`, 'error');
    } finally {
      for (const b of buttons) delete b.dataset.busy;
      applyRole();
    }
  }
  $('decide-avoid').addEventListener('click', () => decide('avoid'));
  $('decide-ignore').addEventListener('click', () => decide('ignore'));
  $('hide-done').addEventListener('change', renderTargets);

  // ----------------------------------------------------------- robots --
  function upsertRobot(row) {
    const old = S.robots.get(row.robot_id) || { track: [] };
    S.robots.set(row.robot_id, { ...old, ...row });
    if (row.telemetry) noteFix(row.telemetry);
  }

  async function loadRobots() {
    const data = await api('/api/robots');
    for (const r of data.robots || []) {
      upsertRobot(r);
      // The mission field the base station last sent this robot.
      if (Array.isArray(r.field) && r.field.length >= 3) S.missions[r.robot_id] = r.field;
    }
    renderRobots();
    autoFit();
    redraw();
  }

  async function robotCommand(id, action) {
    if (action === 'abort' && !window.confirm(`Abort ${id}'s mission? The robot stops and forgets it.`)) return;
    try {
      const res = await api(`/api/robots/${encodeURIComponent(id)}/${action}`, { method: 'POST' });
      const r = S.robots.get(id);
      if (r) r.ack = { text: `${action} sent (cmd ${res.cmd_id}), waiting for the robot…`, ok: null };
      renderRobots();
    } catch (e) {
      toast(`${action} not sent to ${id}: ${e.message}`, 'error');
    }
  }

  // One card per robot, built once and then updated in place (telemetry
  // arrives several times a second; rebuilding would eat button clicks).
  const robotCards = new Map();
  const ROBOT_FIELDS = [
    ['mode', 'mode', (t) => (t.mode ? t.mode.replace(/_/g, ' ') : '—')],
    ['speed', 'speed', (t) => (Number.isFinite(t.speed_mps) ? `${t.speed_mps.toFixed(2)} m/s` : '—')],
    ['pos', 'position', (t) => (Number.isFinite(t.x_m) ? `${t.x_m.toFixed(2)}, ${t.y_m.toFixed(2)} m` : '—')],
    ['coverage', 'coverage', (t) => pct(t.coverage_fraction)],
    ['progress', 'progress', (t) => pct(t.progress)],
    ['covered', 'covered', (t) => (Number.isFinite(t.area_covered_m2) ? `${t.area_covered_m2.toFixed(1)} m²` : '—')],
    ['head', 'head height', (t) => (Number.isFinite(t.head_height_m) ? `${(t.head_height_m * 100).toFixed(1)} cm` : '—')],
    ['contacts', 'head contacts', (t) => String(t.head_contacts ?? '—')],
    ['alarms', 'alarms', (t) => String(t.alarms_raised ?? '—')],
    ['seen', 'last seen', null],
    ['stop', 'stop reason', (t) => (t.stop_reason ? String(t.stop_reason) : '—')],
  ];

  function robotCard(r) {
    const id = r.robot_id;
    const kv = el('dl', { class: 'kv small' });
    for (const [key, label] of ROBOT_FIELDS) kv.append(el('dt', { text: label }), el('dd', { class: `robot-${key}` }));
    const btn = (action, label, cls) =>
      el('button', { type: 'button', class: `op-only ${cls || ''}`, 'data-action': action, 'data-tip': `${label} ${id}`, onclick: () => robotCommand(id, action), text: label });
    return el(
      'article',
      { class: 'robot-row', dataset: { robotId: id } },
      el('header', {}, el('span', { class: 'swatch' }), el('strong', { text: id }), el('span', { class: 'link' })),
      el('div', { class: 'bar', title: 'mission coverage' }, el('span')),
      kv,
      el('div', { class: 'buttons' }, btn('pause', 'Pause'), btn('resume', 'Resume'), btn('abort', 'Abort', 'danger')),
      el('p', { class: 'ack' }),
    );
  }

  function renderRobots() {
    const list = $('robot-list');
    const rows = [...S.robots.values()].sort((a, b) => a.robot_id.localeCompare(b.robot_id));
    $('no-robots').hidden = rows.length > 0;
    // Keep the <select> choices in step without losing the operator's pick.
    const sel = $('mission-robot');
    const picked = sel.value;
    const ids = rows.map((r) => r.robot_id);
    if ([...sel.options].map((o) => o.value).join() !== ids.join()) {
      sel.textContent = '';
      for (const id of ids) sel.append(el('option', { value: id, text: id }));
      if (ids.includes(picked)) sel.value = picked;
    }
    let added = false;
    for (const r of rows) {
      let card = robotCards.get(r.robot_id);
      if (!card) {
        card = robotCard(r);
        robotCards.set(r.robot_id, card);
        list.append(card);
        added = true;
      }
      const t = r.telemetry || {};
      const link = r.link || 'down';
      card.dataset.link = link;
      card.querySelector('.swatch').style.background = robotColor(r.robot_id);
      const badge = card.querySelector('.link');
      badge.textContent = link;
      badge.className = `link link-${link}`;
      card.querySelector('.bar span').style.width = `${Math.max(0, Math.min(100, (t.coverage_fraction || 0) * 100))}%`;
      for (const [key, , show] of ROBOT_FIELDS) card.querySelector(`.robot-${key}`).textContent = show ? show(t) : ago(r.last_seen_ms);
      const ack = card.querySelector('.ack');
      ack.hidden = !r.ack;
      ack.textContent = r.ack ? r.ack.text : '';
      ack.classList.toggle('bad', !!r.ack && r.ack.ok === false);
    }
    if (added) applyRole();
  }

  // Mission field: drawn on the map or loaded from GeoJSON.
  function updateFieldInfo() {
    const n = S.draft.length;
    let area = 0;
    for (let i = 0; i < n; i++) {
      const [a, b] = [S.draft[i], S.draft[(i + 1) % n]];
      area += a[0] * b[1] - b[0] * a[1];
    }
    $('field-info').textContent = n ? `${n} vertices${n >= 3 ? `, ${Math.abs(area / 2).toFixed(1)} m²` : ''}${S.drawing ? ' (drawing…)' : ''}` : 'No field drawn.';
    $('send-mission').dataset.blocked = n >= 3 && !S.drawing ? '0' : '1';
    $('send-mission').dataset.tip = n >= 3 ? 'Send this field to the chosen robot as its new mission' : 'Draw or load a field of at least 3 vertices first';
    applyRole();
  }
  function startDrawing() {
    S.drawing = true;
    S.draft = [];
    $('draw-hint').hidden = false;
    $('finish-field').hidden = false;
    canvas.classList.add('drawing');
    canvas.focus();
    updateFieldInfo();
    redraw();
  }
  function finishDrawing() {
    S.drawing = false;
    hover = null;
    $('draw-hint').hidden = true;
    $('finish-field').hidden = true;
    canvas.classList.remove('drawing');
    // A double-click adds the same vertex twice: drop repeats.
    S.draft = S.draft.filter((p, i, a) => i === 0 || Math.hypot(p[0] - a[i - 1][0], p[1] - a[i - 1][1]) > 0.02);
    updateFieldInfo();
    redraw();
  }
  function cancelDrawing() {
    S.draft = [];
    finishDrawing();
  }
  $('draw-field').addEventListener('click', startDrawing);
  $('finish-field').addEventListener('click', finishDrawing);
  $('clear-field').addEventListener('click', cancelDrawing);
  $('field-file').addEventListener('change', async () => {
    const file = $('field-file').files[0];
    if (!file) return;
    try {
      S.draft = polygonFromGeoJson(JSON.parse(await file.text()));
      S.drawing = false;
      updateFieldInfo();
      S.userMoved = false;
      fit();
    } catch (e) {
      toast(`Cannot use that file: ${e.message}`, 'error');
    } finally {
      $('field-file').value = '';
    }
  });

  // First outer ring of the first Polygon/MultiPolygon found; lon/lat unless
  // the file says its coordinates are local metres.
  function polygonFromGeoJson(gj) {
    const local = JSON.stringify(gj.crs || '').includes('local');
    const find = (g) => {
      if (!g) return null;
      if (g.type === 'FeatureCollection') {
        for (const f of g.features || []) {
          const r = find(f);
          if (r) return r;
        }
        return null;
      }
      if (g.type === 'Feature') return find(g.geometry);
      if (g.type === 'Polygon') return g.coordinates[0];
      if (g.type === 'MultiPolygon') return g.coordinates[0][0];
      return null;
    };
    const ring = find(gj);
    if (!ring || ring.length < 3) throw new Error('no polygon in it');
    let pts = ring.map((p) => [Number(p[0]), Number(p[1])]);
    if (!pts.every((p) => Number.isFinite(p[0]) && Number.isFinite(p[1]))) throw new Error('a coordinate is not a number');
    if (!local) {
      if (!S.geo) throw new Error('lon/lat needs a GPS fix from a robot first (or mark the file "crs": "local")');
      pts = pts.map(([lon, lat]) => {
        const q = fromLatLon(lat, lon);
        return [+q.x.toFixed(3), +q.y.toFixed(3)];
      });
    }
    const first = pts[0];
    const last = pts[pts.length - 1];
    if (first[0] === last[0] && first[1] === last[1]) pts.pop();
    if (pts.length < 3) throw new Error('the polygon has fewer than 3 vertices');
    return pts;
  }

  $('send-mission').addEventListener('click', async () => {
    const robot = $('mission-robot').value;
    if (!robot || S.draft.length < 3) return;
    try {
      const res = await api('/api/missions', { method: 'POST', body: { robot_id: robot, field: S.draft } });
      S.missions[robot] = S.draft.slice();
      localStorage.setItem(LS_MISSIONS, JSON.stringify(S.missions));
      const r = S.robots.get(robot);
      if (r) r.ack = { text: `mission ${res.mission_id} sent (cmd ${res.cmd_id}), waiting for the robot…`, ok: null };
      S.draft = [];
      updateFieldInfo();
      renderRobots();
      redraw();
      toast(`Mission sent to ${robot}.`);
    } catch (e) {
      toast(`Mission not sent: ${e.message}`, 'error');
    }
  });

  // ------------------------------------------------------------ audit --
  async function loadAudit() {
    try {
      const data = await api('/api/audit');
      S.audit = data.audit || [];
    } catch (_) {
      return;
    }
    const list = $('audit-list');
    list.textContent = '';
    for (const a of S.audit) {
      list.append(el('li', { class: `audit-${a.action}`, dataset: { action: a.action } }, el('time', { text: dateTimeOf(a.at_ms) }), ' ', el('strong', { text: a.who }), ` ${a.action} `, el('span', { class: 'detail', text: a.detail })));
    }
    if (!S.audit.length) list.append(el('li', { class: 'empty', text: 'Nothing yet.' }));
  }

  // The mission as the base station's store tells it (GET /api/report: it reads every
  // stored sample, so only when the box is opened).
  async function loadReport() {
    const dl = $('report');
    let r;
    try {
      r = await api('/api/report');
    } catch (_) {
      dl.textContent = '';
      dl.append(el('dt', { text: 'report' }), el('dd', { text: 'not available' }));
      return;
    }
    dl.textContent = '';
    const add = (k, v) => dl.append(el('dt', { text: k }), el('dd', { text: v }));
    const pct = (f) => `${fmt(f * 100, 1)} %`;
    add('field', `${fmt(r.field_area_m2, 1)} m²`);
    add('covered (5 cm cells)', pct(r.coverage_fraction));
    add('search / scan / hold', `${fmt(r.time_search_s, 0)} / ${fmt(r.time_shape_scan_s, 0)} / ${fmt(r.time_hold_s, 0)} s`);
    add('wheels within 0.3 m of an alarm', String(r.wheel_incursions));
    add('head-ground contacts', String(r.head_contacts));
    add('coil height mean / max', `${fmt(r.head_height_mean_m * 100, 1)} / ${fmt(r.head_height_max_m * 100, 1)} cm`);
    const decided = r.targets.filter((t) => t.decision).length;
    add('targets', `${r.targets.length} (${decided} decided)`);
    for (const b of r.robots) {
      const cov = b.reported_coverage_fraction === null || b.reported_coverage_fraction === undefined ? '-' : pct(b.reported_coverage_fraction);
      add(b.robot_id, `${b.mode || '-'}, ${cov} of its field, ${b.alarms} alarms`);
    }
  }
  $('report-box').addEventListener('toggle', () => {
    if ($('report-box').open) loadReport();
  });

  async function loadCoverage() {
    const data = await api('/api/coverage');
    if (!data) return;
    if (data.cells.length !== S.coverage.cells.length) {
      S.coverage = { cell_m: data.cell_m, cells: data.cells };
      buildCoverage();
      autoFit();
      redraw();
    }
  }

  // ------------------------------------------------------------- live --
  let es = null;
  let esRetry = 1000;
  let lostAt = 0;

  function linkLost() {
    if (!lostAt) lostAt = Date.now();
    S.live = false;
    $('banner').hidden = false;
    $('banner').textContent = 'reconnecting… the base station does not answer; the map shows the last known state.';
    const c = $('conn');
    c.dataset.state = 'down';
    c.textContent = 'reconnecting…';
  }
  function linkBack() {
    const wasLost = !!lostAt;
    lostAt = 0;
    S.live = true;
    $('banner').hidden = true;
    const c = $('conn');
    c.dataset.state = 'live';
    c.textContent = 'live';
    return wasLost;
  }

  function connectEvents() {
    if (es) es.close();
    es = new EventSource('/api/events');
    es.onopen = () => {
      esRetry = 1000;
      linkBack();
      refreshAll();
    };
    es.onerror = () => {
      linkLost();
      // CONNECTING: the browser retries by itself; CLOSED: start over later.
      if (es.readyState === EventSource.CLOSED) {
        setTimeout(connectEvents, esRetry);
        esRetry = Math.min(15000, esRetry * 2);
      }
    };
    es.onmessage = (m) => {
      let ev;
      try {
        ev = JSON.parse(m.data);
      } catch (_) {
        return;
      }
      onEvent(ev);
    };
  }

  const soon = (() => {
    const timers = new Map();
    return (key, fn, ms = 300) => {
      if (timers.has(key)) return;
      timers.set(
        key,
        setTimeout(() => {
          timers.delete(key);
          Promise.resolve(fn()).catch(() => {});
        }, ms),
      );
    };
  })();

  function onEvent(ev) {
    switch (ev.type) {
      case 'telemetry': {
        const r = S.robots.get(ev.robot_id) || { robot_id: ev.robot_id, online: true, link: 'up', track: [] };
        const t = ev.telemetry || {};
        r.telemetry = t;
        r.last_seen_ms = Date.now();
        r.online = true;
        r.link = 'up';
        const tr = r.track || (r.track = []);
        const last = tr[tr.length - 1];
        if (Number.isFinite(t.x_m) && (!last || Math.hypot(last[0] - t.x_m, last[1] - t.y_m) > 0.02)) {
          tr.push([t.x_m, t.y_m]);
          if (tr.length > 4000) tr.splice(0, tr.length - 4000);
        }
        S.robots.set(ev.robot_id, r);
        noteFix(t);
        soon('robots-ui', renderRobots, 500);
        redraw();
        break;
      }
      case 'alarm':
        if (ev.target_id !== null && ev.target_id !== undefined && !S.targets.has(ev.target_id)) {
          upsertTarget({ target_id: ev.target_id, x_m: ev.x_m, y_m: ev.y_m, state: 'new', class: null, decision: null, confidence: null, outline: null });
          renderTargets();
          redraw();
        }
        soon('targets', loadTargets);
        if (ev.target_id === S.selected) soon('detail', loadDetail);
        break;
      case 'scan': {
        const t = S.targets.get(ev.target_id);
        if (t && t.state !== 'decided' && ev.state === 'scanning') t.state = 'scanning';
        soon('targets', loadTargets, 800);
        if (ev.target_id === S.selected) soon('detail', loadDetail, 800);
        renderTargets();
        redraw();
        break;
      }
      case 'reconstruction': {
        S.imageVersion.set(ev.target_id, (S.imageVersion.get(ev.target_id) || 0) + 1);
        const t = S.targets.get(ev.target_id);
        if (t) {
          t.class = ev.class;
          t.confidence = ev.confidence;
        }
        soon('targets', loadTargets);
        if (ev.target_id === S.selected) soon('detail', loadDetail);
        renderTargets();
        redraw();
        break;
      }
      case 'decision': {
        const t = S.targets.get(ev.target_id);
        if (t) {
          t.decision = ev.decision;
          t.state = 'decided';
        }
        soon('audit', loadAudit);
        soon('targets', loadTargets);
        if (ev.target_id === S.selected) soon('detail', loadDetail);
        renderTargets();
        redraw();
        break;
      }
      case 'target': {
        const t = S.targets.get(ev.target_id);
        if (t) t.state = ev.state;
        else soon('targets', loadTargets);
        if (ev.target_id === S.selected) soon('detail', loadDetail);
        renderTargets();
        redraw();
        break;
      }
      case 'robot': {
        const r = S.robots.get(ev.robot_id);
        if (r) {
          r.online = ev.online;
          r.link = ev.online ? 'up' : 'down';
        }
        soon('robots', loadRobots);
        renderRobots();
        redraw();
        break;
      }
      case 'ack': {
        const r = S.robots.get(ev.robot_id);
        if (r) {
          r.ack = { text: `cmd ${ev.cmd_id} ${ev.accepted ? 'accepted' : 'refused'}${ev.detail ? `: ${ev.detail}` : ''}`, ok: !!ev.accepted };
          renderRobots();
        }
        soon('audit', loadAudit, 1000);
        break;
      }
      default:
        break; // samples and future kinds: nothing to show
    }
  }

  async function refreshAll() {
    const results = await Promise.allSettled([loadRobots(), loadTargets(), loadCoverage(), loadAudit()]);
    if (results.some((r) => r.status === 'fulfilled') && !es) linkBack();
    if (S.selected !== null) loadDetail();
  }

  // Fallback polling: the events stream may drop, and telemetry is dropped
  // under congestion by design, so the lists are re-read every few seconds.
  async function poll() {
    try {
      await Promise.all([loadRobots(), loadTargets()]);
      if (lostAt && es && es.readyState !== EventSource.OPEN) connectEvents();
    } catch (_) {
      /* linkLost() already shows the banner */
    } finally {
      setTimeout(poll, POLL_MS);
    }
  }
  async function pollSlow() {
    try {
      await loadCoverage();
      if (!$('panel-audit').hidden) await loadAudit();
    } catch (_) {
      /* shown by the banner */
    } finally {
      setTimeout(pollSlow, COVERAGE_POLL_MS);
    }
  }
  setInterval(() => {
    // "last seen" ages and stale links keep moving without events.
    for (const r of S.robots.values()) if (r.link === 'up' && Date.now() - (r.last_seen_ms || 0) > 5000) r.link = 'stale';
    renderRobots();
    redraw();
  }, 2000);

  // ------------------------------------------------------------- boot --
  async function boot() {
    try {
      S.missions = JSON.parse(localStorage.getItem(LS_MISSIONS) || '{}') || {};
    } catch (_) {
      S.missions = {};
    }
    renderLegend();
    loadPhoto();
    updateFieldInfo();
    resize();
    // Ask who we are only when this browser logged in before: /api/me answers
    // 401 otherwise, and a fresh visitor simply gets the login form.
    if (localStorage.getItem(LS_USER)) {
      try {
        setUser(await api('/api/me'));
      } catch (e) {
        setUser(null);
        showLogin(e.status === 0 ? 'The base station does not answer yet.' : undefined);
      }
    } else {
      setUser(null);
      showLogin();
    }
    connectEvents();
    refreshAll();
    setTimeout(poll, POLL_MS);
    setTimeout(pollSlow, COVERAGE_POLL_MS);
  }
  boot();
})();
