// The headset page. In a headset: Enter VR puts each eye on its camera's fisheye dome
// (head rotation rendered here, at the headset's rate), the right controller moves the
// arm while its grip is held, the left thumbstick or the foot pedal drives the base.
// Without a headset: the desktop fallback shows the stereo video and maps keys and the
// mouse onto the same messages.
import * as THREE from 'three';
import { adjustComfort, clampComfort, comfortText, domePose, loadComfort, saveComfort } from './comfort.js';
import { RADIUS as DOME_RADIUS, makeDome } from './domes.js';
import { Hud, leaseAction } from './hud.js';
import { ButtonEdges, DesktopController, PoseSender, readXRFrame } from './input.js';
import { Link } from './link.js';
import { renderFleet, switchTarget } from './fleet_switch.js';
import { AudioBench, PushToTalk, RobotAudio } from './audio.js';
import { GhostOverlay, GhostView, ghostPixels } from './ghost.js';
import { GhostPredictor, ghostOpacity, ghostText, loadGhostOn, norm, saveGhostOn, sub } from './ghost_model.js';
import { VideoPath } from './media_layer.js';

const params = new URLSearchParams(location.search);
// The token leaves the address bar (and so the history) at once; the API then takes it
// from a header (or from the cookie that the printed URL set).
const token = params.get('token') || sessionStorage.getItem('teleop-token') || '';
if (params.get('token')) {
  sessionStorage.setItem('teleop-token', token);
  params.delete('token');
  history.replaceState(null, '', `${location.pathname}${params.size ? `?${params}` : ''}${location.hash}`);
}
const name = params.get('name') || 'operator';

const video = document.getElementById('video');
const hud = new Hud();
const link = new Link({ token, name, video, wantControl: params.get('watch') === null,
                        sharedClock: params.get('clock') === 'shared' });
// The latency bench's picture quality: every Nth decoded frame's luma kept (`keepluma=N`).
link.keepLumaEvery = Number(params.get('keepluma')) || 0;
const sender = new PoseSender(link);
const desktop = new DesktopController();
const edges = new ButtonEdges();
// The domes' comfort settings, kept in this browser for this operator's name.
let comfort = loadComfort(localStorage, name);
let comfortChanged = false;
const CONVERGENCE_STEPS = [0, 0.5, 1, 2, 5];
hud.update({ comfort: comfortText(comfort) });

// --- rendering -------------------------------------------------------------------
const canvas = document.getElementById('xr-canvas');
const renderer = new THREE.WebGLRenderer({ canvas, antialias: false });
renderer.setPixelRatio(1);
renderer.xr.enabled = true;
renderer.xr.setReferenceSpaceType('local-floor');
const scene = new THREE.Scene();
const camera = new THREE.PerspectiveCamera(90, 1, 0.05, 100);
camera.layers.enable(1); // outside XR the page camera shows the left eye's dome
scene.add(camera);
camera.add(hud.panel);
const texture = new THREE.VideoTexture(video);
texture.colorSpace = THREE.SRGBColorSpace;
texture.minFilter = THREE.LinearFilter;
texture.generateMipmaps = false;
let domes = [];

function buildDomes(info) {
  for (const d of domes) { scene.remove(d); d.geometry.dispose(); }
  domes = [0, 1].map((eye) => makeDome(texture, (eye && info.lens_right) || info.lens, eye, info.width));
  for (const d of domes) scene.add(d);
  videoPath.setDomes(domes);
}

// In a headset with WebXR layers and a VR180 stream, the compositor draws the video
// (media_layer.js) and the domes are hidden; otherwise the domes draw it.
const videoPath = new VideoPath(renderer, video, params, (notice) => hud.update({ notice }));
let sessionFrames = 0; // XR frames of this session: three.js's layer exists once it has drawn one

link.addEventListener('video-info', (e) => {
  buildDomes(e.detail);
  if (sessionFrames > 1) videoPath.choose(xrSession, e.detail);
});

