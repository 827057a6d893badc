// The operator's heads-up display: who commands, who holds control, link quality,
// latency, arm and base state, and the autonomy's requests to answer. The same state
// drives the page overlay (desktop) and a panel in front of the eyes (headset).
import * as THREE from 'three';

const $ = (id) => document.getElementById(id);

// How old the newest camera frame is: the operator must know when the picture froze.
export function frameAgeText(ms) {
  if (ms == null || !Number.isFinite(ms)) return 'none';
  return ms < 1000 ? `${ms.toFixed(0)} ms` : `${(ms / 1000).toFixed(1)} s`;
}

// Whether the run is being recorded, and a recording that stopped (a full disk).
export function recordingText(r) {
  if (!r) return '';
  return r.error ? '  REC STOPPED' : '  REC';
}

// How the link to the robot is doing, from the server's encoder (its bitrate, the loss
// and round trip the page's reports gave it, what the ladder sends) and the page's own
// receipt: "LINK POOR" once either says so.
export function linkText(l, page) {
  if (!l) return '';
  const loss = Math.max(l.loss || 0, (page && page.loss) || 0);
  const poor = l.quality === 'poor' || loss > 0.05;
  const parts = [`${((l.target_kbps || 0) / 1000).toFixed(1)} Mb/s`, `loss ${(loss * 100).toFixed(1)} %`];
  if (l.rtt_ms != null) parts.push(`rtt ${l.rtt_ms.toFixed(0)} ms`);
  if (l.scale != null && l.scale < 1) parts.push(`${l.fps} fps at ${(l.scale * 100).toFixed(0)} % size`);
  else if (l.fps != null) parts.push(`${l.fps} fps`);
  return `${poor ? 'LINK POOR' : `link ${l.quality || 'good'}`}: ${parts.join(', ')}`;
}

// Which way the hand samples go where the server offers a pose link (--pose-link): on a
// peer of their own, straight to the arm's process, or on the session's channel (slower,
// behind the server's video) while that link is down; nothing where none is offered.
export function posesText(poseLink) {
  if (!poseLink) return '';
  return poseLink === 'open' ? 'poses: own link' : `poses: session channel (link ${poseLink})`;
}

// The robot's microphone level as a meter, and push-to-talk: the operator must know
// whether they are heard on site.
export function audioText(a, talking, pageLevel) {
  if (!a) return '';
  const level = pageLevel != null ? pageLevel : a.level_db;
  const bars = Math.max(0, Math.min(10, Math.round((level + 60) / 6)));
  const meter = `${'|'.repeat(bars)}${'.'.repeat(10 - bars)}`;
  const you = talking ? (a.operator_heard ? 'TALKING: heard on site' : 'TALKING...') : 'hold V / left trigger to talk';
  const fault = a.microphone_fault || a.speaker_fault;
  return `mic ${meter} ${level.toFixed(0)} dB  ${you}${fault ? `  (${fault})` : ''}`;
}

// Who holds a shared robot's lease (a handler's tablet may): the operator must know why
// the robot does not move, and whom a take would take it from.
export function leaseText(lease) {
  if (!lease) return '';
  if (lease.ours) return 'yours (this server)';
  if (lease.owner) return `HELD BY ${lease.owner}: the robot holds`;
  return `free: acquire it to drive${lease.lost ? ` (lost: ${lease.lost})` : ''}`;
}

// What the take-the-lease button says, or null when there is nothing to take.
export function leaseAction(lease) {
  if (!lease || lease.ours) return null;
  return lease.owner ? `Take the lease from ${lease.owner}` : 'Acquire the lease';
}

export class Hud {
  constructor() {
    this.state = { mode: '-', holder: '-', you: false, link: 'connecting', rtt: null, fps: 0,
                   latency: null, arm: '-', base: '-', autonomy: '-', request: null, notice: '' };
    this.canvas = document.createElement('canvas');
    this.canvas.width = 1024; this.canvas.height = 384;
    this.texture = new THREE.CanvasTexture(this.canvas);
    const mat = new THREE.MeshBasicMaterial({ map: this.texture, transparent: true, depthTest: false });
    this.panel = new THREE.Mesh(new THREE.PlaneGeometry(0.8, 0.3), mat);
    this.panel.position.set(0, -0.35, -1.2); // below the line of sight, attached to the head
    this.panel.renderOrder = 10;
    this._dirty = true;
  }

