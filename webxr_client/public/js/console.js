// The operator console: the S-graph on the lab's map as the robot builds it, the
// autonomy's intent, the authority and its controls, the requests with a picture, the
// timeline, one eye as a flat picture and the links' health. Everything is pushed by
// the server (server-sent events: a full picture, then what changed); commands go back
// as POSTs, stamped by the server with this console's credential and name. An observer's
// console has no command controls at all (only the e-stop, which anyone may press).

const $ = (id) => document.getElementById(id);
const params = new URLSearchParams(location.search);
const NAME = (params.get('name') || 'console').replace(/[^A-Za-z0-9 ._-]/g, '').slice(0, 64) || 'console';
// The id the server issued this console on its stream, in memory only: a duplicated tab
// gets its own, so its reset cannot clear this console's stop.
let CONSOLE_ID = null;

const COLORS = {
  place: '#e44', frontier: '#3c5', object: '#39f', handled: '#888', declined: '#a5a', requested: '#f80',
  goTo: 'rgba(200,200,200,.45)', openDoor: '#5ce', requestTeleop: '#f93', plan: '#fc3', path: 'rgba(255,255,255,.7)',
};

const model = {
  role: null, canCommand: false, nodes: {}, edges: {}, map: null, mapImage: null, path: [], robot: null,
  authority: null, intent: null, behaviors: [], links: [], estop: null, control: null,
  timeline: [], timelineNext: 0, pictures: {},
};
const stats = { updates: 0, fulls: 0, graphChanges: 0, graphLatencyMs: [], draws: 0, drawMs: [], drawn: {}, errors: [] };
const view = { cx: 8, cy: 6, scale: 30, fitted: false };
const LABELS_MAX = 300;  // more labels than this on the screen cover each other
let dirty = true;
let pendingStamps = [];  // server times of graph changes not drawn yet
let arrivedUndrawn = [];  // nodes new in a change, not drawn yet
const drawnAt = new Map();
let pulse = null;  // node -> when it was first on the screen (ms, wall clock)

// -- the stream ---------------------------------------------------------------------
function connect() {
  // A reconnect asks for the id it had, so that its stop stays its own.
  const source = new EventSource(`/api/console/events${CONSOLE_ID ? `?console=${CONSOLE_ID}` : ''}`);
  source.onmessage = (ev) => {
    let msg;
    try { msg = JSON.parse(ev.data); } catch (e) { stats.errors.push('not JSON'); return; }
    if (msg.type === 'full') onFull(msg); else onUpdate(msg);
  };
  source.onerror = () => {
    $('who').textContent = 'reconnecting...';
    source.close();
    setTimeout(connect, 1000);
  };
}

function onFull(m) {
  stats.fulls++;
  CONSOLE_ID = m.console_id;
  model.role = m.role;
  model.canCommand = m.can_command;
  model.nodes = m.graph.nodes || {};
  model.edges = m.graph.edges || {};
  model.path = m.path || [];
  model.pictures = m.pictures || {};
  model.timeline = [];
  model.timelineNext = 0;
  setMap(m.map);
  if (!m.map) fitToGraph();
  addTimeline(m.timeline);
  for (const k of ['robot', 'authority', 'intent', 'behaviors', 'links', 'estop', 'control']) if (k in m) model[k] = m[k];
  keepRecordHead(m.record);
  if (!model.canCommand) for (const el of document.querySelectorAll('.command')) el.remove();
  $('who').textContent = `${NAME} (${m.role}${model.canCommand ? '' : ', watching'})`;
  pendingStamps.push(m.server_time);
  renderPanels();
  dirty = true;
}

function onUpdate(m) {
  stats.updates++;
  if (m.robot) model.robot = m.robot;
  if (m.path_point) model.path.push(m.path_point);
  if (m.graph) {
    const g = m.graph;
    for (const k of g.removed_nodes) delete model.nodes[k];
    for (const k of g.removed_edges) delete model.edges[k];
    for (const k of Object.keys(g.nodes)) if (!(k in model.nodes)) arrivedUndrawn.push(k);
    Object.assign(model.nodes, g.nodes);
    Object.assign(model.edges, g.edges);
    stats.graphChanges++;
    pendingStamps.push(m.server_time);
    if (!model.map && (!view.fitted || view.auto)) fitToGraph();
  }
  if (m.map) setMap(m.map);
  if (m.picture) model.pictures[m.picture.request] = m.picture.jpeg;
  if (m.timeline) addTimeline(m.timeline);
  let panels = false;
  keepRecordHead(m.record);
  for (const k of ['authority', 'intent', 'behaviors', 'links', 'estop', 'control']) {
    if (k in m) { model[k] = m[k]; panels = true; }
  }
  if (panels || m.picture) renderPanels();
  dirty = true;
}