// --- the gripper's ghost: where the arm is commanded to be, ahead of the video -----------
const predictor = new GhostPredictor();
const ghostView = new GhostView(scene);
const ghostOverlay = new GhostOverlay(video);
let ghostOn = loadGhostOn(localStorage, name);
let armShape = null, lastArmPose = null, ghost = null, ghostOpacityNow = 0;
const measuredSeen = []; // [page ms, measured tool point]: what the video shows one latency later
const ghostFrames = []; // recent frames, for diagnostics: hand, ghost, the left eye's ghost in the scene
const ghostSteps = []; // frames where the hand jumped and the ghost with it (motion-to-ghost)
const ghostToggle = document.getElementById('ghost-on');
ghostToggle.checked = ghostOn;
function setGhostOn(on) { ghostOn = on; ghostToggle.checked = on; saveGhostOn(localStorage, name, on); }
ghostToggle.onchange = () => setGhostOn(ghostToggle.checked);
link.addEventListener('arm-info', (e) => {
  predictor.setDefinition(e.detail.retarget);
  armShape = e.detail.gripper;
  ghostView.setShape(armShape);
});
link.addEventListener('arm-pose', (e) => {
  lastArmPose = e.detail;
  predictor.onServer(e.detail);
  measuredSeen.push([performance.now(), e.detail.measured.p]);
  while (measuredSeen.length > 240) measuredSeen.shift();
});

// The measured tool point the picture shows now: the one heard about a glass-to-glass ago.
function measuredOnScreen() {
  const lag = (lastTelemetry && lastTelemetry.glass_to_glass_ms && lastTelemetry.glass_to_glass_ms.p50) || 150;
  const then = performance.now() - lag;
  let best = null;
  for (const [t, p] of measuredSeen) { if (t <= then) best = p; else break; }
  return best || (measuredSeen.length ? measuredSeen[0][1] : null);
}

// One frame of the ghost from the right hand (XR or the desktop's virtual controller);
// t is the `t` the pose sender gave this frame's sample.
function updateGhost(hand, t) {
  const before = ghost;
  ghost = predictor.update(hand, t, !!hud.state.you);
  if (!ghost) return null;
  const onScreen = measuredOnScreen();
  ghostOpacityNow = ghostOpacity(ghost.p, onScreen, ghostOn && hasArm());
  const behind = onScreen ? norm(sub(ghost.p, onScreen)) : 0;
  const text = hasArm() ? ghostText(ghostOn, ghost, lastArmPose, behind) : 'no arm on this robot';
  if (text !== hud.state.ghost) hud.update({ ghost: text });
  return before;
}

// --- audio (a server with --audio) -------------------------------------------------
const robotAudio = new RobotAudio();
const talk = new PushToTalk(link);
link.addEventListener('audio', (e) => robotAudio.attach(e.detail));
setInterval(() => {
  if (!robotAudio.playing) return;
  robotAudio.measure();
  hud.update({ audioLevel: robotAudio.level, talking: talk.talking, ...(talk.error ? { notice: talk.error } : {}) });
}, 100);
let triggerTalking = false;
// After the microphone was closed for the operator (the link went, the page lost focus
// or was hidden, the VR session ended), talking again takes a fresh press: a key or a
// trigger still held from before opens nothing.
let talkBlocked = false;
function pushToTalk(down) {
  robotAudio.resume();
  if (down && talkBlocked) return;
  if (down) talk.down(); else talk.up();
}
function releaseTalk(why) {
  if (!talk.talking && !talkLatched && !triggerTalking) return;
  talkLatched = false;
  talkBlocked = true;
  talk.up();
  hud.update({ notice: `microphone closed: ${why}; press again to talk` });
}
window.addEventListener('blur', () => releaseTalk('the page lost focus'));
window.addEventListener('pagehide', () => releaseTalk('the page was left'));
document.addEventListener('visibilitychange', () => { if (document.hidden) releaseTalk('the page was hidden'); });
link.addEventListener('state', (e) => { if (e.detail.state !== 'connected') releaseTalk(`the link is ${e.detail.state}`); });
// A person found: the request card offers talking as well as handling (accept, and the
// microphone stays open until "Stop talking").
const talkButton = document.getElementById('talk');
const stopTalking = document.getElementById('stop-talking');
let talkLatched = false;
talkButton.onclick = () => { if (hud.state.request) act('accept'); talkBlocked = false; talkLatched = true; pushToTalk(true); };
stopTalking.onclick = () => { talkLatched = false; pushToTalk(false); };
setInterval(() => {
  const req = hud.state.request;
  talkButton.hidden = !(robotAudio.playing && req && /person/.test(req.reason || ''));
  stopTalking.hidden = !talkLatched;
}, 250);
window.addEventListener('keydown', (e) => { if (e.key.toLowerCase() === 'v' && !e.repeat) { talkBlocked = false; pushToTalk(true); } });
window.addEventListener('keyup', (e) => { if (e.key.toLowerCase() === 'v' && !talkLatched) pushToTalk(false); });

