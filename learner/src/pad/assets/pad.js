// s2s sketch pad: draw one stroke per camera view, preview, record.
// No external assets; talks only to the pad's own /api routes.
'use strict';

// Rasteriser style (learner/src/raster.rs): line half-width 0.9 and dot
// radius 2.0 in 64-px sketch pixels, scaled to the camera image.
const SKETCH = 64, LINE_R = 0.9, DOT_R = 2.0;
const OVERLAY = ['#00e5ff', '#ff40ff', '#ffffff', '#40ff80', '#ff9f30', '#8080ff'];

const pad = {
  cfg: null,
  strokes: [[], []],     // per view, image px [u, v], drawing order
  history: [],           // undo stack of previous stroke pairs
  images: [null, null],
  canvases: [],
  preview: null,         // the last /api/generate answer (null: none / stale)
  live: null,
  placing: null,         // 'start' | 'end' while a dot is being placed
  zoom: null,            // the open magnifier: {view, ox, oy, size} (image px)
};
window.pad = pad;

const $ = (id) => document.getElementById(id);

function say(text, kind) {
  const m = $('msg');
  m.textContent = text;
  m.className = kind || '';
}

async function api(path, body) {
  const opt = body === undefined ? {} :
    { method: 'POST', headers: { 'content-type': 'application/json' }, body: JSON.stringify(body) };
  const r = await fetch(path, opt);
  let j = null;
  try { j = await r.json(); } catch (e) { j = { error: `HTTP ${r.status}` }; }
  if (!r.ok) throw new Error(j.error || `HTTP ${r.status}`);
  return j;
}

function sketchFile() {
  const views = [];
  pad.cfg.views.forEach((v, i) => {
    if (pad.strokes[i].length > 0) {
      views.push({ camera: v.camera, width: v.width, height: v.height, points: pad.strokes[i] });
    }
  });
  return { gradient: $('gradient').checked, views };
}

// What is wrong with the drawing, in words, before asking the server
// (which checks again, authoritatively).
function problem() {
  const n = pad.strokes.map((s) => s.length);
  if (n[0] === 0 && n[1] === 0) return 'nothing drawn: draw one stroke in each of the two views';
  for (let i = 0; i < 2; i++) {
    const name = pad.cfg.views[i].camera;
    if (n[i] === 0) return `view "${name}" has no stroke: a sketch needs a stroke in both views`;
    if (n[i] < 2) return `view "${name}": a stroke needs at least 2 points`;
  }
  return null;
}

function setStrokes(s) {
  pad.history.push(pad.strokes.map((x) => x.slice()));
  pad.strokes = s;
  stale();
}

function stale() {
  if (pad.preview) $('stats').textContent = 'The drawing changed since the last preview: press Generate again.';
  pad.preview = null;
  $('record').disabled = true;
  redrawAll();
}

function toImage(canvas, e) {
  const r = canvas.getBoundingClientRect();
  return [(e.clientX - r.left) * canvas.width / r.width - 0.5,
          (e.clientY - r.top) * canvas.height / r.height - 0.5];
}

function colourAt(t) {
  // green → yellow → red along time (the gradient style), else yellow
  if (!$('gradient').checked) return 'rgb(255,255,0)';
  const r = Math.round(255 * Math.min(1, 2 * t));
  const g = Math.round(255 * Math.min(1, 2 * (1 - t)));
  return `rgb(${r},${g},0)`;
}

function redraw(i) {
  const c = pad.canvases[i];
  const ctx = c.getContext('2d');
  const scale = c.width / SKETCH;
  ctx.fillStyle = '#000';
  ctx.fillRect(0, 0, c.width, c.height);
  if (pad.images[i]) ctx.drawImage(pad.images[i], 0, 0, c.width, c.height);
  const s = pad.strokes[i];
  ctx.lineCap = 'round';
  ctx.lineJoin = 'round';
  ctx.lineWidth = 2 * LINE_R * scale;
  for (let k = 1; k < s.length; k++) {
    ctx.strokeStyle = colourAt(k / Math.max(1, s.length - 1));
    ctx.beginPath();
    ctx.moveTo(s[k - 1][0] + 0.5, s[k - 1][1] + 0.5);
    ctx.lineTo(s[k][0] + 0.5, s[k][1] + 0.5);
    ctx.stroke();
  }
  const dot = (p, col) => {
    ctx.fillStyle = col;
    ctx.beginPath();
    ctx.arc(p[0] + 0.5, p[1] + 0.5, DOT_R * scale, 0, 2 * Math.PI);
    ctx.fill();
  };
  if (s.length > 0) dot(s[0], 'rgb(0,255,0)');
  if (s.length > 1) dot(s[s.length - 1], 'rgb(255,0,0)');
  if (pad.preview) {
    ctx.lineWidth = 3;
    pad.preview.overlays[i].forEach((t, j) => {
      ctx.strokeStyle = OVERLAY[j % OVERLAY.length];
      ctx.beginPath();
      let pen = false;
      for (const p of t) {
        if (!p) { pen = false; continue; }
        if (pen) ctx.lineTo(p[0] + 0.5, p[1] + 0.5); else ctx.moveTo(p[0] + 0.5, p[1] + 0.5);
        pen = true;
      }
      ctx.stroke();
    });
  }
}