function setMap(map) {
  if (!map) return;
  model.map = map;
  const img = new Image();
  img.onload = () => { model.mapImage = img; dirty = true; };
  img.src = 'data:image/png;base64,' + map.png;
  if (!view.fitted) fitTo(map.x0, map.y0, map.x0 + map.width * map.resolution, map.y0 + map.height * map.resolution);
}

// -- the map ------------------------------------------------------------------------
const canvas = $('map');
const ctx = canvas.getContext('2d');

function fitTo(x0, y0, x1, y1) {
  const w = canvas.clientWidth || 800, h = canvas.clientHeight || 600;
  view.cx = (x0 + x1) / 2; view.cy = (y0 + y1) / 2;
  view.scale = Math.max(0.05, Math.min(w / Math.max(1, x1 - x0), h / Math.max(1, y1 - y0)) * 0.95);
  view.fitted = true; view.auto = false; dirty = true;
}

// With no lab map, the view follows the graph as it grows until the user pans or zooms.
function fitToGraph() {
  let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
  for (const id in model.nodes) {
    const n = model.nodes[id];
    if (n.x < x0) x0 = n.x; if (n.x > x1) x1 = n.x;
    if (n.y < y0) y0 = n.y; if (n.y > y1) y1 = n.y;
  }
  if (x0 > x1) return;
  fitTo(x0 - 1, y0 - 1, x1 + 1, y1 + 1);
  view.auto = true;
}

function toScreen(x, y) {
  return [(x - view.cx) * view.scale + canvas.width / 2, canvas.height / 2 - (y - view.cy) * view.scale];
}
function toWorld(sx, sy) {
  return [(sx - canvas.width / 2) / view.scale + view.cx, (canvas.height / 2 - sy) / view.scale + view.cy];
}

function nodeColor(n) {
  if (n.kind === 'object') return n.status === 'new' ? COLORS.object : (COLORS[n.status] || COLORS.object);
  return COLORS[n.kind];
}

