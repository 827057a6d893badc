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