// --- another robot of the fleet ---------------------------------------------------
function switchRobot(name) {
  const target = switchTarget(lastTelemetry && lastTelemetry.fleet, name, location.href);
  link.close();  // this robot holds: its operator gone
  setTimeout(() => { location.href = target; }, 0);  // once the caller has its answer
  return target;
}

// --- messages from the server ----------------------------------------------------
let lastTelemetry = null;
link.addEventListener('message', (e) => {
  const m = e.detail;
  if (m.type === 'telemetry') {
    lastTelemetry = m;
    renderFleet(document.getElementById('fleet-robots'), m.fleet, switchRobot);
    const a = m.authority;
    hud.update({
      mode: a ? `${a.commander}${a.commander === 'autonomy' ? ` L${a.level}` : ''}${a.estopped ? ' (E-STOP)' : ''}`
        : m.mode,
      holder: m.holder, you: m.you, latency: m.glass_to_glass_ms,
      arm: armState(m),
      base: m.base_waiting_for_neutral ? `${m.base_waiting_for_neutral}: back to neutral to drive`
        : `${m.base_source} ${m.base_velocity.map((v) => v.toFixed(2)).join(' / ')}`,
      frameAge: m.frame_age_ms, hold: m.hold, estop: m.estop, recording: m.recording, audio: m.audio, lease: m.lease,
      linkQuality: m.link, pageLink: link.stats.inbound, poseLink: link.stats.poseLink,
      request: a && a.request ? a.request : null,
      autonomy: a && a.autonomy ? (a.autonomy.job ? `${a.autonomy.job.behavior} ${a.autonomy.job.target}`
        : a.autonomy.idle) : '-',
    });
    updateJobs(a && a.jobs);
    updateLeaseButton(m.lease);
  } else if (m.type === 'lease') {
    hud.update({ lease: m, notice: m.ours ? `the lease is the server's again (${m.by})` : hud.state.notice });
  } else if (m.type === 'control_lost') {
    hud.update({ notice: `${m.by} took control` });
  } else if (m.type === 'control') {
    hud.update({ you: m.you, holder: m.holder, notice: m.you ? 'you have control' : hud.state.notice });
  } else if (m.type === 'handover_request') {
    hud.update({ request: m, notice: `request: ${m.reason}` });
  } else if (m.type === 'authority') {
    hud.update({ notice: m.reason });
  } else if (m.type === 'operator_lost') {
    hud.update({ notice: 'link to the robot lost: the robot holds' });
  } else if (m.type === 'operator_back') {
    hud.update({ notice: 'link back: grip again to move the arm' });
  } else if (m.type === 'estop') {
    hud.update({ estop: m, notice: m.engaged ? `E-STOP by ${m.stops.map((x) => x.by).join(', ')}` : 'e-stop reset' });
  } else if (m.type === 'power') {
    hud.update({ notice: m.on ? `robot powered and standing (${m.by})` : `robot sitting, power off (${m.by})` });
  } else if (m.type === 'video_stale') {
    hud.update({ notice: `video ${m.age_ms.toFixed(0)} ms old: the robot holds` });
  } else if (m.type === 'faults') {
    const f = Object.entries(m.faults).map(([k, v]) => `${k}: ${v}`).join('; ');
    hud.update({ notice: f ? `FAULT ${f}` : 'all loops running' });
  } else if (m.type === 'error' || m.type === 'notice') {
    hud.update({ notice: m.message });
  }
  window.teleop.events.push(m);
  if (window.teleop.events.length > 500) window.teleop.events.shift();
});
link.addEventListener('state', (e) => hud.update({ link: e.detail.state,
  notice: e.detail.state === 'error' ? e.detail.detail : hud.state.notice }));
setInterval(() => hud.update({ rtt: link.rtt, fps: link.stats.fps }), 500);

