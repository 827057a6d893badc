// The connection to the teleop server: signaling over HTTPS, one WebRTC peer with the
// stereo video and two data channels, heartbeats, clock sync, frame reports, and
// reconnection with backoff whenever any of it drops. Where the server offers a pose link
// (--pose-link), the hand samples go on a second peer of their own, read by a process
// that hands them straight to the arm; the session's own pose channel when it is not open.
import { MarkerReader } from './marker.js';
import { LumaKeeper } from './luma.js';

const HEARTBEAT_MS = 100;
const PING_MS = 500;
const CLOCK_SAMPLES = 60; // pongs the clock offset is chosen from
const REPORT_EVERY = 5;
// Newest wins on the pose channel: with more than this waiting to be sent (about three
// poses), a new one is not queued behind them. A deeper queue, behind a congestion
// window that collapsed on a slow or stalled peer, delivered every pose a second late.
const POSE_QUEUE_BYTES = 2048;
const nowMs = () => performance.timeOrigin + performance.now();

export class Link extends EventTarget {
  // sharedClock: the page runs on the server's machine (benchmarks), so the wall clock
  // here is the server's and needs no estimate over the network.
  constructor({ token, name, video, wantControl = true, sharedClock = false }) {
    super();
    this.token = token;
    this.sharedClock = sharedClock;
    this.name = name;
    this.video = video;
    this.wantControl = wantControl;
    this.state = 'idle';
    this.pc = null;
    this.pose = null;
    this.control = null;
    this.linkPc = null; // the pose link's peer, and its channel
    this.linkPose = null;
    this.sessionId = null;
    this.videoInfo = null;
    this.marker = null;
    this.clockOffset = 0; // server clock - this clock, ms
    this._clockSamples = []; // [rtt, offset] of the recent pongs
    this.rtt = null;
    this.reports = [];
    this.stats = { connects: 0, framesDecoded: 0, markersRead: 0, lastMarker: null, posesSent: 0,
                   fps: 0, events: 0 };
    this._fpsCount = 0;
    this._fpsT = nowMs();
    this._timers = [];
    this._backoff = 500;
    this._closing = false;
    // One id per browser tab: a reconnecting page is recognised as the same operator.
    this.clientId = sessionStorage.getItem('teleop-client')
      || (crypto.randomUUID ? crypto.randomUUID() : `c${Math.random().toString(36).slice(2)}${Date.now()}`);
    sessionStorage.setItem('teleop-client', this.clientId);
  }

  // The token as a header when the page was given one; otherwise the cookie that the
  // printed URL set goes with every same-origin request by itself.
  headers() {
    const h = { 'Content-Type': 'application/json' };
    if (this.token) h.Authorization = `Bearer ${this.token}`;
    return h;
  }

  _set(state, detail) {
    this.state = state;
    this.dispatchEvent(new CustomEvent('state', { detail: { state, detail } }));
  }

  async start() {
    this._closing = false;
    while (!this._closing) {
      try {
        await this._connect();
        this._backoff = 500;
        await this._untilDropped();
      } catch (err) {
        this._set('error', String(err.message || err));
        if (err.fatal) return;
      }
      this._teardown();
      if (this._closing) return;
      this._set('reconnecting', `in ${this._backoff} ms`);
      await new Promise((r) => { this._wake = r; setTimeout(r, this._backoff); });
      this._wake = null;
      this._backoff = Math.min(5000, this._backoff * 2);
    }
  }

