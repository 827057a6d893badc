// The page's pure functions against the vectors the Python side is held to
// (tests/vectors): the frame marker's checksum and the lens's texture coordinates.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { checksum } from '../public/js/marker.js';
import { lensUV } from '../public/js/domes.js';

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