  update(patch) {
    Object.assign(this.state, patch);
    this._dirty = true;
    const s = this.state;
    $('hud-mode').textContent = s.estop && s.estop.engaged ? `E-STOP (${s.estop.stops.map((x) => x.by).join(', ')})`
      : s.mode;
    $('hud-holder').textContent = s.you ? `you (${s.holder})` : (s.holder || 'nobody');
    const lease = leaseText(s.lease);
    $('hud-lease-row').hidden = !lease;
    if (lease) $('hud-lease').textContent = lease;
    $('hud-link').textContent = `${s.link}${s.rtt != null ? `, rtt ${s.rtt.toFixed(0)} ms` : ''}, ${s.fps.toFixed(0)} fps`
      + `${s.frameAge != null ? `, frame ${frameAgeText(s.frameAge)} old` : ''}${recordingText(s.recording)}`;
    const poses = posesText(s.poseLink);
    $('hud-latency').textContent = (s.latency ? `glass-to-glass ${s.latency.p50.toFixed(0)} ms (p95 ${s.latency.p95.toFixed(0)})` : '-')
      + (poses ? `, ${poses}` : '');
    $('hud-quality').textContent = linkText(s.linkQuality, s.pageLink) || '-';
    const audio = audioText(s.audio, s.talking, s.audioLevel);
    $('hud-audio-row').hidden = !audio;
    if (audio) $('hud-audio').textContent = audio;
    $('hud-arm').textContent = s.arm;
    $('hud-ghost').textContent = s.ghost || '-';
    $('hud-base').textContent = s.base;
    $('hud-autonomy').textContent = s.autonomy || '-';
    $('hud-comfort').textContent = s.comfort || '-';
    $('hud-notice').textContent = s.notice || '';
    const req = $('hud-request');
    req.hidden = !s.request;
    if (s.request) $('hud-request-text').textContent = `Autonomy asks for you: ${s.request.reason}`;
  }

  drawPanel() {
    if (!this._dirty) return;
    this._dirty = false;
    const s = this.state, g = this.canvas.getContext('2d');
    g.clearRect(0, 0, 1024, 384);
    g.fillStyle = 'rgba(0,0,0,0.6)';
    g.fillRect(0, 0, 1024, 384);
    g.fillStyle = '#eee';
    g.font = '36px sans-serif';
    const lines = [
      `${s.mode}   control: ${s.you ? 'you' : (s.holder || 'nobody')}`,
      `link ${s.link}  ${s.rtt != null ? `rtt ${s.rtt.toFixed(0)} ms` : ''}  ${s.fps.toFixed(0)} fps`
        + `${s.frameAge != null ? `  frame ${frameAgeText(s.frameAge)}` : ''}${recordingText(s.recording)}`,
      `latency ${s.latency ? `${s.latency.p50.toFixed(0)} ms` : '-'}   arm ${s.arm}`,
    ];
    if (s.lease && !s.lease.ours) lines.push(`lease ${leaseText(s.lease)}`);
    const quality = linkText(s.linkQuality, s.pageLink);
    if (quality) lines.push(quality);
    if (s.poseLink && s.poseLink !== 'open') lines.push(posesText(s.poseLink)); // the slower way: say so
    if (s.ghost && /^STOPPED|^blocked/.test(s.ghost)) lines.push(`ghost: ${s.ghost}`);

    lines.forEach((l, i) => {
      g.fillStyle = l.startsWith('LINK POOR') || l.startsWith('ghost:') || l.startsWith('lease') ? '#f66' : '#eee';
      g.fillText(l, 24, 56 + i * 52);
    });
    if (s.adjusting) {
      g.fillStyle = '#9f9';
      g.fillText(s.comfort, 24, 280);
      g.fillText('stick: yaw / distance   X Y: eyes   press: meet', 24, 336);
    } else if (s.request) {
      g.fillStyle = '#fb3';
      g.fillText(`Request: ${s.request.reason}`, 24, 280);
      g.fillText('A accept   B decline', 24, 336);
    } else if (s.talking && s.audio) {
      g.fillStyle = s.audio.operator_heard ? '#9f9' : '#fb3';
      g.fillText(audioText(s.audio, s.talking, s.audioLevel), 24, 300);
    } else if (s.job && s.mode.startsWith('operator')) {
      g.fillStyle = '#9cf';
      g.fillText(`X: L2 -> ${s.job.behavior} ${s.job.target}   Y: next   B: L1`, 24, 300);
    } else if (s.notice) {
      g.fillStyle = '#fb3';
      g.fillText(s.notice, 24, 300);
    }
    this.texture.needsUpdate = true;
  }
}