// What the robot can do (its capabilities in the telemetry); a robot without an arm
// gets no ghost and no arm state beyond saying so.
const hasArm = () => !(lastTelemetry && lastTelemetry.capabilities && lastTelemetry.capabilities.arm === false);

function armState(m) {
  if (m.capabilities && m.capabilities.arm === false) return 'this robot has no arm';
  if (m.arm_engaged) return 'following the controller';
  if (m.hold) return `holding (${m.hold})`;
  if (m.you && m.grip_again) return 'holding: release the grip, then grip again';
  if (m.you && !m.gripper_follows) return 'gripper waits: bring the trigger to its opening';
  return 'holding';
}

// --- actions (keys, buttons, controller buttons) ---------------------------------
function act(action) {
  const req = hud.state.request;
  if (action === 'take') link.sendControl({ type: 'take_control' });
  else if (action === 'release') link.sendControl({ type: 'release_control' });
  else if (action === 'stop') link.sendControl({ type: 'estop' });
  else if (action === 'reset') {
    // Deliberate: a reset is confirmed, and it resumes nothing by itself.
    if (window.confirm('Reset your E-STOP? The robot stays still until you grip again and drive.')) {
      link.sendControl({ type: 'reset', confirm: 'reset' });
    }
  }
  else if (action.startsWith('level')) link.sendControl({ type: 'release_to_autonomy', level: Number(action.slice(5)) });
  else if ((action === 'accept' || action === 'decline') && req) {
    link.sendControl({ type: 'handover_answer', request: req.id, answer: action });
    hud.update({ request: null });
  }
}
const KEY_ACTIONS = { t: 'take', r: 'release', y: 'accept', n: 'decline', escape: 'stop',
                      1: 'level1', 2: 'level2', 3: 'level3' };
desktop.attach(window, (k) => {
  if (KEY_ACTIONS[k]) act(KEY_ACTIONS[k]);
  else if (k === 'h') setGhostOn(!ghostOn);
});
desktop.attachMouse(video);
document.getElementById('take-control').onclick = () => act('take');
document.getElementById('release-control').onclick = () => act('release');
document.getElementById('accept').onclick = () => act('accept');
for (const n of [1, 2, 3]) document.getElementById(`release-${n}`).onclick = () => act(`level${n}`);
document.getElementById('estop').onclick = () => act('stop');
document.getElementById('reset-estop').onclick = () => act('reset');
// Powering a real robot is deliberate too; a simulated one is always standing.
document.getElementById('power-on').onclick = () => {
  if (window.confirm('Power on the robot and stand it up?')) link.sendControl({ type: 'power', on: true });
};
document.getElementById('power-off').onclick = () => link.sendControl({ type: 'power', on: false });
// A shared robot's lease is taken only by a person who knows from whom: confirmed, and
// naming the holder shown, so that a lease that changed hands meanwhile is not taken.
const leaseButton = document.getElementById('take-lease');
function updateLeaseButton(lease) {
  const label = leaseAction(lease);
  leaseButton.hidden = !label;
  if (label) { leaseButton.textContent = label; leaseButton.dataset.from = lease.owner || ''; }
}
leaseButton.onclick = () => {
  const from = leaseButton.dataset.from || null;
  const ask = from ? `Take the lease from ${from}? ${from} will no longer command the robot.`
    : 'Acquire the robot\'s lease? It is free.';
  if (window.confirm(ask)) link.sendControl({ type: 'lease', from });
};
const jobSelect = document.getElementById('job-select');
jobSelect.onchange = () => {
  if (jobSelect.value) link.sendControl({ type: 'select_job', job: jobSelect.value });
  jobSelect.value = '';
};
function updateJobs(jobs) {
  const want = (jobs || []).map((j) => `${j.target}|${j.behavior} ${j.target} (${j.value})`).join(',');
  if (jobSelect.dataset.jobs === want) return;
  jobSelect.dataset.jobs = want;
  jobSelect.length = 1;
  for (const j of jobs || []) jobSelect.add(new Option(`${j.behavior} ${j.target} (${j.value})`, j.target));
}
document.getElementById('decline').onclick = () => act('decline');
document.getElementById('eye-view').onchange = (e) => { video.className = e.target.value === 'both' ? '' : e.target.value; };