function draw() {
  const t0 = performance.now();
  const w = canvas.clientWidth, h = canvas.clientHeight;
  if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
  ctx.fillStyle = '#222';
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  const m = model.map;
  if (m && model.mapImage) {
    const [sx, sy] = toScreen(m.x0, m.y0 + m.height * m.resolution);
    ctx.imageSmoothingEnabled = false;
    ctx.drawImage(model.mapImage, sx, sy, m.width * m.resolution * view.scale, m.height * m.resolution * view.scale);
  }
  const nodes = model.nodes;
  const W = canvas.width, H = canvas.height;
  // Edges in one path per style, and only those that can cross the screen: a building
  // of thousands of places draws in a few strokes, not one per edge.
  // Far out, an edge shorter than its ends' dots is under them: not drawn.
  let edgesDrawn = 0;
  const strokes = new Map();
  const k = view.scale, ox = W / 2 - view.cx * k, oy = H / 2 + view.cy * k;
  const shortest = view.scale < 6 ? 4 : 0;
  for (const id in model.edges) {
    const e = model.edges[id];
    const a = nodes[e.source], b = nodes[e.target];
    if (!a || !b) continue;
    const x0 = ox + a.x * k, y0 = oy - a.y * k, x1 = ox + b.x * k, y1 = oy - b.y * k;
    if ((x0 < 0 && x1 < 0) || (y0 < 0 && y1 < 0) || (x0 > W && x1 > W) || (y0 > H && y1 > H)) continue;
    if (Math.abs(x1 - x0) + Math.abs(y1 - y0) < shortest) continue;
    const key = `${e.behavior}|${e.valid ? 1 : 0}`;
    let p = strokes.get(key);
    if (!p) { p = new Path2D(); strokes.set(key, p); }
    p.moveTo(x0, y0); p.lineTo(x1, y1);
    edgesDrawn++;
  }
  ctx.lineWidth = view.scale < 6 ? 1 : 1.5;
  for (const [key, p] of strokes) {
    const [behavior, valid] = key.split('|');
    ctx.strokeStyle = COLORS[behavior] || '#777';
    ctx.setLineDash(valid === '1' ? [] : [4, 4]);
    ctx.stroke(p);
  }
  ctx.setLineDash([]);
  // the path the robot took
  if (model.path.length > 1) {
    ctx.strokeStyle = COLORS.path; ctx.lineWidth = 1;
    ctx.beginPath();
    model.path.forEach(([x, y], i) => { const [sx, sy] = toScreen(x, y); if (i) ctx.lineTo(sx, sy); else ctx.moveTo(sx, sy); });
    ctx.stroke();
  }
  // the autonomy's plan: its behavior edges, and the path it drives now
  const intent = model.intent;
  let planDrawn = 0;
  if (intent && intent.plan && intent.plan.length) {
    ctx.strokeStyle = COLORS.plan; ctx.lineWidth = 4;
    for (const [u, v, behavior] of intent.plan) {
      const a = nodes[u], b = nodes[v];
      if (!a || !b) continue;
      const [x0, y0] = toScreen(a.x, a.y), [x1, y1] = toScreen(b.x, b.y);
      ctx.beginPath(); ctx.moveTo(x0, y0); ctx.lineTo(x1, y1); ctx.stroke();
      label(behavior, (x0 + x1) / 2 + 4, (y0 + y1) / 2 - 4, COLORS.plan);
      planDrawn++;
    }
  }
  if (intent && intent.path && intent.path.length && model.robot) {
    ctx.strokeStyle = COLORS.plan; ctx.lineWidth = 1.5; ctx.setLineDash([6, 4]);
    ctx.beginPath();
    const [rx, ry] = toScreen(model.robot.x, model.robot.y); ctx.moveTo(rx, ry);
    for (const [x, y] of intent.path) { const [sx, sy] = toScreen(x, y); ctx.lineTo(sx, sy); }
    ctx.stroke(); ctx.setLineDash([]);
  }
  // Nodes in one path per colour; far out, small dots; labels only where they can be
  // read (close enough, and few enough on the screen not to cover each other).
  const counts = { place: 0, frontier: 0, object: 0 };
  const onScreen = [];
  for (const id in nodes) {
    const n = nodes[id];
    counts[n.kind]++;
    const sx = ox + n.x * k, sy = oy - n.y * k;
    if (sx >= -20 && sy >= -20 && sx <= W + 20 && sy <= H + 20) onScreen.push([id, n, sx, sy]);
  }
  const far = view.scale < 6;
  const fills = new Map();
  for (const [, n, sx, sy] of onScreen) {
    const colour = nodeColor(n);
    let p = fills.get(colour);
    if (!p) { p = new Path2D(); fills.set(colour, p); }
    const r = (n.kind === 'place' ? 5 : n.kind === 'frontier' ? 4 : 6) * (far && n.kind !== 'object' ? 0.5 : 1);
    if (n.kind === 'object' || far) p.rect(sx - r, sy - r, 2 * r, 2 * r);
    else { p.moveTo(sx + r, sy); p.arc(sx, sy, r, 0, 2 * Math.PI); }
  }
  for (const [colour, p] of fills) { ctx.fillStyle = colour; ctx.fill(p); }
  let labels = 0;
  const objectsOnScreen = onScreen.filter(([, n]) => n.kind === 'object').length;
  for (const [id, n, sx, sy] of onScreen) {
    const legible = n.kind === 'object' ? objectsOnScreen <= LABELS_MAX : n.kind === 'place' && view.scale > 25 && onScreen.length <= LABELS_MAX;
    if (legible) { label(n.kind === 'object' && !id.startsWith(n.label) ? `${n.label} ${id}` : id, sx + 7, sy - 6); labels++; }
  }
  const target = intent && intent.job && intent.job.target;
  if (target && nodes[target]) {
    const [sx, sy] = toScreen(nodes[target].x, nodes[target].y);
    ctx.strokeStyle = COLORS.plan; ctx.lineWidth = 2;
    ctx.beginPath(); ctx.arc(sx, sy, 10, 0, 2 * Math.PI); ctx.stroke();
  }
  // what the open request is about: where it is on the map
  const asked = model.authority && model.authority.request;
  if (asked && nodes[asked.object]) {
    const [sx, sy] = toScreen(nodes[asked.object].x, nodes[asked.object].y);
    const r = 12 + 4 * Math.sin(performance.now() / 200);
    ctx.strokeStyle = COLORS.requestTeleop; ctx.lineWidth = 3;
    ctx.beginPath(); ctx.arc(sx, sy, r, 0, 2 * Math.PI); ctx.stroke();
    label(`asks: ${asked.object}`, sx + 14, sy + 16, COLORS.requestTeleop);
    // the ring pulses while the request is open (a few redraws a second, not every frame)
    if (!pulse) pulse = setTimeout(() => { pulse = null; dirty = true; }, 150);
  }
  const good = intent && intent.last_good_place;
  if (good && nodes[good]) {
    const [sx, sy] = toScreen(nodes[good].x, nodes[good].y);
    ctx.strokeStyle = '#fff'; ctx.lineWidth = 1; ctx.setLineDash([2, 2]);
    ctx.beginPath(); ctx.arc(sx, sy, 9, 0, 2 * Math.PI); ctx.stroke(); ctx.setLineDash([]);
  }
  if (model.robot) {
    const { x, y, yaw } = model.robot;
    const [sx, sy] = toScreen(x, y);
    ctx.save(); ctx.translate(sx, sy); ctx.rotate(-yaw);
    ctx.fillStyle = '#fff'; ctx.strokeStyle = '#000'; ctx.lineWidth = 1;
    ctx.beginPath(); ctx.moveTo(12, 0); ctx.lineTo(-8, 7); ctx.lineTo(-8, -7); ctx.closePath(); ctx.fill(); ctx.stroke();
    ctx.restore();
  }
  stats.drawn = { ...counts, onScreen: onScreen.length, labels, edges: edgesDrawn, plan: planDrawn, asked: asked && nodes[asked.object] ? asked.object : null };
  stats.draws++;
  const ms = performance.now() - t0;
  stats.drawMs.push(ms); if (stats.drawMs.length > 600) stats.drawMs.shift();
  if (bench.until > performance.now()) bench.drawMs.push(ms);
}