function redrawAll() { pad.canvases.forEach((_, i) => redraw(i)); }

function attach(canvas, i) {
  let active = null;
  const add = (e) => {
    let evs = e.getCoalescedEvents ? e.getCoalescedEvents() : [];
    if (!evs || evs.length === 0) evs = [e];
    for (const x of evs) pad.strokes[i].push(toImage(canvas, x));
  };
  canvas.addEventListener('pointerdown', (e) => {
    if (active !== null) return;           // one pointer draws at a time
    e.preventDefault();
    if (pad.placing) { openZoom(i, toImage(canvas, e)); return; }
    canvas.setPointerCapture(e.pointerId);
    active = e.pointerId;
    // One stroke per view: a new stroke replaces the view's old one.
    const next = pad.strokes.map((x) => x.slice());
    next[i] = [];
    setStrokes(next);
    pad.strokes[i].push(toImage(canvas, e));
    redraw(i);
  });
  canvas.addEventListener('pointermove', (e) => {
    if (e.pointerId !== active) return;
    add(e);
    redraw(i);
  });
  const end = (e) => {
    if (e.pointerId !== active) return;
    active = null;
    if (pad.strokes[i].length < 2) say(`view "${pad.cfg.views[i].camera}": a stroke needs at least 2 points (drag, do not tap)`, 'err');
    else say(`stroke in "${pad.cfg.views[i].camera}": ${pad.strokes[i].length} points`);
    redraw(i);
  };
  canvas.addEventListener('pointerup', end);
  canvas.addEventListener('pointercancel', end);
}

// Placing a dot: a click on a view opens a magnifier (cfg.dot_zoom times,
// sketch::DOT_ZOOM) around it; a click in the magnifier is where the dot
// goes, DOT_ZOOM times finer than a click on the view. The server moves the
// dot and pulls the stroke along (POST /api/dot, sketch::move_dot).
function startPlacing(which) {
  if (!pad.strokes.some((s) => s.length > 0)) { say(`draw a stroke first, then place its ${which} dot`, 'err'); return; }
  pad.placing = which;
  say(`click near the ${which} dot in a view: a ${pad.cfg.dot_zoom}× magnifier opens there`);
}

function closeZoom() {
  pad.placing = null;
  pad.zoom = null;
  $('zoombox').hidden = true;
}

function drawZoom(cross) {
  const z = pad.zoom, c = $('zoom'), ctx = c.getContext('2d');
  ctx.imageSmoothingEnabled = false;
  ctx.fillStyle = '#000';
  ctx.fillRect(0, 0, c.width, c.height);
  ctx.drawImage(pad.canvases[z.view], z.ox, z.oy, z.size, z.size, 0, 0, c.width, c.height);
  if (cross) {
    ctx.strokeStyle = '#f0c070';
    ctx.lineWidth = 1;
    ctx.beginPath();
    ctx.moveTo(cross[0], 0); ctx.lineTo(cross[0], c.height);
    ctx.moveTo(0, cross[1]); ctx.lineTo(c.width, cross[1]);
    ctx.stroke();
  }
}

function openZoom(i, at) {
  const v = pad.cfg.views[i];
  if (pad.strokes[i].length === 0) { say(`view "${v.camera}" has no stroke: draw one before placing its dots`, 'err'); return; }
  const size = v.width / pad.cfg.dot_zoom;
  const clamp = (x, hi) => Math.min(Math.max(x, 0), hi);
  pad.zoom = { view: i, ox: clamp(at[0] + 0.5 - size / 2, v.width - size), oy: clamp(at[1] + 0.5 - size / 2, v.height - size), size };
  const c = $('zoom');
  c.width = v.width;
  c.height = v.width;
  $('zoomcap').textContent = `view ${i} (${v.camera}), ${pad.cfg.dot_zoom}×: click where the ${pad.placing} dot goes`;
  $('zoombox').hidden = false;
  drawZoom(null);
  say(`place the ${pad.placing} dot in the magnifier (or Cancel)`);
}

// Magnifier position → image px (pixel centres at integers, as toImage).
function zoomToImage(e) {
  const z = pad.zoom, c = $('zoom'), r = c.getBoundingClientRect();
  const cx = (e.clientX - r.left) * c.width / r.width, cy = (e.clientY - r.top) * c.height / r.height;
  const k = c.width / z.size;
  return { canvas: [cx, cy], image: [z.ox + cx / k - 0.5, z.oy + cy / k - 0.5] };
}

