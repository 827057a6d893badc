// The frame-number marker the server writes into the left eye's bottom-left corner
// (teleop_webrtc/frame_marker.py): cols x rows cells, 20 bits of number then a
// 4-bit checksum, most significant first. Read from the decoded frame itself.

export function checksum(n) {
  let s = 0;
  for (let k = 0; k < 20; k += 4) s += (n >>> k) & 0xf;
  return (s + 1) & 0xf;
}

export class MarkerReader {
  // frameWidth: the full frame's width; a smaller picture (the link's ladder) is read
  // with the layout scaled to it.
  constructor(layout, frameWidth = null) {
    this.layout = layout;
    this.frameWidth = frameWidth;
    const w = layout.cols * layout.cell, h = layout.rows * layout.cell;
    this.canvas = new OffscreenCanvas(w, h);
    this.ctx = this.canvas.getContext('2d', { willReadFrequently: true });
  }

  // The frame number shown by `video` now, or null when it cannot be read.
  read(video) {
    const L = this.layout, c = L.cell;
    const w = L.cols * c, h = L.rows * c;
    const s = this.frameWidth && video.videoWidth ? video.videoWidth / this.frameWidth : 1;
    this.ctx.drawImage(video, L.x * s, L.y * s, w * s, h * s, 0, 0, w, h);
    const px = this.ctx.getImageData(0, 0, w, h).data;
    let word = 0;
    for (let i = 0; i < L.cols * L.rows; i++) {
      const r = Math.floor(i / L.cols), k = i % L.cols;
      const x = k * c + (c >> 1), y = r * c + (c >> 1);
      const o = (y * w + x) * 4;
      word = word * 2 + (px[o] > 125 ? 1 : 0);
    }
    const checkBits = L.cols * L.rows - L.number_bits;
    const number = Math.floor(word / (1 << checkBits));
    const check = word % (1 << checkBits);
    return checksum(number) === check ? number : null;
  }
}
