// The compositor path: where the browser has WebXR layers (the Quest's does) and the
// server streams VR180 (`--projection vr180`), the video goes to the headset's
// compositor as a stereo equirect media layer. The compositor samples the video itself
// at its refresh and reprojects head rotation, with no texture upload or dome drawn by
// the page; the page's projection layer above it, cleared transparent, carries only the
// HUD, the controllers and the ghost. Elsewhere (no layers, a fisheye stream, or
// `?layers=off`) the domes draw the video.

// Why the media layer is not used, or null when it can be.
export function mediaLayerRefusal(info, params, hasBinding = typeof XRMediaBinding !== 'undefined') {
  if (params.get('layers') === 'off') return 'layers off (?layers=off)';
  if (!hasBinding) return 'this browser has no WebXR layers';
  if (!info || info.projection !== 'vr180') return 'the stream is fisheye (the server sends VR180 with --projection vr180)';
  return null;
}

// A rotation about the vertical axis as a quaternion (x, y, z, w).
export function yawQuaternion(yaw) {
  return { x: 0, y: Math.sin(yaw / 2), z: 0, w: Math.cos(yaw / 2) };
}

export class MediaLayer {
  // `space`: the session's reference space; the layer's sphere is placed in it each frame.
  constructor(session, space, video) {
    this.session = session;
    this.space = space;
    this.layer = new XRMediaBinding(session).createEquirectLayer(video, {
      space,
      layout: 'stereo-left-right',
      centralHorizontalAngle: Math.PI, // VR180: 180 degrees across an eye ...
      upperVerticalAngle: Math.PI / 2, // ... and from straight up ...
      lowerVerticalAngle: -Math.PI / 2, // ... to straight down
      radius: 0, // at infinity, as the lenses see the scene
    });
  }

  // Beneath the page's own layer (three.js's projection layer), which is drawn over it.
  attach(pageLayer) {
    this.session.updateRenderState({ layers: [this.layer, pageLayer] });
  }

  // Centred on the head, turned by the comfort settings' yaw trim, as the domes are.
  place(head, yaw) {
    const p = { x: head.p[0], y: head.p[1], z: head.p[2] };
    this.layer.transform = new XRRigidTransform(p, yawQuaternion(yaw));
  }
}

// Which way the video goes in a headset session: the media layer where it can, the
// domes otherwise; it hides and shows the domes, and says on the HUD why not the layer.
export class VideoPath {
  // `notify(text)`: a notice for the HUD.
  constructor(renderer, video, params, notify) {
    Object.assign(this, { renderer, video, params, notify });
    this.layer = null;
    this.domes = [];
  }

  get name() { return this.layer ? 'media-layer' : 'domes'; }

  // New domes (a new stream description): shown only where no layer draws the video.
  setDomes(domes) {
    this.domes = domes;
    domes.forEach((d) => { d.visible = !this.layer; });
  }

  // Once the session has drawn (three.js's own layer exists), and at each new stream description.
  choose(session, info) {
    const refusal = mediaLayerRefusal(info, this.params);
    if (!session || !info) return;
    if (this.layer && refusal !== null) { // the stream is no longer VR180: back to the domes
      session.updateRenderState({ layers: [this.renderer.xr.getBaseLayer()] });
      this.end();
    }
    if (this.layer) return;
    if (refusal !== null) {
      if (info.projection === 'vr180') this.notify(`video on the domes: ${refusal}`);
      return;
    }
    try {
      const layer = new MediaLayer(session, this.renderer.xr.getReferenceSpace(), this.video);
      layer.attach(this.renderer.xr.getBaseLayer());
      this.layer = layer;
      this._showDomes(false);
    } catch (e) {
      this.notify(`video on the domes: the media layer failed (${e.message})`);
    }
  }

  end() {
    this.layer = null;
    this._showDomes(true);
  }

  place(head, yaw) { if (this.layer) this.layer.place(head, yaw); }

  // Before three.js draws the page's layer: a polyfilled compositor draws the media layer
  // with the page's WebGL context, so three.js forgets what it believes is bound (and keeps
  // the frame's target) rather than draw with the compositor's leftovers.
  beforeRender() {
    if (!this.layer) return;
    const target = this.renderer.getRenderTarget();
    this.renderer.resetState();
    this.renderer.setRenderTarget(target);
  }

  // fn once this frame's layers are drawn: a polyfilled compositor (Meta's) draws them
  // after the page's callback and then runs its task queue; elsewhere now.
  afterCompositing(session, fn) {
    if (this.layer && session && Array.isArray(session.taskQueue)) session.taskQueue.push(fn);
    else fn();
  }

  _showDomes(on) {
    this.domes.forEach((d) => { d.visible = on; });
    this.renderer.setClearColor(0x000000, on ? 1 : 0); // the page's layer is clear where the video shows through
  }
}