function attachZoom() {
  const c = $('zoom');
  c.addEventListener('pointermove', (e) => { if (pad.zoom) drawZoom(zoomToImage(e).canvas); });
  c.addEventListener('pointerdown', async (e) => {
    e.preventDefault();
    if (!pad.zoom) return;
    const z = pad.zoom, which = pad.placing, v = pad.cfg.views[z.view];
    const to = zoomToImage(e).image;
    try {
      const r = await api('/api/dot', { camera: v.camera, points: pad.strokes[z.view], dot: which, to });
      const next = pad.strokes.map((x) => x.slice());
      next[z.view] = r.points;
      setStrokes(next);
      say(`${which} dot of "${v.camera}" placed at (${to[0].toFixed(2)}, ${to[1].toFixed(2)})`, 'ok');
    } catch (err) { say(`dot not placed: ${err.message}`, 'err'); }
    closeZoom();
  });
  $('zoom-cancel').onclick = () => { closeZoom(); say('no dot placed'); };
}

function loadImage(i) {
  const v = pad.cfg.views[i];
  const img = new Image();
  img.onload = () => { pad.images[i] = img; redraw(i); };
  img.onerror = () => { pad.images[i] = null; redraw(i); };
  img.src = `/api/image/${i}?t=${Date.now()}`;
  if (!v.image) pad.images[i] = null;
}

