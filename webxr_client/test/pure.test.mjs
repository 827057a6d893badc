// The page's pure functions against the vectors the Python side is held to
// (tests/vectors): the frame marker's checksum and the lens's texture coordinates.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { checksum } from '../public/js/marker.js';
import { lensUV } from '../public/js/domes.js';
import { rgbaToLuma, yPlane } from '../public/js/luma.js';

const vectors = (name) => JSON.parse(readFileSync(new URL(`../../tests/vectors/${name}`, import.meta.url)));

test('the marker checksum matches the server for every shared vector', () => {
  const { marker } = vectors('frame_marker.json');
  assert.ok(marker.length >= 5);
  for (const v of marker) {
    assert.equal(checksum(v.number), v.checksum, `checksum of ${v.number}`);
    // The word the server writes: 20 bits of number then the 4-bit checksum.
    const bits = [];
    for (let i = 19; i >= 0; i--) bits.push((v.number >>> i) & 1);
    for (let i = 3; i >= 0; i--) bits.push((checksum(v.number) >>> i) & 1);
    assert.deepEqual(bits, v.bits);
  }
});

test('lens texture coordinates follow the lens the server describes', () => {
  const { lens_uv: cases } = vectors('lens_uv.json');
  assert.ok(cases.some((c) => c.lens.distortion.length === 4), 'a distorted lens is among the vectors');
  for (const c of cases) {
    const [x, y, z] = c.direction;
    const uv = lensUV({ x, y, z }, c.lens, c.eye, c.frame_width);
    if (c.uv === null) {
      assert.equal(uv, null);
    } else {
      assert.ok(Math.abs(uv[0] - c.uv[0]) < 1e-9 && Math.abs(uv[1] - c.uv[1]) < 1e-9, `${uv} vs ${c.uv}`);
    }
  }
});

test('comfort settings are clamped, adjusted by the stick, kept per operator and place the domes', async () => {
  const { COMFORT_DEFAULTS, adjustComfort, clampComfort, domePose, loadComfort, saveComfort } = await import(
    '../public/js/comfort.js');
  assert.deepEqual(clampComfort(null), COMFORT_DEFAULTS);
  const wild = clampComfort({ radius_m: 1e9, ipd_offset_mm: Number.NaN, yaw_trim_deg: -99, convergence_m: 'x' });
  assert.deepEqual(wild, { ...COMFORT_DEFAULTS, radius_m: 50, yaw_trim_deg: -20 });
  // One second of the stick fully right and forward: 10 degrees of yaw, the dome twice as far.
  let s = { ...COMFORT_DEFAULTS };
  for (let i = 0; i < 100; i++) s = adjustComfort(s, [1, -0.5], 0.01);
  assert.ok(Math.abs(s.yaw_trim_deg - 10) < 1e-6 && Math.abs(s.radius_m - 40) < 1e-6, JSON.stringify(s));
  assert.deepEqual(adjustComfort(s, [0.1, -0.1], 1), s, 'inside the dead zone nothing changes');
  const store = new Map();
  const storage = { getItem: (k) => store.get(k) ?? null, setItem: (k, v) => store.set(k, v) };
  saveComfort(storage, 'ana', s);
  assert.deepEqual(loadComfort(storage, 'ana'), s);
  assert.deepEqual(loadComfort(storage, 'ben'), COMFORT_DEFAULTS, 'kept per operator');
  store.set('teleop.comfort.ana', '{not json');
  assert.deepEqual(loadComfort(storage, 'ana'), COMFORT_DEFAULTS, 'a broken store is the defaults');
  const near = { ...COMFORT_DEFAULTS, ipd_offset_mm: 4, convergence_m: 1, yaw_trim_deg: 5 };
  const [left, right] = [domePose(0, near, 20), domePose(1, near, 20)];
  assert.ok(left.offset < 0 && right.offset > 0 && Math.abs(right.offset - 0.002) < 1e-9);
  assert.ok(left.yaw < right.yaw, 'converging: each eye turned inward');
  assert.ok(Math.abs((left.yaw + right.yaw) / 2 - (5 * Math.PI) / 180) < 1e-9, 'the trim turns both');
  assert.equal(domePose(0, COMFORT_DEFAULTS, 20).scale, 1);
});