  async _connect() {
    this._set('connecting');
    const res = await fetch('/api/sessions', { method: 'POST', headers: this.headers(),
      body: JSON.stringify({ name: this.name, control: this.wantControl, client: this.clientId }) });
    if (res.status === 401) {
      const e = new Error('no valid operator token: open the URL the server printed'); e.fatal = true; throw e;
    }
    if (!res.ok) throw new Error(`signaling failed: HTTP ${res.status}`);
    const body = await res.json();
    this.sessionId = body.id;
    this._setVideoInfo(body.video);
    // The server says how to reach it: no ICE servers on a LAN; STUN/TURN, maybe relay-only, on 4G.
    const pc = new RTCPeerConnection(body.ice || { iceServers: [] });
    this.pc = pc;
    this._dropped = new Promise((resolve) => { this._drop = resolve; });
    pc.ontrack = (ev) => this._onTrack(ev);
    pc.ondatachannel = (ev) => this._onChannel(ev.channel);
    pc.onconnectionstatechange = () => {
      const s = pc.connectionState;
      if (s === 'connected') this._set('connected');
      if (s === 'failed' || s === 'closed') this._drop(s);
      if (s === 'disconnected') {
        setTimeout(() => { if (pc.connectionState === 'disconnected') this._drop('disconnected'); }, 2000);
      }
    };
    await pc.setRemoteDescription(body.offer);
    // A server with audio offers it both ways: answer so, so push-to-talk can send later
    // without a new offer (nothing is sent until it does).
    this.audioTransceiver = pc.getTransceivers().find((t) => t.receiver.track && t.receiver.track.kind === 'audio') || null;
    if (this.audioTransceiver) {
      this.audioTransceiver.direction = 'sendrecv';
      // A reconnect never opens the microphone by itself: talking again is a fresh press.
      this.talkTrack = null;
    }
    await pc.setLocalDescription(await pc.createAnswer());
    await this._gathered(pc, 3000);
    const r2 = await fetch(`/api/sessions/${body.id}/answer`, { method: 'POST', headers: this.headers(),
      body: JSON.stringify({ sdp: pc.localDescription.sdp, type: 'answer' }) });
    if (!r2.ok) throw new Error(`answer refused: HTTP ${r2.status}`);
    this.stats.connects += 1;
    this.poseLinkOffered = !!body.pose_link;
    this._ice = body.ice || { iceServers: [] };
  }

  // The pose link: a peer with one unreliable channel, offered by the page once its session
  // has joined. Its failure costs nothing: the session's own pose channel carries the poses.
  async _openPoseLink() {
    if (!this.poseLinkOffered || this.linkPc) return;
    const pc = new RTCPeerConnection(this._ice);
    const ch = pc.createDataChannel('pose', { ordered: false, maxRetransmits: 0 });
    this.linkPc = pc;
    ch.onopen = () => { if (this.linkPc === pc) { this.linkPose = ch; this.stats.poseLink = 'open'; } };
    ch.onclose = () => this._closePoseLink(pc);
    pc.onconnectionstatechange = () => {
      if (['failed', 'closed', 'disconnected'].includes(pc.connectionState)) this._closePoseLink(pc);
    };
    try {
      await pc.setLocalDescription(await pc.createOffer());
      await this._gathered(pc, 3000);
      const r = await fetch(`/api/sessions/${this.sessionId}/pose-link`, { method: 'POST', headers: this.headers(),
        body: JSON.stringify({ sdp: pc.localDescription.sdp, type: 'offer' }) });
      if (!r.ok) throw new Error(`HTTP ${r.status}`);
      await pc.setRemoteDescription(await r.json());
    } catch (e) {
      this.stats.poseLink = `refused: ${e.message || e}`;
      this._closePoseLink(pc);
    }
  }

  _closePoseLink(pc = this.linkPc) {
    if (!pc || pc !== this.linkPc) return;
    this.linkPc = null; this.linkPose = null;
    if (this.stats.poseLink === 'open') this.stats.poseLink = 'closed';
    try { pc.close(); } catch (e) { /* closed */ }
  }

  // The page's own view of the video it receives: loss since the last look, jitter,
  // and which candidate pair carries it (a TURN relay on a 4G link).
  async _receiptStats() {
    const pc = this.pc;
    if (!pc) return;
    let report;
    try { report = await pc.getStats(); } catch (e) { return; }
    const prev = this._receipt || {};
    const out = {};
    report.forEach((s) => {
      if (s.type === 'inbound-rtp' && s.kind === 'video') {
        const lost = s.packetsLost - (prev.lost || 0), got = s.packetsReceived - (prev.received || 0);
        out.loss = lost + got > 0 ? Math.max(0, lost) / (lost + got) : 0;
        out.jitter_ms = (s.jitter || 0) * 1e3;
        out.lost = s.packetsLost; out.received = s.packetsReceived;
      } else if (s.type === 'candidate-pair' && s.nominated && s.state === 'succeeded') {
        out.pair = s.id;
        if (s.currentRoundTripTime != null) out.rtt_ms = s.currentRoundTripTime * 1e3;
        const local = report.get(s.localCandidateId);
        if (local) out.candidate = local.candidateType;
      }
    });
    this._receipt = out;
    this.stats.inbound = out;
  }