// A label readable on the light (free) and the dark (unknown) parts of the map.
function label(text, x, y, color = '#fff') {
  ctx.font = 'bold 11px system-ui';
  ctx.lineWidth = 3; ctx.strokeStyle = 'rgba(0,0,0,.85)'; ctx.strokeText(text, x, y);
  ctx.fillStyle = color; ctx.fillText(text, x, y);
}

function frame() {
  if (dirty || bench.until > performance.now()) {
    dirty = false;
    draw();
    const now = Date.now();  // the server's clock too when the console runs on its machine
    for (const stamp of pendingStamps) {
      stats.graphLatencyMs.push(now - stamp);
      if (stats.graphLatencyMs.length > 1000) stats.graphLatencyMs.shift();
    }
    pendingStamps = [];
    for (const id of arrivedUndrawn) drawnAt.set(id, now);
    arrivedUndrawn = [];
    if (drawnAt.size > 20000) drawnAt.clear();
    if (bench.until > performance.now()) bench.frames++;
  }
  requestAnimationFrame(frame);
}

// pan, zoom, click
let drag = null;
canvas.addEventListener('mousedown', (e) => { drag = { x: e.offsetX, y: e.offsetY, cx: view.cx, cy: view.cy, moved: false }; });
canvas.addEventListener('mousemove', (e) => {
  if (!drag) return;
  const dx = e.offsetX - drag.x, dy = e.offsetY - drag.y;
  if (Math.abs(dx) + Math.abs(dy) > 3) drag.moved = true;
  view.cx = drag.cx - dx / view.scale; view.cy = drag.cy + dy / view.scale; view.auto = false; dirty = true;
});
canvas.addEventListener('mouseup', (e) => {
  const d = drag; drag = null;
  if (d && !d.moved) clickAt(e.offsetX, e.offsetY);
});
canvas.addEventListener('mouseleave', () => { drag = null; });
canvas.addEventListener('wheel', (e) => {
  e.preventDefault();
  const [wx, wy] = toWorld(e.offsetX, e.offsetY);
  view.scale = Math.min(400, Math.max(0.05, view.scale * Math.exp(-e.deltaY * 0.0015)));
  view.auto = false;
  const [nx, ny] = toWorld(e.offsetX, e.offsetY);
  view.cx += wx - nx; view.cy += wy - ny; dirty = true;
}, { passive: false });

