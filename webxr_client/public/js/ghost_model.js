// The gripper's ghost, without three.js (tested with Node): the server's clutch
// retargeting (ik/retarget.py) with the numbers the server sends, the correction by the
// server's own answer, and where a point of the body lands in each camera eye. The page
// draws the ghost where the arm is commanded to be, the moment the hand moves, a
// sixth of a second or more before the video can show the arm there.

// -- 3-vectors and 3x3 matrices (arrays of rows) ---------------------------------------
export const add = (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
export const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
export const scale = (a, k) => [a[0] * k, a[1] * k, a[2] * k];
export const norm = (a) => Math.hypot(a[0], a[1], a[2]);
export const mv = (m, v) => m.map((r) => r[0] * v[0] + r[1] * v[1] + r[2] * v[2]);
export const tr = (m) => [0, 1, 2].map((i) => [m[0][i], m[1][i], m[2][i]]);
export const mm = (a, b) => a.map((r) => [0, 1, 2].map((j) => r[0] * b[0][j] + r[1] * b[1][j] + r[2] * b[2][j]));
export const rows = (flat) => [flat.slice(0, 3), flat.slice(3, 6), flat.slice(6, 9)];

// As ik/rotations.py: a unit quaternion [x, y, z, w] as a rotation matrix.
export function quatToMatrix(q) {
  const n = Math.hypot(...q);
  const [x, y, z, w] = q.map((v) => v / n);
  return [
    [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
  ];
}

export function logSO3(r) {
  const c = Math.max(-1, Math.min(1, (r[0][0] + r[1][1] + r[2][2] - 1) / 2));
  const angle = Math.acos(c);
  const w = [r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1]];
  if (angle < 1e-9) return scale(w, 0.5);
  if (Math.PI - angle < 1e-6) {
    // Half a turn: the axis from the symmetric part.
    const k = [0, 1, 2].reduce((a, i) => (r[i][i] > r[a][a] ? i : a), 0);
    const axis = [0, 1, 2].map((i) => (r[i][k] + (i === k ? 1 : 0)) / 2);
    return scale(axis, angle / norm(axis));
  }
  return scale(w, angle / (2 * Math.sin(angle)));
}

export function expSO3(v) {
  const angle = norm(v);
  if (angle < 1e-12) return [[1, 0, 0], [0, 1, 0], [0, 0, 1]];
  const [x, y, z] = scale(v, 1 / angle), c = Math.cos(angle), s = Math.sin(angle), t = 1 - c;
  return [
    [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
    [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
    [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
  ];
}

// As Workspace.clamp: the nearest allowed tool position and why it moved (null: it did not).
export function clampWorkspace(ws, point) {
  let p = [...point], reason = null;
  const d = sub(p, ws.shoulder), dist = norm(d);
  if (dist > ws.reach) { p = add(ws.shoulder, scale(d, ws.reach / dist)); reason = 'beyond reach'; }
  if (p[2] < ws.floor_z) { p[2] = ws.floor_z; reason = 'below the floor limit'; }
  if (p.every((v, i) => v > ws.keepout_min[i] && v < ws.keepout_max[i])) {
    const toMin = sub(p, ws.keepout_min), toMax = sub(ws.keepout_max, p);
    const lo = toMin.indexOf(Math.min(...toMin)), hi = toMax.indexOf(Math.min(...toMax));
    if (toMin[lo] < toMax[hi]) p[lo] = ws.keepout_min[lo]; else p[hi] = ws.keepout_max[hi];
    reason = 'inside the body keep-out';
  }
  return { p, reason };
}

// As ClutchRetargeter.target: the controller's motion since the press (hand0) moves the
// tool from where it was then (tool0: {p, r}), in the robot's axes, scaled and clamped.
export function retarget(def, hand0, tool0, hand) {
  const f = def.frame;
  const dp = scale(sub(mv(f, hand.p), mv(f, hand0.p)), def.translation_scale);
  const inRobot = (q) => mm(mm(f, quatToMatrix(q)), tr(f));
  const dr = expSO3(scale(logSO3(mm(inRobot(hand.q), tr(inRobot(hand0.q)))), def.rotation_scale));
  const { p, reason } = clampWorkspace(def.workspace, add(tool0.p, dp));
  return { p, r: mm(dr, tool0.r), clamp: reason };
}

// A body-frame point in one eye's frame (x forward, y left, z up), from the cameras' mount.
export function bodyToEye(mount, eye, point) {
  return mv(tr(mount.rotation), sub(point, eye === 0 ? mount.left : mount.right));
}

// The eye's frame in the dome's axes (x right, y up, looking along -z; domes.js).
export const eyeToDome = (e) => [-e[1], e[2], -e[0]];

// Where a direction in the eye's frame lands in that eye's image (pixels, y down), or null
// outside the lens: r = f * d(theta), as LensModel and domes.js's lensUV (an "equirect"
// eye, the server's VR180: longitude and latitude at `focal` pixels a radian).
export function eyePixel(lens, e) {
  const n = norm(e);
  if (n < 1e-9) return null;
  if (lens.model === 'equirect') {
    const lon = Math.atan2(-e[1], e[0]), lat = Math.asin(Math.max(-1, Math.min(1, e[2] / n)));
    if (Math.abs(lon) > (lens.fov_deg * Math.PI) / 360 + 1e-6) return null;
    return [lens.cx + lens.focal * lon, lens.cy - lens.focal * lat];
  }
  const theta = Math.acos(Math.max(-1, Math.min(1, e[0] / n)));
  if (theta > (lens.fov_deg * Math.PI) / 360 + 1e-6) return null;
  let d = theta;
  (lens.distortion || []).forEach((k, i) => { d += k * theta ** (2 * i + 3); });
  const r = lens.focal * d, phi = Math.atan2(e[2], -e[1]); // x right = -y_eye, up = z_eye
  return [lens.cx + r * Math.cos(phi), lens.cy - r * Math.sin(phi)];
}

// How long after the press the page waits for the server to say it engaged (ms): past
// that, a press the server did not take (grip again, a hold) shows the arm where it holds.
export const ENGAGE_GRACE_MS = 400;
export const GRIP_PRESSED = 0.5; // as teleop_server.control_loop

// The ghost's pose each frame: predicted from the hand while the grip is held (the same
// retargeting as the server, anchored where the server last said the arm is), moved by
// what the server's answer to an earlier unclamped sample says the prediction got wrong
// (an anchor a little off); where the server says the arm goes otherwise (not engaged, or a
// joint limit, which only the server's IK knows).
export class GhostPredictor {
  constructor() {
    this.def = null;
    this.server = null; // the newest arm_pose message
    this.anchor = null; // { hand0, tool0, t } since the press
    this.history = []; // [{ t, p }]: what was predicted for the sample sent at t
    this.offset = [0, 0, 0];
    this.stoppedFor = null; // the hand's ask (predicted point) for which the server said the arm stopped
  }

  setDefinition(retargetDef) { this.def = retargetDef; }

  onServer(msg) {
    this.server = msg;
    if (!this.anchor || !msg.engaged || msg.t == null || !msg.target) return;
    const h = this.history.find((x) => x.t === msg.t);
    // Only an answer neither side clamped says how far off the anchor is: two points
    // pushed onto the workspace's edge differ by where each was pushed from.
    if (h && !h.clamp && !msg.clamp) this.offset = add(h.offset, sub(msg.target, h.p));
  }

  // hand: { p, q, grip } in the XR reference space, or null; t: the `t` of the pose the
  // page sends this frame; commanding: this page is the operator's.
  update(hand, t, commanding) {
    const s = this.server;
    if (!this.def || !s) return null;
    const held = !!hand && commanding && hand.grip >= GRIP_PRESSED;
    if (!held) { this.anchor = null; this.history = []; this.offset = [0, 0, 0]; this.stoppedFor = null; }
    else if (!this.anchor) this.anchor = { hand0: hand, tool0: { p: s.goal.p, r: rows(s.goal.r) }, t };
    const waitedOut = this.anchor && !s.engaged && t - this.anchor.t > ENGAGE_GRACE_MS;
    if (!this.anchor || waitedOut) {
      return { p: s.goal.p, r: rows(s.goal.r), predicted: false, clamp: null };
    }
    // The correction moves the anchor, before the clamp: the ghost never leaves the
    // workspace the server clamps its own target to.
    const tool0 = { p: add(this.anchor.tool0.p, this.offset), r: this.anchor.tool0.r };
    const pr = retarget(this.def, this.anchor.hand0, tool0, hand);
    this.history.push({ t, p: pr.p, clamp: pr.clamp, offset: this.offset });
    while (this.history.length && this.history[0].t < t - 2000) this.history.shift();
    // A clamp, a limit or a block, the arm stopped, and the hand still asking for what
    // that answer was about: the ghost shows where the arm stopped (an answer about where
    // the hand was before it moved on says nothing about where the arm goes now).
    // Once taken, kept while the hand asks for the same place, so an IK that creeps at
    // the edge of its reach does not make the ghost flicker between the two.
    const sameAsk = !!s.target && norm(sub(pr.p, s.target)) < 0.01;
    if (!s.engaged || !s.why || (this.stoppedFor && norm(sub(pr.p, this.stoppedFor)) >= 0.01)) this.stoppedFor = null;
    if (!this.stoppedFor && s.engaged && s.why && s.settled && sameAsk) this.stoppedFor = pr.p;
    const limited = !!this.stoppedFor;
    if (limited) return { p: s.goal.p, r: rows(s.goal.r), predicted: false, clamp: pr.clamp };
    return { p: pr.p, r: pr.r, predicted: true, clamp: pr.clamp };
  }
}

// How visible the ghost is: clear while it is ahead of the arm the video shows, gone
// once the video has caught up. measuredThen: the measured tool point about one video
// latency ago (what the picture shows now).
export function ghostOpacity(ghostP, measuredThen, on = true) {
  if (!on || !ghostP || !measuredThen) return 0;
  const d = norm(sub(ghostP, measuredThen));
  const a = Math.max(0, Math.min(1, (d - 0.005) / 0.025));
  return 0.7 * a * a * (3 - 2 * a);
}

// The HUD's line: why the arm will not be where the hand asks (a clamp, a limit, blocked,
// a hold), or whether the arm is still on its way to the ghost.
export function ghostText(on, ghost, server, aheadM) {
  if (!on) return 'off (H)';
  if (!ghost || !server) return 'waiting for the arm';
  if (ghost.clamp) return `STOPPED at the workspace edge (${ghost.clamp})`;
  if (server.why) return server.why.startsWith('holding') ? server.why : server.why.replace(/^stopped/, 'STOPPED');
  // Words that change only with the state: the panel in front of the eyes is redrawn
  // (and uploaded as a texture) on every change, which a number would make every frame.
  return aheadM > 0.03 ? 'arm on its way' : 'arm there';
}

const key = (operator) => `teleop.ghost.${operator}`;
export const loadGhostOn = (storage, operator) => storage.getItem(key(operator)) !== 'off';
export const saveGhostOn = (storage, operator, on) => storage.setItem(key(operator), on ? 'on' : 'off');