  _gathered(pc, timeoutMs) {
    if (pc.iceGatheringState === 'complete') return Promise.resolve();
    return new Promise((resolve) => {
      const t = setTimeout(resolve, timeoutMs);
      pc.addEventListener('icegatheringstatechange', () => {
        if (pc.iceGatheringState === 'complete') { clearTimeout(t); resolve(); }
      });
    });
  }

  _untilDropped() { return this._dropped.then((why) => { this._set('dropped', why); }); }

  _setVideoInfo(info) {
    if (info && info.marker) {
      this.videoInfo = info;
      this.marker = new MarkerReader(info.marker, info.width);
      this.lumas = new LumaKeeper(this.keepLumaEvery || 0, info.width, info.height);
      this.dispatchEvent(new CustomEvent('video-info', { detail: info }));
    }
  }

  // Push-to-talk: the microphone's track while held, null (nothing sent) when released.
  async talk(track) {
    this.talkTrack = track;
    if (this.audioTransceiver) await this.audioTransceiver.sender.replaceTrack(track);
  }

  _onTrack(ev) {
    if (ev.track.kind === 'audio') {
      this.dispatchEvent(new CustomEvent('audio', { detail: ev.track }));
      return;
    }
    const receiver = ev.receiver;
    // Ask for the smallest playout delay the browser allows: this is live control.
    try { receiver.jitterBufferTarget = 0; } catch (e) { /* not supported */ }
    try { receiver.playoutDelayHint = 0; } catch (e) { /* not supported */ }
    this.video.srcObject = new MediaStream([ev.track]);
    this.video.play().catch(() => {});
    const gen = (this._gen = (this._gen || 0) + 1);
    const onFrame = (now, meta) => {
      if (gen !== this._gen) return; // a newer connection has its own loop
      this._frame(now, meta);
      this.video.requestVideoFrameCallback(onFrame);
    };
    this.video.requestVideoFrameCallback(onFrame);
  }

  _frame(now, meta) {
    this.stats.framesDecoded += 1;
    this._fpsCount += 1;
    const t = nowMs();
    if (t - this._fpsT >= 1000) {
      this.stats.fps = (this._fpsCount * 1000) / (t - this._fpsT);
      this._fpsCount = 0; this._fpsT = t;
    }
    if (!this.marker) return;
    const n = this.marker.read(this.video);
    if (n === null) return;
    this.stats.markersRead += 1;
    this.stats.lastMarker = n;
    if (this.lumas) this.lumas.offer(this.video, n);
    const base = performance.timeOrigin + this.clockOffset;
    // Never before the frame went to the compositor (Chromium's expected display time
    // can lag behind it when frames are shown at once).
    const presented = base + Math.max(meta.expectedDisplayTime || now, meta.presentationTime || 0);
    const item = [n, presented, base + now];
    if (meta.receiveTime && meta.presentationTime) {  // WebRTC sources: when the last packet came, decode time
      item.push(base + meta.receiveTime, (meta.processingDuration || 0) * 1000, base + meta.presentationTime);
      // The picture may already be a later frame than the one these times describe:
      // the RTP timestamp names the right one.
      if (typeof meta.rtpTimestamp === 'number') item.push(meta.rtpTimestamp);
    }
    this.reports.push(item);
    if (this.reports.length >= REPORT_EVERY) this.flushReports();
    this.dispatchEvent(new CustomEvent('frame', { detail: { marker: n, meta } }));
  }

  flushReports() {
    if (this.reports.length) { this.sendUnreliable({ type: 'frames', items: this.reports }); this.reports = []; }
  }

  _onChannel(ch) {
    if (ch.label === 'pose') {
      this.pose = ch;
      // The server's arm preview comes this way, newest wins (the ghost in main.js).
      ch.onmessage = (ev) => {
        let msg;
        try { msg = JSON.parse(ev.data); } catch (e) { return; }
        if (msg && msg.type === 'arm_pose') this.dispatchEvent(new CustomEvent('arm-pose', { detail: msg }));
      };
    }
    if (ch.label === 'control') {
      this.control = ch;
      ch.onmessage = (ev) => this._onMessage(ev.data);
      ch.onclose = () => this._drop && this._drop('control channel closed');
      const start = () => {
        this.sendControl({ type: 'hello', t: nowMs() });
        this._openPoseLink();
        this._timers.push(setInterval(() => this.sendUnreliable({ type: 'heartbeat', t: nowMs() }), HEARTBEAT_MS));
        this._timers.push(setInterval(() => this.ping(), PING_MS));
        this._timers.push(setInterval(() => this._receiptStats(), 1000));
        this.ping();
      };
      if (ch.readyState === 'open') start(); else ch.onopen = start;
    }
  }