function nodeAt(sx, sy, radius = 10) {
  let best = null, bestD = radius;
  for (const [id, n] of Object.entries(model.nodes)) {
    const [x, y] = toScreen(n.x, n.y);
    const d = Math.hypot(x - sx, y - sy);
    if (d <= bestD) { best = id; bestD = d; }
  }
  return best;
}

function clickAt(sx, sy) {
  const id = nodeAt(sx, sy);
  if (!id) return;
  const n = model.nodes[id];
  notice(`${id}: ${n.kind}${n.label ? ' ' + n.label : ''}${n.status ? ' (' + n.status + ')' : ''}`);
  if (model.canCommand) command({ type: 'release', level: 2, job: id }, `the autonomy's next job: ${id}`);
}

// -- commands -----------------------------------------------------------------------
async function command(body, what) {
  try {
    const r = await fetch('/api/console/command', {
      method: 'POST', headers: { 'Content-Type': 'application/json' },
      body: JSON.stringify({ ...body, console: CONSOLE_ID, name: NAME }),
    });
    const reply = await r.json().catch(() => ({}));
    if (r.status === 409 && model.role === 'supervisor' && !body.confirm && /"confirm": "take"/.test(reply.detail || '')) {
      // The headset's operator holds the robot: the supervisor may take it, deliberately.
      if (window.confirm(`The operator in the headset commands. Take the robot from them (${body.type})?`)) {
        return command({ ...body, confirm: 'take' }, what);
      }
    }
    if (!r.ok) {
      const why = Array.isArray(reply.detail) ? reply.detail.map((d) => `${d.loc.slice(-1)}: ${d.msg}`).join('; ') : reply.detail;
      notice(`${body.type}: ${why || r.status}`, true);
      return { ok: false, status: r.status, reply };
    }
    if (what) notice(what);
    if (reply.authority) { model.authority = { ...model.authority, ...reply.authority }; renderPanels(); }
    if (reply.estop) { model.estop = reply.estop; renderPanels(); }
    return { ok: true, status: r.status, reply };
  } catch (e) {
    notice(`${body.type}: ${e}`, true);
    return { ok: false, status: 0, reply: String(e) };
  }
}

// The record's head (file count and chain) as it grows, kept in this browser: what the
// robot's disk says later is checked against it (teleop record verify --head FILES:CHAIN).
function keepRecordHead(record) {
  if (!record) return;
  const kept = JSON.parse(localStorage.getItem('teleop-record-heads') || '{}');
  const was = kept[record.folder];
  if (!was || record.files >= was.files) kept[record.folder] = { files: record.files, head: record.head, at: Date.now() };
  localStorage.setItem('teleop-record-heads', JSON.stringify(kept));
  const el = $('record-head');
  if (el) { el.hidden = false; el.textContent = `record ${record.folder}: --head ${record.files}:${record.head}`; }
}

function notice(text, bad = false) {
  const el = $('hold');
  el.textContent = text;
  el.style.color = bad ? '#f66' : '#fb3';
}

function on(id, fn) { const el = $(id); if (el) el.addEventListener('click', fn); }
async function estop() {
  model.pressed = true;  // before the answer: the reset button must be there as soon as the stop is
  const r = await command({ type: 'estop' }, 'E-STOP pressed from this console');
  if (!r.ok) model.pressed = false;
  renderPanels();
}
on('estop', estop);
on('reset-estop', () => {
  if (window.confirm('Reset the stop this console pressed? The robot will not move by itself: the operator grips again.')) {
    command({ type: 'reset', confirm: 'reset' }, 'your stop is reset');
  }
});
on('take-over', () => command({ type: 'take_over' }, 'the operator commands'));
for (const level of [1, 2, 3]) on(`release-${level}`, () => command({ type: 'release', level }, `released to level ${level}`));
on('accept', () => answer('accept'));
on('decline', () => answer('decline'));
function answer(a) {
  const req = model.authority && model.authority.request;
  if (req) command({ type: 'answer', request: req.id, answer: a }, `request ${req.id}: ${a}`);
}
window.addEventListener('keydown', (e) => {
  if (e.key === 'Escape') estop();
  if (e.key === 'f' && e.target === document.body) fitAll();
});
function fitAll() {
  const m = model.map;
  if (m) fitTo(m.x0, m.y0, m.x0 + m.width * m.resolution, m.y0 + m.height * m.resolution); else fitToGraph();
}