test('a sound ahead of the cameras is placed ahead of the head, turned with the domes', async () => {
  const { cameraToXR, placeAround } = await import('../public/js/audio.js');
  assert.deepEqual(cameraToXR([1, 0, 0]), [-0, 0, -1]); // forward is -z in WebXR
  assert.deepEqual(cameraToXR([0, 1, 0]), [-1, 0, -0]); // left is -x
  const close = (a, b) => a.every((v, i) => Math.abs(v - b[i]) < 1e-9);
  assert.ok(close(placeAround([0, 1.6, 0], [1, 0, 0], 0, 2), [0, 1.6, -2]));
  assert.ok(close(placeAround([1, 1.6, 1], [0, 0, 1], 0, 2), [1, 3.6, 1])); // above
  // a yaw trim of +90 degrees (about +y, to the left) turns "ahead" to the left, as the domes turn
  assert.ok(close(placeAround([0, 1.6, 0], [1, 0, 0], Math.PI / 2, 2), [-2, 1.6, 0]));
});

test("the ghost's retargeting and projection are the server's, vector for vector", async () => {
  const { bodyToEye, eyePixel, retarget } = await import('../public/js/ghost_model.js');
  const { retarget: cases, projection } = vectors('ghost.json');
  assert.ok(cases.length >= 20 && cases.some((c) => c.clamp) && cases.some((c) => !c.clamp));
  for (const c of cases) {
    const got = retarget(c.definition, c.hand0, c.tool0, c.hand);
    got.p.forEach((v, i) => assert.ok(Math.abs(v - c.p[i]) < 1e-9, `p ${got.p} vs ${c.p}`));
    got.r.flat().forEach((v, i) => assert.ok(Math.abs(v - c.r.flat()[i]) < 1e-9, `r ${got.r} vs ${c.r}`));
    assert.equal(got.clamp, c.clamp);
  }
  for (const c of projection) {
    const px = eyePixel(c.lens, bodyToEye(c.mount, c.eye, c.point));
    if (c.pixel === null) assert.equal(px, null);
    else assert.ok(Math.hypot(px[0] - c.pixel[0], px[1] - c.pixel[1]) < 1e-6, `${px} vs ${c.pixel}`);
  }
});

test('the ghost predicts from the hand, takes the server correction, and shows a hold', async () => {
  const { GhostPredictor, ghostOpacity, ghostText, loadGhostOn, saveGhostOn } = await import('../public/js/ghost_model.js');
  const { retarget: cases } = vectors('ghost.json');
  const def = cases[0].definition;
  const eye3 = [1, 0, 0, 0, 1, 0, 0, 0, 1];
  const g = new GhostPredictor();
  g.setDefinition(def);
  const server = (over) => ({ engaged: false, t: null, target: null, goal: { p: [0.9, 0, 0.2], r: eye3 },
                              measured: { p: [0.9, 0, 0.2], r: eye3 }, why: null, settled: true, ...over });
  g.onServer(server());
  const hand = (x, grip = 1, z = 0) => ({ p: [0.2 + x, 1.2, -0.4 + z], q: [0, 0, 0, 1], grip });
  assert.equal(g.update(hand(0, 0), 0, true).predicted, false, 'no grip: where the server says');
  g.update(hand(0), 10, true);
  const moved = g.update(hand(0.1), 20, true); // 10 cm right: robot -y
  assert.ok(moved.predicted && Math.abs(moved.p[1] + 0.1) < 1e-9 && Math.abs(moved.p[0] - 0.9) < 1e-9, moved.p);
  // The server's answer to the sample at t=20 is 1 cm lower: the ghost takes that offset.
  g.onServer(server({ engaged: true, t: 20, target: [0.9, -0.1, 0.19], settled: false }));
  const corrected = g.update(hand(0.1), 30, true);
  assert.ok(Math.abs(corrected.p[2] - 0.19) < 1e-9, corrected.p);
  // A hold the server reports, settled: the ghost goes to where the arm stops.
  g.onServer(server({ engaged: true, t: 30, target: [0.9, -0.1, 0.19], why: 'stopped at a joint limit', settled: true,
                      goal: { p: [0.88, -0.05, 0.2], r: eye3 } }));
  assert.deepEqual(g.update(hand(0.1), 40, true).p, [0.88, -0.05, 0.2]);
  // The hand moves on: that answer was about where the hand was, so the ghost predicts again.
  assert.equal(g.update(hand(0.2), 50, true).predicted, true);
  // Pushed past the reach with the anchor corrected outward (the server's target 1 cm
  // further forward): the ghost stays on the workspace's edge, where the server clamps.
  const c = new GhostPredictor(); c.setDefinition(def); c.onServer(server());
  c.update(hand(0), 10, true);
  c.update(hand(0, 1, -0.05), 20, true); // 5 cm forward: robot +x
  c.onServer(server({ engaged: true, t: 20, target: [0.96, 0, 0.2], settled: false }));
  const ws = def.workspace, fromShoulder = (p) => Math.hypot(...p.map((v, i) => v - ws.shoulder[i]));
  const far = c.update(hand(0, 1, -0.8), 30, true);
  assert.equal(far.clamp, 'beyond reach');
  assert.ok(Math.abs(fromShoulder(far.p) - ws.reach) < 1e-9, `${fromShoulder(far.p)} from the shoulder`);
  // An answer the server clamped says nothing about the anchor: the correction stays.
  c.onServer(server({ engaged: true, t: 30, target: [0.5, 0, 0.2], clamp: 'beyond reach', settled: false }));
  const near = c.update(hand(0, 1, -0.1), 40, true);
  assert.ok(Math.abs(near.p[0] - (0.9 + 0.01 + 0.1)) < 1e-9, near.p); // the anchor, corrected, and 10 cm
  // Not the operator's page: no prediction.
  const w = new GhostPredictor(); w.setDefinition(def); w.onServer(server());
  assert.equal(w.update(hand(0.1), 50, false).predicted, false);
  // Visible while ahead of the picture, gone once it caught up; off is off.
  assert.ok(ghostOpacity([0.9, 0, 0.2], [0.9, 0.05, 0.2]) > 0.6);
  assert.equal(ghostOpacity([0.9, 0, 0.2], [0.9, 0.002, 0.2]), 0);
  assert.equal(ghostOpacity([0.9, 0, 0.2], [0.9, 0.05, 0.2], false), 0);
  assert.match(ghostText(true, { clamp: 'beyond reach' }, server()), /STOPPED at the workspace edge/);
  assert.match(ghostText(true, { clamp: null }, server({ why: 'stopped at a joint limit' })), /^STOPPED at a joint/);
  assert.equal(ghostText(true, { clamp: null }, server(), 0.08), 'arm on its way');
  assert.equal(ghostText(true, { clamp: null }, server(), 0.01), 'arm there');
  const store = new Map();
  const storage = { getItem: (k) => store.get(k) ?? null, setItem: (k, v) => store.set(k, v) };
  assert.equal(loadGhostOn(storage, 'ana'), true, 'on by default');
  saveGhostOn(storage, 'ana', false);
  assert.equal(loadGhostOn(storage, 'ana'), false);
  assert.equal(loadGhostOn(storage, 'ben'), true, 'kept per operator');
});

