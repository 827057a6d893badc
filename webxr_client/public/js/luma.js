// The decoded picture's luma, kept for the latency bench's picture quality: every Nth
// frame (by its marker, as the server keeps the luma it sent) drawn at the full frame's
// size, as the domes would show a smaller picture of the link's ladder, and turned back
// into BT.601 limited-range luma (what the server encodes and says in the stream).

export const KEPT = 64;

// RGBA pixels -> BT.601 limited-range luma, one byte a pixel.
export function rgbaToLuma(px, out = new Uint8Array(px.length / 4)) {
  for (let i = 0, o = 0; i < out.length; i++, o += 4) {
    out[i] = Math.round(16 + (65.481 * px[o] + 128.553 * px[o + 1] + 24.966 * px[o + 2]) / 255);
  }
  return out;
}

export class LumaKeeper {
  constructor(every, width, height) {
    this.every = every;
    this.width = width;
    this.height = height;
    this.kept = new Map();
    this.canvas = null;
  }

  offer(video, number) {
    if (!this.every || number % this.every !== 0 || !video.videoWidth) return false;
    if (!this.canvas) {
      this.canvas = new OffscreenCanvas(this.width, this.height);
      this.ctx = this.canvas.getContext('2d', { willReadFrequently: true });
    }
    this.ctx.drawImage(video, 0, 0, this.width, this.height);
    this.kept.set(number, rgbaToLuma(this.ctx.getImageData(0, 0, this.width, this.height).data));
    while (this.kept.size > KEPT) this.kept.delete(this.kept.keys().next().value);
    return true;
  }

  // One kept luma as base64 (for the bench to fetch after the run), or null.
  base64(number) {
    const y = this.kept.get(number);
    if (!y) return null;
    let s = '';
    for (let i = 0; i < y.length; i += 0x8000) s += String.fromCharCode.apply(null, y.subarray(i, i + 0x8000));
    return btoa(s);
  }
}