// -- the panels -----------------------------------------------------------------------
function leaseText(lease) {
  if (lease.ours) return 'lease: this server';
  return lease.owner ? `lease: ${lease.owner} holds the robot` : `lease: free${lease.lost ? ` (lost: ${lease.lost})` : ''}`;
}
function renderPanels() {
  const a = model.authority, est = model.estop, c = model.control;
  const commander = a ? a.commander : (c ? c.mode : '-');
  setPill('commander', `commands: ${commander}`, commander === 'nobody' ? 'warn' : 'good');
  setPill('level', a ? `level ${a.level}` : 'no autonomy', '');
  setPill('link', a ? `link ${a.link}${a.returning ? ', returning' : ''}` : 'link -', a && a.link !== 'ok' ? 'warn' : '');
  const stopped = est && est.engaged;
  if (model.wasStopped && !stopped) model.pressed = false;  // reset (by us or the supervisor)
  model.wasStopped = stopped;
  setPill('estop-state', stopped ? `E-STOPPED by ${est.stops.map((x) => x.by).join(', ')}` : 'no stop', stopped ? 'alert' : 'good');
  $('reset-estop').hidden = !(stopped && (model.pressed || model.role === 'supervisor'));
  // A shared robot's lease: who may drive it (a handler's tablet may hold it).
  const lease = c && c.lease;
  $('lease-state').hidden = !lease;
  if (lease) {
    setPill('lease-state', leaseText(lease), lease.ours ? 'good' : 'alert');
  }
  if (c && c.hold && commander === 'operator') notice(`the operator's input is held: ${c.hold}`);
  $('authority-text').textContent = a
    ? `${commander} commands at level ${a.level}; operator page: ${c && c.holder ? c.holder : 'none'}`
    : 'this server runs without autonomy';
  // the request
  const req = a && a.request;
  $('request-card').hidden = !req;
  if (req) {
    $('request-text').textContent = `#${req.id}: ${req.reason}${req.object ? ' (' + req.object + ')' : ''}`;
    const pic = model.pictures[req.id] || model.pictures[String(req.id)];
    if (pic) $('request-picture').src = 'data:image/jpeg;base64,' + pic;
  }
  // intent and progress
  const it = model.intent;
  if (it) {
    $('intent-text').textContent = it.job
      ? `${it.job.behavior} ${it.job.target} from ${it.job.place}: reward ${it.job.reward} - cost ${it.job.cost} = ${it.job.value}`
        + (it.plan.length ? `; plan ${it.plan.map(([u, v, b]) => `${u} -${b}-> ${v}`).join(', ')}` : '')
      : (it.idle ? `idle: ${it.idle}` : 'no job');
    const p = it.progress;
    $('progress-text').textContent = `${p.places} places, ${p.frontiers_left} frontiers left, `
      + `hazards ${p.hazards_handled}/${p.hazards_found} handled, ${p.distance_m} m driven`;
  }
  // choices (level 2 and 3)
  const jobs = $('jobs');
  if (jobs) {
    jobs.replaceChildren(...((a && a.jobs) || []).map((j) => li(`${j.behavior} ${j.target}: ${j.reward} - ${j.cost} = ${j.value}`,
      () => command({ type: 'release', level: 2, job: j.target }, `the autonomy's next job: ${j.target}`))));
    $('behaviors').replaceChildren(...(model.behaviors || []).map((b) => li(`${b.behavior} -> ${b.target} (cost ${b.cost})`,
      () => command({ type: 'select_behavior', level: 3, target: b.target, behavior: b.behavior }, `${b.behavior} ${b.target}`))));
  }
  // links
  $('links-text').textContent = (model.links || []).map((l) =>
    `${l.name}${l.holder ? ' (operator)' : ''}: ${l.connected ? '' : 'not connected, '}`
    + `rtt ${l.rtt_ms ?? '-'} ms, ${l.fps ?? '-'} fps, g2g ${l.g2g_ms ? Math.round(l.g2g_ms.p50) + '/' + Math.round(l.g2g_ms.p95) : '-'} ms, `
    + `loss ${l.loss != null ? (100 * l.loss).toFixed(1) + ' %' : '-'}${l.quality ? ', ' + l.quality : ''}`).join('\n') || 'no page connected';
}

