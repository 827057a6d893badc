// The decoded picture's luma, kept for the latency bench's picture quality: every Nth
// frame (by its marker, as the server keeps the luma it sent). Where the decoder's frame
// is YUV (a software decoder's I420 or NV12) its Y plane is copied as it is, at the size
// it was decoded (the bench scales a smaller picture of the link's ladder up, as the
// domes would); otherwise the frame is drawn at the full frame's size and its RGB turned
// back into BT.601 limited-range luma (what the server encodes and says in the stream).

export const KEPT = 64;

// RGBA pixels -> BT.601 limited-range luma, one byte a pixel.
export function rgbaToLuma(px, out = new Uint8Array(px.length / 4)) {
  for (let i = 0, o = 0; i < out.length; i++, o += 4) {
    out[i] = Math.round(16 + (65.481 * px[o] + 128.553 * px[o + 1] + 24.966 * px[o + 2]) / 255);
  }
  return out;
}

// The Y plane of a YUV frame's copy (`layout`: the planes' offsets and strides), packed.
export function yPlane(data, layout, width, height) {
  const { offset, stride } = layout[0];
  const y = new Uint8Array(width * height);
  for (let r = 0; r < height; r++) y.set(data.subarray(offset + r * stride, offset + r * stride + width), r * width);
  return y;
}

export class LumaKeeper {
  constructor(every, width, height) {
    this.every = every;
    this.width = width;
    this.height = height;
    this.kept = new Map(); // number -> { width, height, y }
    this.canvas = null;
    this.busy = false;
  }

  offer(video, number) {
    if (!this.every || number % this.every !== 0 || !video.videoWidth || this.busy) return false;
    this.busy = true;
    this._copy(video).then((luma) => {
      if (luma) this._keep(number, luma);
    }).catch(() => {}).finally(() => { this.busy = false; });
    return true;
  }

  async _copy(video) {
    if (typeof VideoFrame !== 'undefined') {
      const frame = new VideoFrame(video);
      try {
        if (frame.format === 'I420' || frame.format === 'NV12') {
          const rect = frame.visibleRect;
          const data = new Uint8Array(frame.allocationSize({ rect }));
          const layout = await frame.copyTo(data, { rect });
          return { width: rect.width, height: rect.height, y: yPlane(data, layout, rect.width, rect.height) };
        }
      } finally {
        frame.close();
      }
    }
    if (!this.canvas) {
      this.canvas = new OffscreenCanvas(this.width, this.height);
      this.ctx = this.canvas.getContext('2d', { willReadFrequently: true });
    }
    this.ctx.drawImage(video, 0, 0, this.width, this.height);
    const px = this.ctx.getImageData(0, 0, this.width, this.height).data;
    return { width: this.width, height: this.height, y: rgbaToLuma(px) };
  }

  _keep(number, luma) {
    this.kept.set(number, luma);
    while (this.kept.size > KEPT) this.kept.delete(this.kept.keys().next().value);
  }

  // One kept luma as { width, height, data (base64) } for the bench to fetch after the run.
  base64(number) {
    const luma = this.kept.get(number);
    if (!luma) return null;
    let s = '';
    for (let i = 0; i < luma.y.length; i += 0x8000) s += String.fromCharCode.apply(null, luma.y.subarray(i, i + 0x8000));
    return { width: luma.width, height: luma.height, data: btoa(s) };
  }
}
