// Two-way audio in the page: the robot's microphone played where the sound comes from,
// and push-to-talk back to the robot.
//
// The robot says from which direction its loudest sound comes, in the cameras' frame;
// the page puts the sound there around the head, turned as the domes are, so turning
// the head keeps it where it is (WebAudio's HRTF panner, the listener following the
// head). A level meter and the strongest frequency are read from the same signal.

// The cameras' frame (x forward, y left, z up) -> WebXR (x right, y up, z back).
export function cameraToXR([x, y, z]) { return [-y, z, -x]; }

// Where a direction in the cameras' frame lies around the head, `distance` m away, with
// the domes' yaw trim (radians, about +y) applied as it is to the picture.
export function placeAround(head, dirCam, yaw = 0, distance = 2) {
  const [x, y, z] = cameraToXR(dirCam);
  const c = Math.cos(yaw), s = Math.sin(yaw);
  return [head[0] + distance * (c * x + s * z), head[1] + distance * y, head[2] + distance * (-s * x + c * z)];
}

export class RobotAudio {
  constructor() {
    this.ctx = null;
    this.level = -120;
    this.frequency = null;
    this.playing = false;
    this._freq = null;
    this._time = null;
  }

  attach(track) {
    const stream = new MediaStream([track]);
    // Chromium routes a remote WebRTC stream into WebAudio only while a media element plays it.
    if (!this.element) {
      this.element = document.createElement('audio');
      this.element.muted = true;
      this.element.autoplay = true;
    }
    this.element.srcObject = stream;
    this.element.play().catch(() => {});
    if (!this.ctx) {
      this.ctx = new AudioContext({ latencyHint: 'interactive' });
      this.panner = new PannerNode(this.ctx, { panningModel: 'HRTF', distanceModel: 'linear', rolloffFactor: 0,
                                              positionX: 0, positionY: 1.6, positionZ: -2 });
      this.analyser = new AnalyserNode(this.ctx, { fftSize: 8192, smoothingTimeConstant: 0 });
      this.panner.connect(this.ctx.destination);
    }
    if (this.source) this.source.disconnect();
    this.source = this.ctx.createMediaStreamSource(stream);
    this.source.connect(this.panner);
    this.source.connect(this.analyser);
    this._freq = new Float32Array(this.analyser.frequencyBinCount);
    this._time = new Float32Array(this.analyser.fftSize);
    this.playing = true;
    this.resume();
  }

  // Browsers start audio only after a gesture (a headset's Enter VR is one).
  resume() { if (this.ctx && this.ctx.state !== 'running') this.ctx.resume().catch(() => {}); }

  // The listener is the head: position and the way it faces (from its quaternion).
  listen(head) {
    if (!this.ctx || !head) return;
    const l = this.ctx.listener, [x, y, z] = head.p, [qx, qy, qz, qw] = head.q;
    const fwd = [-2 * (qx * qz + qw * qy), -2 * (qy * qz - qw * qx), -(1 - 2 * (qx * qx + qy * qy))];
    const up = [2 * (qx * qy - qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz + qw * qx)];
    if (l.positionX) {
      l.positionX.value = x; l.positionY.value = y; l.positionZ.value = z;
      l.forwardX.value = fwd[0]; l.forwardY.value = fwd[1]; l.forwardZ.value = fwd[2];
      l.upX.value = up[0]; l.upY.value = up[1]; l.upZ.value = up[2];
    }
  }

  place(headPosition, dirCam, yaw) {
    if (!this.panner || !dirCam) return;
    const [x, y, z] = placeAround(headPosition, dirCam, yaw);
    this.panner.positionX.value = x; this.panner.positionY.value = y; this.panner.positionZ.value = z;
    this.placed = [x, y, z];
  }