  ping() { this.sendControl({ type: 'ping', id: Math.floor(Math.random() * 1e9), t: nowMs() }); }

  _onMessage(data) {
    let msg;
    try { msg = JSON.parse(data); } catch (e) { return; }
    this.stats.events += 1;
    if (msg.type === 'pong' && typeof msg.t === 'number') {
      const t1 = nowMs();
      this.rtt = t1 - msg.t;
      if (this.sharedClock) {  // the server runs on this machine: its clock is the wall clock here
        this.clockOffset = Date.now() - nowMs();
      } else {
        this._clockSamples.push([this.rtt, msg.server_time - (msg.t + this.rtt / 2)]);
        if (this._clockSamples.length > CLOCK_SAMPLES) this._clockSamples.shift();
        // The fastest recent round trip is the one least skewed by queueing on either side.
        this.clockOffset = this._clockSamples.reduce((a, b) => (b[0] < a[0] ? b : a))[1];
      }
    }
    if (msg.type === 'pose_link' && msg.state === 'closed') this._closePoseLink();
    if (msg.type === 'welcome') {
      this._setVideoInfo(msg.video);
      if (msg.arm) { this.armInfo = msg.arm; this.dispatchEvent(new CustomEvent('arm-info', { detail: msg.arm })); }
    }
    this.dispatchEvent(new CustomEvent('message', { detail: msg }));
  }

  sendControl(msg) {
    if (this.control && this.control.readyState === 'open') {
      this.control.send(JSON.stringify(msg));
      return true;
    }
    return false;
  }

  // Heartbeats and frame reports: frequent, and the next one replaces a lost one. On the
  // unreliable channel they never wait for a retransmission, and they add nothing to
  // the reliable channel, whose lost messages, on a lossy link, hold the whole
  // association's window (and with it the poses) until they are resent.
  sendUnreliable(msg) {
    if (this.pose && this.pose.readyState === 'open' && this.pose.bufferedAmount < POSE_QUEUE_BYTES) {
      this.pose.send(JSON.stringify(msg));
      return true;
    }
    return this.sendControl(msg);
  }

  sendPose(msg) {
    const link = this.linkPose;
    if (link && link.readyState === 'open' && link.bufferedAmount < POSE_QUEUE_BYTES) {
      link.send(JSON.stringify(msg));
      this.stats.posesSent += 1;
      this.stats.posesLinked = (this.stats.posesLinked || 0) + 1;
      return true;
    }
    if (this.pose && this.pose.readyState === 'open' && this.pose.bufferedAmount < POSE_QUEUE_BYTES) {
      this.pose.send(JSON.stringify(msg));
      this.stats.posesSent += 1;
      return true;
    }
    return false;
  }

  _teardown() {
    for (const t of this._timers) clearInterval(t);
    this._receipt = null;
    this._timers = [];
    this._closePoseLink();
    if (this.pc) { try { this.pc.close(); } catch (e) { /* closed */ } }
    this.pc = null; this.pose = null; this.control = null;
    this.video.srcObject = null;
  }

  // Simulate a lost link (tests): drop the peer without telling the server, and stay
  // away for `holdMs` before reconnecting.
  drop(holdMs = 0) {
    this._backoff = Math.max(this._backoff, holdMs);
    if (this._drop) this._drop('dropped by the page');
  }

  // End a simulated loss early (tests): reconnect now rather than when the hold is over.
  comeBack() {
    if (this._wake) this._wake();
  }

  // Leave cleanly: tell the server at once, so control is free for the next operator.
  close() {
    this._closing = true;
    if (this.sessionId) {
      fetch(`/api/sessions/${this.sessionId}`, { method: 'DELETE', headers: this.headers(), keepalive: true })
        .catch(() => {});
    }
    if (this._drop) this._drop('closed');
    this._teardown();
  }
}