function setPill(id, text, cls) { const el = $(id); el.textContent = text; el.className = 'pill' + (cls ? ' ' + cls : ''); }
function li(text, onclick) { const el = document.createElement('li'); el.textContent = text; el.onclick = onclick; return el; }

// -- the timeline ---------------------------------------------------------------------
function addTimeline(tl) {
  if (!tl) return;
  const list = $('timeline');
  tl.entries.forEach((e, i) => {
    const index = tl.first + i;
    if (index < model.timelineNext) return;
    model.timelineNext = index + 1;
    model.timeline.push(e);
    if (matches(e)) list.prepend(timelineItem(e));
  });
  while (model.timeline.length > 5000) model.timeline.shift();
  while (list.children.length > 500) list.lastChild.remove();
}
function describe(e) {
  const at = new Date(e.time * 1000).toLocaleTimeString();
  if (e.kind === 'authority') {
    return `${at} ${e.event}${e.accepted ? '' : ' REFUSED'} by ${e.source}: ${e.reason}`
      + ` -> ${e.commander} commands, level ${e.level}`;
  }
  const rest = Object.entries(e).filter(([k]) => !['time', 'kind'].includes(k))
    .map(([k, v]) => `${k}=${typeof v === 'object' ? JSON.stringify(v, rounded) : rounded(k, v)}`).join(' ');
  return `${new Date(e.time * 1000).toLocaleTimeString()} ${e.kind} ${rest}`;
}
function rounded(k, v) { return typeof v === 'number' && !Number.isInteger(v) ? +v.toFixed(2) : v; }
function timelineItem(e) {
  const el = document.createElement('li');
  el.textContent = describe(e);
  if (e.kind === 'authority') el.className = 'authority';
  return el;
}
function matches(e) {
  const f = $('timeline-filter').value.trim().toLowerCase();
  return !f || describe(e).toLowerCase().includes(f);
}
$('timeline-filter').addEventListener('input', () => {
  $('timeline').replaceChildren(...model.timeline.filter(matches).slice(-500).reverse().map(timelineItem));
});

// -- for tests and the benchmark ------------------------------------------------------
const bench = { until: 0, frames: 0, drawMs: [] };
function percentile(xs, p) {
  if (!xs.length) return null;
  const s = [...xs].sort((a, b) => a - b);
  return s[Math.min(s.length - 1, Math.floor((p / 100) * s.length))];
}
window.teleopConsole = {
  model, stats, view, command,
  screenOf(id) {
    const n = model.nodes[id]; if (!n) return null;
    const [x, y] = toScreen(n.x, n.y); const r = canvas.getBoundingClientRect();
    return [r.left + x, r.top + y];
  },
  centreOn(id) { const n = model.nodes[id]; if (n) { view.cx = n.x; view.cy = n.y; dirty = true; } },
  // Redraw every frame for `ms` while panning: the frame rate a supervisor gets on this graph.
  measureFrames(ms) {
    return new Promise((resolve) => {
      const start = performance.now();
      bench.until = start + ms; bench.frames = 0; bench.drawMs = [];
      const pan = setInterval(() => { view.cx += 0.05; }, 16);
      setTimeout(() => {
        clearInterval(pan);
        const took = bench.drawMs;
        resolve({ fps: bench.frames / (ms / 1000), draw_ms_p50: percentile(took, 50), draw_ms_p95: percentile(took, 95) });
      }, ms + 50);
    });
  },
  drawnAt(id) { return drawnAt.get(id) ?? null; },
  latency() { return { p50: percentile(stats.graphLatencyMs, 50), p95: percentile(stats.graphLatencyMs, 95), n: stats.graphLatencyMs.length }; },
};

$('video').src = '/api/console/video.mjpg';
connect();
requestAnimationFrame(frame);