function showPreview(p) {
  const mm = (x) => `${x.toFixed(1)} mm`;
  const rows = [];
  rows.push(`<div class="legend">${p.overlays[0].map((_, j) => `<span style="background:${OVERLAY[j % OVERLAY.length]}"></span>#${j}`).join(' ')}</div>`);
  rows.push(`${p.file.trajectories.length} trajectories (generation ${p.id}) → ${p.written}`);
  rows.push(`3D spread: mean ${mm(p.spread_mean_mm)}, max ${mm(p.spread_max_mm)}; end points within ${mm(p.end_spread_mm)}`);
  if (p.dots) {
    const pt = (d) => `(${d.point.map((x) => x.toFixed(3)).join(', ')}) m, views agree to ${d.reproj_px.toFixed(1)} px`;
    rows.push(`start dot ${pt(p.dots.start)}`);
    rows.push(`end dot ${pt(p.dots.end)}`);
  } else {
    rows.push('the start/end dots do not triangulate');
  }
  if (p.raw_errors) rows.push(`generator vs dots: start ${mm(p.raw_errors.start_max_mm)}, end ${mm(p.raw_errors.end_max_mm)} (worst trajectory)`);
  if (p.errors && p.file.anchor) rows.push(`after end-point anchoring: start ${mm(p.errors.start_max_mm)}, end ${mm(p.errors.end_max_mm)}`);
  $('stats').innerHTML = rows.map((r) => `<div>${r}</div>`).join('');
}

function showLive(ev) {
  const c = ev.controller, r = ev.record;
  pad.live = ev;
  const pill = $('ctl-pill');
  const state = c.running ? (c.state || '?') : 'absent';
  pill.textContent = `controller: ${c.running ? state : 'not running'}`;
  pill.className = `pill ${state}`;
  $('ctl-flags').textContent = [...c.status_flags, ...c.limit_flags.map((f) => `limit:${f}`)].join(' ');
  const lines = [];
  if (c.namespace) lines.push(`namespace ${c.namespace}`);
  if (c.message) lines.push(c.message);
  if (c.running) {
    lines.push(`state ${c.state}, episode ${c.episode_id} step ${c.episode_step}`);
    lines.push(`limit flags: ${c.limit_flags.join(', ') || 'none'}`);
    if (c.fault_flags.length) lines.push(`fault flags: ${c.fault_flags.join(', ')}`);
    lines.push(`box [${c.box_min.join(', ')}] – [${c.box_max.join(', ')}] m, z_min ${c.z_min} m, step ≤ ${c.step_max_axis.join('/')} m (read-only)`);
  }
  $('ctl').innerHTML = lines.map((l) => `<div>${escapeHtml(l)}</div>`).join('');
  const w = $('wayout');
  if (c.way_out) {
    w.hidden = false;
    w.innerHTML = `${escapeHtml(c.state)}: the arm stays stopped. Way out: an operator runs <code>s2s-controller ctl clear-fault</code>. This page cannot clear a fault or change a limit.`;
  } else {
    w.hidden = true;
  }
  const rl = [];
  if (r.message) rl.push(r.message);
  if (r.dir) rl.push(`${r.done} of ${r.planned} demos done ${r.outcomes.length ? '(' + r.outcomes.join(', ') + ')' : ''}`);
  $('rec').innerHTML = rl.map((l) => `<div>${escapeHtml(l)}</div>`).join('') || '—';
  $('stop').disabled = !r.running;
}

function escapeHtml(s) {
  return String(s).replace(/[&<>"]/g, (ch) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;' }[ch]));
}

function fromFile(f) {
  const s = [[], []];
  for (const v of f.views) {
    const i = pad.cfg.views.findIndex((c) => c.camera === v.camera);
    if (i >= 0) s[i] = v.points.map((p) => [p[0], p[1]]);
  }
  $('gradient').checked = !!f.gradient;
  setStrokes(s);
}

async function init() {
  pad.cfg = await api('/api/config');
  $('gradient').checked = pad.cfg.gradient;
  if (pad.cfg.problems.length) {
    $('problems').hidden = false;
    $('problems').innerHTML = pad.cfg.problems.map((p) => `<div>${escapeHtml(p)}</div>`).join('');
  }
  pad.cfg.views.forEach((v, i) => {
    const box = document.createElement('div');
    box.className = 'view';
    box.innerHTML = `<div class="cap">view ${i}: ${escapeHtml(v.camera)} (${v.width}×${v.height})${v.image ? '' : ' — no camera image, drawing on black'}</div>`;
    const c = document.createElement('canvas');
    c.id = `view${i}`;
    c.width = v.width;
    c.height = v.height;
    box.appendChild(c);
    $('views').appendChild(box);
    pad.canvases.push(c);
    attach(c, i);
    loadImage(i);
  });
  redrawAll();
  attachZoom();
  $('dot-start').onclick = () => startPlacing('start');
  $('dot-end').onclick = () => startPlacing('end');

  $('undo').onclick = () => {
    if (!pad.history.length) { say('nothing to undo'); return; }
    pad.strokes = pad.history.pop();
    stale();
  };
  $('clear').onclick = () => setStrokes([[], []]);
  $('gradient').onchange = () => stale();
  $('refresh').onclick = () => pad.cfg.views.forEach((_, i) => loadImage(i));
  $('save').onclick = async () => {
    const p = problem();
    if (p) { say(p, 'err'); return; }
    try {
      const r = await api('/api/sketch', sketchFile());
      say(`saved ${r.saved}`, 'ok');
    } catch (e) { say(`not saved: ${e.message}`, 'err'); }
  };
  $('load').onclick = async () => {
    try { fromFile(await api('/api/sketch')); say('loaded the saved sketch', 'ok'); } catch (e) { say(`not loaded: ${e.message}`, 'err'); }
  };
  $('loadfile').onchange = async (ev) => {
    const f = ev.target.files[0];
    if (!f) return;
    try {
      const j = JSON.parse(await f.text());
      fromFile(await api('/api/validate', j));
      say(`loaded ${f.name}`, 'ok');
    } catch (e) { say(`${f.name} not loaded: ${e.message}`, 'err'); }
    ev.target.value = '';
  };
  $('generate').onclick = async () => {
    const p = problem();
    if (p) { say(p, 'err'); return; }
    say('generating…');
    try {
      pad.preview = await api('/api/generate', sketchFile());
      showPreview(pad.preview);
      redrawAll();
      $('record').disabled = false;
      say(`generated ${pad.preview.file.trajectories.length} trajectories`, 'ok');
    } catch (e) { say(`not generated: ${e.message}`, 'err'); }
  };
  $('record').onclick = () => {
    if (!pad.preview) { say('press generate first', 'err'); return; }
    const ns = pad.cfg.namespace || '(none)';
    $('confirm-text').textContent = `Record ${pad.preview.file.trajectories.length} demos: the arm moves along the previewed trajectories through the controller on namespace ${ns}. Keep the stop button (and the robot's e-stop) at hand.`;
    $('confirm').hidden = false;
  };
  $('confirm-no').onclick = () => { $('confirm').hidden = true; };
  $('confirm-yes').onclick = async () => {
    $('confirm').hidden = true;
    try {
      const r = await api('/api/record', { id: pad.preview.id, confirm: true });
      say(r.message, 'ok');
    } catch (e) { say(`not recording: ${e.message}`, 'err'); }
  };
  $('stop').onclick = async () => {
    try { const r = await api('/api/stop', {}); say(r.message, 'ok'); } catch (e) { say(e.message, 'err'); }
  };

  const es = new EventSource('/api/events');
  es.onmessage = (m) => showLive(JSON.parse(m.data));
  es.onerror = () => { $('ctl-pill').textContent = 'controller: ? (pad server unreachable)'; };
  pad.ready = true;
}

init().catch((e) => say(`the pad did not start: ${e.message}`, 'err'));
