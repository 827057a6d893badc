// Two half-domes, one per eye, whose texture coordinates follow the lens the server
// describes for that eye (r = f * d(theta); d(theta) = theta for the ideal equidistant
// lens, Kannala-Brandt k1..k4 for a calibrated one), so each eye sees its camera
// exactly as the lens saw the world. The left dome is on layer 1, the right on layer 2: three.js's XR
// cameras render layer 1 to the left eye only and layer 2 to the right eye only.
import * as THREE from 'three';

export const RADIUS = 20; // m as built (comfort settings scale it); far enough that the HUD and controllers are in front

// d(theta) of the lens: theta + k1 theta^3 + k2 theta^5 + k3 theta^7 + k4 theta^9.
export function distortedAngle(theta, lens) {
  let d = theta;
  (lens.distortion || []).forEach((k, i) => { d += k * theta ** (2 * i + 3); });
  return d;
}

// Texture coordinates of direction n (viewer looks along -z) in one eye of the
// side-by-side frame. Returns null outside the lens's field of view. An "equirect" eye
// (the server's VR180) is longitude and latitude at `focal` pixels a radian.
export function lensUV(n, lens, eye, frameWidth) {
  if (lens.model === 'equirect') {
    const lon = Math.atan2(n.x, -n.z), lat = Math.asin(Math.max(-1, Math.min(1, n.y)));
    if (Math.abs(lon) > (lens.fov_deg * Math.PI) / 360 + 1e-6) return null;
    const ex = lens.cx + 0.5 + lens.focal * lon, ey = lens.cy + 0.5 - lens.focal * lat;
    return [(eye * lens.width + ex) / frameWidth, 1 - ey / lens.height];
  }
  const theta = Math.acos(Math.max(-1, Math.min(1, -n.z)));
  const half = (lens.fov_deg * Math.PI) / 360;
  if (theta > half + 1e-6) return null;
  const phi = Math.atan2(n.y, n.x);
  const r = lens.focal * distortedAngle(theta, lens);
  const ex = lens.cx + 0.5 + r * Math.cos(phi); // pixels in the eye image, x right
  const ey = lens.cy + 0.5 - r * Math.sin(phi); // pixels, y down
  const u = (eye * lens.width + ex) / frameWidth;
  const v = 1 - ey / lens.height; // three.js textures have v up
  return [u, v];
}

export function makeDome(texture, lens, eye, frameWidth) {
  const geo = new THREE.SphereGeometry(RADIUS, 96, 64);
  const pos = geo.attributes.position, uv = geo.attributes.uv;
  const n = new THREE.Vector3();
  // Outside the lens: a corner of this eye's image, which is black.
  const outside = [(eye * lens.width + 2) / frameWidth, 1 - 2 / lens.height];
  for (let i = 0; i < pos.count; i++) {
    n.fromBufferAttribute(pos, i).normalize();
    const t = lensUV(n, lens, eye, frameWidth) || outside;
    uv.setXY(i, t[0], t[1]);
  }
  uv.needsUpdate = true;
  const mat = new THREE.MeshBasicMaterial({ map: texture, side: THREE.BackSide, depthWrite: false });
  const dome = new THREE.Mesh(geo, mat);
  dome.layers.set(eye === 0 ? 1 : 2);
  dome.renderOrder = -1;
  dome.name = eye === 0 ? 'dome-left' : 'dome-right';
  return dome;
}