  // Level (dB full scale) and the strongest frequency (Hz) of what arrives now.
  measure() {
    if (!this.analyser) return;
    this.analyser.getFloatTimeDomainData(this._time);
    let sum = 0;
    for (const v of this._time) sum += v * v;
    const rms = Math.sqrt(sum / this._time.length);
    this.level = rms > 0 ? Math.max(-120, 20 * Math.log10(rms)) : -120;
    this.analyser.getFloatFrequencyData(this._freq);
    let k = 1;
    for (let i = 2; i < this._freq.length; i++) if (this._freq[i] > this._freq[k]) k = i;
    this.frequency = this.level > -90 ? (k * this.ctx.sampleRate) / this.analyser.fftSize : null;
  }
}

// Push-to-talk: the microphone (echo cancellation on) goes to the robot only while held;
// released, the page sends no audio packets at all.
export class PushToTalk {
  constructor(link) {
    this.link = link;
    this.track = null;
    this.talking = false;
    this.error = null;
  }

  async down() {
    if (this.talking) return;
    this.talking = true;
    try {
      if (!this.track || this.track.readyState === 'ended') {
        const stream = await navigator.mediaDevices.getUserMedia({
          audio: { echoCancellation: true, noiseSuppression: false, autoGainControl: false, channelCount: 1 },
        });
        this.track = stream.getAudioTracks()[0];
      }
      if (this.talking) await this.link.talk(this.track);
      this.error = null;
    } catch (e) {
      this.talking = false;
      this.error = `microphone: ${e.message || e}`;
    }
  }

  async up() {
    if (!this.talking) return;
    this.talking = false;
    await this.link.talk(null);
  }
}

// Mouth-to-ear, measured (the latency benchmark, a page on the server's machine): the
// robot's bursts as they arrive (onset found in the analyser's window, so the polling
// period does not count), and bursts the page itself speaks every second through
// push-to-talk, with the wall-clock time each left (from the context's own clock).
export class AudioBench {
  constructor(robotAudio, link) {
    this.audio = robotAudio;
    this.link = link;
    this.heard = [];
    this.sent = [];
    this._timer = null;
  }

  start() {
    const a = this.audio;
    if (!a.ctx) throw new Error('no audio from the robot yet');
    const buf = new Float32Array(a.analyser.fftSize);
    let lastOnset = 0;
    this._timer = setInterval(() => {
      a.analyser.getFloatTimeDomainData(buf);
      const now = performance.timeOrigin + performance.now();
      let first = -1;
      for (let i = 0; i < buf.length; i++) if (Math.abs(buf[i]) > 0.1) { first = i; break; }
      if (first < 0) return;
      const onset = now - ((buf.length - first) / a.ctx.sampleRate) * 1000;
      // a new burst (they come a second apart), not the one already seen
      if (onset - lastOnset > 500) { this.heard.push(onset); lastOnset = onset; }
    }, 2);
    // The page's own bursts, sent as the operator's voice.
    const ctx = a.ctx;
    const osc = new OscillatorNode(ctx, { frequency: 1500 });
    this._gain = new GainNode(ctx, { gain: 0 });
    const dest = ctx.createMediaStreamDestination();
    osc.connect(this._gain).connect(dest);
    osc.start();
    this._osc = osc;
    this.link.talk(dest.stream.getAudioTracks()[0]);
    const t0 = ctx.currentTime + 0.5;
    const stamp = ctx.getOutputTimestamp();
    for (let k = 0; k < 600; k++) {
      const at = t0 + k;
      this._gain.gain.setValueAtTime(0.5, at);
      this._gain.gain.setValueAtTime(0, at + 0.05);
      this.sent.push(performance.timeOrigin + stamp.performanceTime + (at - stamp.contextTime) * 1000);
    }
    this._started = performance.timeOrigin + performance.now();
  }

  stop() {
    clearInterval(this._timer);
    if (this._osc) this._osc.stop();
    this.link.talk(null);
    const now = performance.timeOrigin + performance.now();
    return { heard: this.heard, sent: this.sent.filter((t) => t < now) };
  }
}