test('the decoded RGB goes back to the luma the server sent, within a level', () => {
  const { luma } = vectors('luma.json');
  const px = new Uint8ClampedArray(luma.flatMap((v) => [...v.rgb, 255]));
  const got = rgbaToLuma(px);
  luma.forEach((v, i) => assert.ok(Math.abs(got[i] - v.luma) <= 1, `${v.rgb}: ${got[i]} vs ${v.luma}`));
});

test('the Y plane of a decoded frame is packed from its layout, rows at their stride', () => {
  const width = 3, height = 2, stride = 5;
  const data = new Uint8Array([9, 1, 2, 3, 7, 7, 4, 5, 6, 7, 7, 128, 128]); // a leading byte, padded rows, then chroma
  assert.deepEqual([...yPlane(data, [{ offset: 1, stride }], width, height)], [1, 2, 3, 4, 5, 6]);
});

test('a VR180 eye is sampled where the server put each direction', () => {
  const { equirect_uv: cases } = vectors('equirect_uv.json');
  assert.ok(cases.some((c) => c.uv === null) && cases.some((c) => c.eye === 1));
  for (const c of cases) {
    const [x, y, z] = c.direction;
    const uv = lensUV({ x, y, z }, c.lens, c.eye, c.frame_width);
    if (c.uv === null) assert.equal(uv, null);
    else assert.ok(Math.abs(uv[0] - c.uv[0]) < 1e-9 && Math.abs(uv[1] - c.uv[1]) < 1e-9, `${uv} vs ${c.uv}`);
  }
});

test('the media layer is used only for a VR180 stream on a browser with layers, and says why not', async () => {
  const { mediaLayerRefusal } = await import('../public/js/media_layer.js');
  const params = (q) => new URLSearchParams(q);
  assert.equal(mediaLayerRefusal({ projection: 'vr180' }, params(''), true), null);
  assert.match(mediaLayerRefusal({ projection: 'fisheye' }, params(''), true), /fisheye/);
  assert.match(mediaLayerRefusal({ projection: 'vr180' }, params(''), false), /no WebXR layers/);
  assert.match(mediaLayerRefusal({ projection: 'vr180' }, params('layers=off'), true), /off/);
});

test('the HUD says which way the hand samples go', async () => {
  const { posesText } = await import('../public/js/hud.js');
  assert.equal(posesText(undefined), ''); // no pose link offered: nothing to say
  assert.equal(posesText('open'), 'poses: own link');
  assert.equal(posesText('closed'), 'poses: session channel (link closed)');
  assert.match(posesText('refused: HTTP 503'), /^poses: session channel \(link refused: HTTP 503\)$/);
});