// --- the desktop loop ------------------------------------------------------------
let xrSession = null;
setInterval(() => {
  if (xrSession) return;
  const s = desktop.sample();
  sender.send(s.hands, s.head, 'desktop');
  updateGhost(s.hands.right, sender.lastT);
  const info = link.videoInfo;
  ghostOverlay.draw(ghost, info && info.mount, info, armShape, ghostOpacityNow, lastArmPose ? lastArmPose.gripper : 0);
}, 1000 / 60);

// --- the headset -----------------------------------------------------------------
let xrFrames = 0;
let jobIndex = 0;
let lastXRTime = null;
const headQ = new THREE.Quaternion(), headRight = new THREE.Vector3();

// Left grip held: the left thumbstick and X / Y change the comfort settings and drive
// nothing (the base sees a neutral stick). Returns whether the operator is adjusting.
function adjustComfortFrom(hands, dt) {
  const l = hands.left;
  const adjusting = !!(l && l.buttons[1]);
  // Edges are followed always, so a button held when the grip lets go does nothing.
  const less = edges.pressed('comfort-eyes-', !!(l && l.buttons[4]));
  const more = edges.pressed('comfort-eyes+', !!(l && l.buttons[5]));
  const meet = edges.pressed('comfort-meet', !!(l && l.buttons[3]));
  if (!adjusting) {
    if (comfortChanged) { saveComfort(localStorage, name, comfort); comfortChanged = false; }
    return false;
  }
  const before = JSON.stringify(comfort);
  comfort = adjustComfort(comfort, [l.axes[2] || 0, l.axes[3] || 0], dt);
  const eyes = comfort.ipd_offset_mm + (more ? 1 : 0) - (less ? 1 : 0);
  const k = CONVERGENCE_STEPS.indexOf(comfort.convergence_m);
  const conv = meet ? CONVERGENCE_STEPS[(k + 1) % CONVERGENCE_STEPS.length] : comfort.convergence_m;
  comfort = clampComfort({ ...comfort, ipd_offset_mm: eyes, convergence_m: conv });
  if (JSON.stringify(comfort) !== before) comfortChanged = true;
  hands.left = { ...l, axes: l.axes.map(() => 0), buttons: l.buttons.map(() => false) };
  return true;
}

function placeDomes(head) {
  headQ.set(head.q[0], head.q[1], head.q[2], head.q[3]);
  headRight.set(1, 0, 0).applyQuaternion(headQ);
  headRight.y = 0;
  if (headRight.lengthSq() < 1e-6) headRight.set(1, 0, 0);
  headRight.normalize();
  domes.forEach((d, eye) => {
    const pose = domePose(eye, comfort, DOME_RADIUS);
    d.position.set(head.p[0] + headRight.x * pose.offset, head.p[1], head.p[2] + headRight.z * pose.offset);
    d.rotation.set(0, pose.yaw, 0);
    d.scale.setScalar(pose.scale);
  });
}

