// What the operator does, as pose messages: the headset's controllers and head every
// XR frame, or the desktop fallback's keyboard and mouse as a virtual controller.
// Both produce exactly the same wire format (teleop_server/messages.py).

const nowMs = () => performance.timeOrigin + performance.now();
const finite = (a) => a.every((x) => Number.isFinite(x));

export class PoseSender {
  constructor(link) { this.link = link; this.seq = 0; this.lastT = 0; }

  send(hands, head, source) {
    let t = nowMs();
    if (t <= this.lastT) t = this.lastT + 0.001; // strictly increasing, even within one ms
    this.lastT = t;
    const msg = { type: 'pose', seq: ++this.seq, t, source, hands };
    if (head) msg.head = head;
    return this.link.sendPose(msg);
  }
}

function poseOf(transform) {
  const p = transform.position, o = transform.orientation;
  const out = { p: [p.x, p.y, p.z], q: [o.x, o.y, o.z, o.w] };
  return finite(out.p) && finite(out.q) ? out : null;
}

// One XR frame's controllers and head. Buttons (xr-standard): 0 trigger, 1 squeeze,
// 3 thumbstick press, 4 A/X, 5 B/Y; axes 2, 3 the thumbstick.
export function readXRFrame(frame, refSpace, session) {
  const hands = {};
  for (const src of session.inputSources) {
    if (!src.gripSpace || (src.handedness !== 'left' && src.handedness !== 'right')) continue;
    const pose = frame.getPose(src.gripSpace, refSpace);
    if (!pose) continue;
    const base = poseOf(pose.transform);
    if (!base) continue;
    const gp = src.gamepad;
    const buttons = gp ? gp.buttons.map((b) => b.pressed) : [];
    hands[src.handedness] = {
      ...base,
      trigger: gp && gp.buttons[0] ? gp.buttons[0].value : 0,
      grip: gp && gp.buttons[1] ? gp.buttons[1].value : 0,
      buttons: buttons.slice(0, 16),
      axes: gp ? Array.from(gp.axes).slice(0, 8).map((a) => Math.max(-1, Math.min(1, a))) : [],
    };
  }
  const viewer = frame.getViewerPose(refSpace);
  return { hands, head: viewer ? poseOf(viewer.transform) : null };
}

// Rising edges of named buttons, so one press is one action.
export class ButtonEdges {
  constructor() { this.prev = {}; }
  pressed(key, down) {
    const was = this.prev[key];
    this.prev[key] = down;
    return down && !was;
  }
}

// The desktop fallback: a virtual right controller in front of a virtual head.
export class DesktopController {
  constructor() {
    this.hand = [0.25, 1.2, -0.4]; // m, WebXR local-floor
    this.keys = new Set();
    this.mouseGrip = false;
    this.gripperClosed = false;
    this.speed = 0.25; // m/s of the virtual hand
    this.last = performance.now();
  }

  attach(target, onAction) {
    target.addEventListener('keydown', (e) => {
      const k = e.key.toLowerCase();
      if (e.target && ['INPUT', 'SELECT', 'TEXTAREA'].includes(e.target.tagName)) return;
      if (!this.keys.has(k)) {
        if (k === 'g') this.gripperClosed = !this.gripperClosed;
        onAction(k);
      }
      this.keys.add(k);
      if (k === ' ') e.preventDefault();
    });
    target.addEventListener('keyup', (e) => this.keys.delete(e.key.toLowerCase()));
    target.addEventListener('blur', () => { this.keys.clear(); this.mouseGrip = false; });
  }

  attachMouse(el) {
    el.addEventListener('mousedown', () => { this.mouseGrip = true; });
    window.addEventListener('mouseup', () => { this.mouseGrip = false; });
    el.addEventListener('mousemove', (e) => {
      if (!this.mouseGrip) return;
      // Dragging moves the hand in the view plane: 1 px = 1 mm.
      this.hand[0] += e.movementX * 0.001;
      this.hand[1] -= e.movementY * 0.001;
    });
  }

  sample() {
    const t = performance.now();
    const dt = Math.min(0.1, (t - this.last) / 1000);
    this.last = t;
    const k = this.keys, d = this.speed * dt;
    if (k.has('i')) this.hand[2] -= d;
    if (k.has('k')) this.hand[2] += d;
    if (k.has('j')) this.hand[0] -= d;
    if (k.has('l')) this.hand[0] += d;
    if (k.has('u')) this.hand[1] += d;
    if (k.has('o')) this.hand[1] -= d;
    const grip = k.has(' ') || this.mouseGrip ? 1 : 0;
    const fwd = (k.has('w') ? 1 : 0) - (k.has('s') ? 1 : 0);
    const turn = (k.has('a') ? 1 : 0) - (k.has('d') ? 1 : 0);
    const ident = [0, 0, 0, 1];
    return {
      hands: {
        right: { p: [...this.hand], q: ident, grip, trigger: this.gripperClosed ? 1 : 0, buttons: [], axes: [] },
        // The base as a left thumbstick: y forward is negative, x right positive.
        left: { p: [-0.25, 1.2, -0.4], q: ident, grip: 0, trigger: 0, buttons: [], axes: [0, 0, -turn, -fwd] },
      },
      head: { p: [0, 1.6, 0], q: ident },
    };
  }
}
