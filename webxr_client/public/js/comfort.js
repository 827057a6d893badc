// Per-operator comfort settings for the domes, changed in the headset and kept in this
// browser for that operator's name: people differ in how far the picture should seem
// (dome radius), in how far apart their eyes see the two domes (an offset on top of the
// headset's own interpupillary distance), where near things should meet (convergence;
// 0 is infinity, as the lenses see), and in a yaw trim for a camera mount that is not
// quite straight. Pure functions, no three.js: tested with Node.

export const COMFORT_DEFAULTS = Object.freeze({ radius_m: 20, ipd_offset_mm: 0, convergence_m: 0, yaw_trim_deg: 0 });
export const COMFORT_LIMITS = Object.freeze({
  radius_m: [3, 50], ipd_offset_mm: [-15, 15], convergence_m: [0, 10], yaw_trim_deg: [-20, 20],
});
const EYE_SEPARATION_M = 0.063; // for the convergence angle: a typical interpupillary distance

// Settings from anything (a stored string's parse, a message): every key present, finite and in range.
export function clampComfort(s) {
  const out = { ...COMFORT_DEFAULTS };
  for (const [k, [lo, hi]] of Object.entries(COMFORT_LIMITS)) {
    const raw = s == null ? null : s[k];
    const v = typeof raw === 'number' ? raw : Number.NaN; // missing, text or NaN: the default
    if (Number.isFinite(v)) out[k] = Math.min(hi, Math.max(lo, v));
  }
  return out;
}

const key = (operator) => `teleop.comfort.${operator}`;

export function loadComfort(storage, operator) {
  try {
    return clampComfort(JSON.parse(storage.getItem(key(operator)) || 'null'));
  } catch {
    return { ...COMFORT_DEFAULTS };
  }
}

export function saveComfort(storage, operator, s) {
  storage.setItem(key(operator), JSON.stringify(clampComfort(s)));
}

// With the left grip held, the left thumbstick changes the settings (and drives nothing):
// sideways the yaw trim (10 degrees a second), forward and back the dome radius (farther
// and nearer, by half a second per doubling); `stick` is [x, y], y forward negative.
export function adjustComfort(s, stick, dt) {
  const [x, y] = stick;
  const dead = (v) => (Math.abs(v) < 0.15 ? 0 : v);
  return clampComfort({
    ...s,
    yaw_trim_deg: s.yaw_trim_deg + 10 * dead(x) * dt,
    radius_m: s.radius_m * 2 ** (-2 * dead(y) * dt),
  });
}

// Where each eye's dome goes, relative to the head: a sideways offset (m, in the head's
// yaw frame: left eye negative), its yaw (rad: the trim, and for convergence each eye
// turned inward), and its scale from the dome's built radius.
export function domePose(eye, s, builtRadius) {
  const side = eye === 0 ? -1 : 1;
  const toeIn = s.convergence_m > 0 ? Math.atan(EYE_SEPARATION_M / 2 / s.convergence_m) : 0;
  return {
    offset: (side * s.ipd_offset_mm) / 2000,
    yaw: (s.yaw_trim_deg * Math.PI) / 180 + side * toeIn,
    scale: s.radius_m / builtRadius,
  };
}

export function comfortText(s) {
  const conv = s.convergence_m > 0 ? `${s.convergence_m.toFixed(1)} m` : 'infinity';
  return `dome ${s.radius_m.toFixed(1)} m, eyes ${s.ipd_offset_mm >= 0 ? '+' : ''}${s.ipd_offset_mm.toFixed(0)} mm, `
    + `meet at ${conv}, yaw ${s.yaw_trim_deg >= 0 ? '+' : ''}${s.yaw_trim_deg.toFixed(1)} deg`;
}