function onXRFrame(time, frame) {
  xrFrames += 1;
  sessionFrames += 1;
  const session = renderer.xr.getSession();
  // The video's path is chosen once the session has drawn (three.js's layer exists then).
  if (sessionFrames === 2) videoPath.choose(session, link.videoInfo);
  const ref = renderer.xr.getReferenceSpace();
  const dt = lastXRTime == null ? 0 : Math.min(0.1, (time - lastXRTime) / 1000);
  lastXRTime = time;
  if (frame && session && ref) {
    const { hands, head } = readXRFrame(frame, ref, session);
    const r = hands.right, l = hands.left; // as the controllers are, before comfort takes the left
    // STOP from the headset: both thumbsticks pressed in at once (hard to do by chance), always.
    if (edges.pressed('STOP', !!(r && r.buttons[3]) && !!(l && l.buttons[3]))) act('stop');
    const nextJob = edges.pressed('Y', !!(l && l.buttons[5]));
    const pickJob = edges.pressed('X', !!(l && l.buttons[4]));
    const adjusting = adjustComfortFrom(hands, dt);
    // One stereo layer has one pose: of the comfort settings it takes the yaw trim alone.
    const onLayer = videoPath.layer ? ' (media layer: yaw only; ?layers=off for the rest)' : '';
    if (adjusting || hud.state.adjusting) hud.update({ adjusting, comfort: comfortText(comfort) + onLayer });
    if (Object.keys(hands).length) sender.send(hands, head, 'xr');
    const before = updateGhost(hands.right || null, sender.lastT);
    placeGhost(frame, ref, time, hands.right, before);
    if (r) {
      if (edges.pressed('A', !!r.buttons[4])) act(hud.state.request ? 'accept' : 'take');
      if (edges.pressed('B', !!r.buttons[5])) act(hud.state.request ? 'decline' : 'level1');
    }
    if (l) {
      // X: hand back at level 2 with the highlighted job; Y: highlight the next job (not
      // while the left grip adjusts the comfort settings, where X and Y move the domes).
      const jobs = (lastTelemetry && lastTelemetry.authority && lastTelemetry.authority.jobs) || [];
      if (!adjusting && nextJob && jobs.length) jobIndex = (jobIndex + 1) % jobs.length;
      if (!adjusting && pickJob && jobs.length) {
        const job = jobs[Math.min(jobIndex, jobs.length - 1)];
        act('level2');
        link.sendControl({ type: 'select_job', job: job.target });
        jobIndex = 0;
      }
      hud.update({ job: jobs.length ? jobs[Math.min(jobIndex, jobs.length - 1)] : null });
    }
    if (head) {
      placeDomes(head);
      videoPath.place(head, (comfort.yaw_trim_deg * Math.PI) / 180);
      robotAudio.listen(head);
      if (lastTelemetry && lastTelemetry.audio) {
        robotAudio.place(head.p, lastTelemetry.audio.direction, (comfort.yaw_trim_deg * Math.PI) / 180);
      }
    }
    // Push-to-talk in the headset: hold the left trigger.
    const talkHeld = !!(l && l.trigger > 0.5);
    if (talkHeld !== triggerTalking) {
      triggerTalking = talkHeld;
      if (talkHeld) talkBlocked = false;  // a press seen now is a fresh one
      if (!talkLatched) pushToTalk(talkHeld);
    }
  }
  hud.drawPanel();
  videoPath.beforeRender();
  renderer.render(scene, camera);
  if (snapshotWanted && ghostOpacityNow >= snapshotWanted.opacity) {
    // Read in the same task as the render, before the frame is handed on (once its layers are drawn).
    const { resolve } = snapshotWanted;
    videoPath.afterCompositing(session, () => resolve(canvas.toDataURL('image/png')));
    snapshotWanted = null;
  }
  const step = ghostSteps[ghostSteps.length - 1];
  if (step && step.drawn == null) step.drawn = nowWall();
}

let snapshotWanted = null; // { opacity, resolve }: the eyes' picture at the next frame with the ghost that clear
const nowWall = () => performance.timeOrigin + performance.now() + (link.clockOffset || 0);

// The ghost for each eye, from the eyes' own positions this frame.
function placeGhost(frame, ref, time, hand, before) {
  const info = link.videoInfo, pose = frame.getViewerPose(ref);
  if (!ghost || !info || !info.mount || !pose || domes.length < 2) return;
  const views = ['left', 'right'].map((eye) => pose.views.find((v) => v.eye === eye) || pose.views[0]);
  const eyes = views.map((v, i) => ({ position: [v.transform.position.x, v.transform.position.y, v.transform.position.z],
                                      yaw: domes[i].rotation.y }));
  ghostView.place(ghost, info.mount, eyes, ghostOpacityNow, lastArmPose ? lastArmPose.gripper : 0);
  const world = ghostView.worldPoints()[0].tool;
  const prev = ghostFrames[ghostFrames.length - 1];
  ghostFrames.push({ frame: xrFrames, time: performance.timeOrigin + time + (link.clockOffset || 0),
                     hand: hand ? hand.p : null, ghost: ghost.p, world, predicted: ghost.predicted,
                     clamp: ghost.clamp, opacity: ghostOpacityNow });
  if (ghostFrames.length > 240) ghostFrames.shift();
  // A step of the hand seen this frame, and the ghost's jump with it.
  if (prev && prev.hand && hand && norm(sub(hand.p, prev.hand)) > 0.03 && before
      && norm(sub(ghost.p, before.p)) > 0.03) {
    ghostSteps.push({ frame: xrFrames, previous: prev.time, seen: ghostFrames[ghostFrames.length - 1].time,
                      drawn: null });
    if (ghostSteps.length > 500) ghostSteps.shift();
  }
}

function resize() {
  const w = window.innerWidth, h = window.innerHeight;
  renderer.setSize(w, h, false);
  camera.aspect = w / h;
  camera.updateProjectionMatrix();
}
window.addEventListener('resize', resize);
resize();

async function enterVR() {
  const session = await navigator.xr.requestSession('immersive-vr', {
    requiredFeatures: ['local-floor'], optionalFeatures: ['layers'],
  });
  xrSession = session;
  sessionFrames = 0;
  document.body.classList.add('xr');
  session.addEventListener('end', () => {
    xrSession = null;
    videoPath.end();
    document.body.classList.remove('xr');
    triggerTalking = false;
    releaseTalk('the VR session ended');
  });
  renderer.setAnimationLoop(onXRFrame); // before setSession, so the first XR frame is ours
  await renderer.xr.setSession(session);
  return true;
}

const enterButton = document.getElementById('enter-vr');
enterButton.onclick = () => enterVR().catch((e) => hud.update({ notice: `VR failed: ${e.message}` }));
if (navigator.xr) {
  navigator.xr.isSessionSupported('immersive-vr').then((ok) => { enterButton.hidden = !ok; });
}

// --- for tests and diagnostics -----------------------------------------------------
window.teleop = {
  link, hud, events: [], enterVR, audio: robotAudio, talk,
  audioBench: new AudioBench(robotAudio, link),
  get xrFrames() { return xrFrames; },
  get videoPath() { return videoPath.name; },
  get domesShown() { return domes.length > 0 && domes.every((d) => d.visible); },
  get keptLumas() { return link.lumas ? [...link.lumas.kept.keys()] : []; },
  keptLuma(n) { return link.lumas ? link.lumas.base64(n) : null; },
  get inXR() { return !!xrSession; },
  get telemetry() { return lastTelemetry; },
  get capabilities() { return lastTelemetry ? lastTelemetry.capabilities : null; },
  get fleet() { return lastTelemetry ? lastTelemetry.fleet : null; },
  switchRobot,
  get comfort() { return { ...comfort }; },
  // The ghost now: its body-frame pose, how visible, what the HUD says, each eye's copy in
  // the scene and where the marker lands in the video's pixels; recent frames and steps.
  get ghost() {
    const info = link.videoInfo;
    return {
      on: ghostOn, opacity: ghostOpacityNow, pose: ghost, text: hud.state.ghost, server: lastArmPose,
      shape: armShape,  // the robot's gripper as the server described it
      world: armShape ? ghostView.worldPoints() : null,
      markers_px: ghost && info && info.mount && armShape
        ? armShape.markers.map((m) => ghostPixels(ghost, info.mount, info, m)) : null,
      frames: ghostFrames.slice(-120), steps: ghostSteps.slice(),
    };
  },
  // The eyes' picture (a PNG data URL) at the next XR frame whose ghost is at least this clear.
  ghostSnapshot(opacity = 0.5) { return new Promise((resolve) => { snapshotWanted = { opacity, resolve }; }); },
  get domes() {
    return domes.map((d) => ({ position: d.position.toArray(), yaw: d.rotation.y, scale: d.scale.x }));
  },
  // Mean and spread of the decoded video, per eye, on a coarse grid: proof of content.
  videoStats() {
    if (!video.videoWidth) return null;
    const c = new OffscreenCanvas(64, 32), g = c.getContext('2d', { willReadFrequently: true });
    g.drawImage(video, 0, 0, 64, 32);
    const d = g.getImageData(0, 0, 64, 32).data;
    const eye = (x0) => {
      let s = 0, s2 = 0, n = 0;
      for (let y = 4; y < 28; y++) for (let x = x0 + 4; x < x0 + 28; x++) {
        const v = d[(y * 64 + x) * 4 + 1]; s += v; s2 += v * v; n++;
      }
      const m = s / n; return { mean: m, std: Math.sqrt(Math.max(0, s2 / n - m * m)) };
    };
    return { width: video.videoWidth, height: video.videoHeight, left: eye(0), right: eye(32) };
  },
};

window.addEventListener('pagehide', () => link.close());

link.start();
