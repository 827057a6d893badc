// The gripper's ghost drawn for each eye: a light model of the jaws, the tool point and
// the wrist's markers (from the robot description the server sends), placed where that
// eye's camera sees the commanded pose. Each eye gets its own copy on its dome's layer
// (1 left, 2 right), put relative to that eye by the cameras' mount, so the direction
// and the disparity are the camera's: the ghost sits where the real gripper will appear.
// Without a headset the same ghost is drawn over the flat video (GhostOverlay).
import * as THREE from 'three';
import { bodyToEye, eyePixel, mv } from './ghost_model.js';

const COLOUR = 0x55ddff;

function eyeToDomeMatrix() {
  // Columns: the eye's x (forward), y (left), z (up) in the dome's axes.
  return new THREE.Matrix4().set(0, -1, 0, 0, 0, 0, 1, 0, -1, 0, 0, 0, 0, 0, 0, 1);
}

function pose4(p, r) {
  return new THREE.Matrix4().set(r[0][0], r[0][1], r[0][2], p[0], r[1][0], r[1][1], r[1][2], p[1],
    r[2][0], r[2][1], r[2][2], p[2], 0, 0, 0, 1);
}

function boxMesh(b, material) {
  const m = new THREE.Mesh(new THREE.BoxGeometry(...b.size), material);
  m.position.set(...b.centre);
  return m;
}

// Points of the gripper (tool frame) to outline over the flat video.
function outlinePoints(shape, opening) {
  const corners = (b, angle, hinge) => {
    const out = [];
    for (const sx of [-0.5, 0.5]) for (const sy of [-0.5, 0.5]) for (const sz of [-0.5, 0.5]) {
      const local = [b.centre[0] + sx * b.size[0], b.centre[1] + sy * b.size[1], b.centre[2] + sz * b.size[2]];
      if (!hinge) { out.push(local); continue; }
      const c = Math.cos(angle), s = Math.sin(angle);
      out.push([hinge[0] + c * local[0] + s * local[2], hinge[1] + local[1], hinge[2] - s * local[0] + c * local[2]]);
    }
    return out;
  };
  return {
    fixed: corners(shape.fixed_jaw, 0, null),
    finger: corners(shape.finger, opening * shape.finger_open_angle, shape.finger_hinge),
  };
}

export class GhostView {
  constructor(scene) {
    this.scene = scene;
    this.eyes = [];
    this.material = new THREE.MeshBasicMaterial({ color: COLOUR, transparent: true, opacity: 0, depthTest: false,
                                                  depthWrite: false });
    this.shape = null;
    this.toDome = eyeToDomeMatrix();
  }

  setShape(shape) {
    this.shape = shape;
    for (const e of this.eyes) this.scene.remove(e.group);
    this.eyes = [0, 1].map((eye) => {
      const group = new THREE.Group();
      group.matrixAutoUpdate = false;
      group.add(boxMesh(shape.fixed_jaw, this.material));
      const hinge = new THREE.Group();
      hinge.position.set(...shape.finger_hinge);
      hinge.add(boxMesh(shape.finger, this.material));
      group.add(hinge);
      const tip = new THREE.Mesh(new THREE.SphereGeometry(0.008, 12, 8), this.material);
      group.add(tip);
      for (const m of shape.markers) {
        const marker = new THREE.Mesh(new THREE.SphereGeometry(shape.marker_radius, 16, 10), this.material);
        marker.position.set(...m);
        group.add(marker);
      }
      group.traverse((o) => { o.layers.set(eye === 0 ? 1 : 2); o.renderOrder = 5; });
      group.name = eye === 0 ? 'ghost-left' : 'ghost-right';
      this.scene.add(group);
      return { group, hinge };
    });
  }

  // ghost: { p, r } in the body frame; eyes: each eye's world position and its dome's yaw.
  place(ghost, mount, eyes, opacity, opening) {
    if (!this.shape) return;
    this.material.opacity = opacity;
    const tool = pose4(ghost.p, ghost.r);
    this.eyes.forEach((e, i) => {
      e.group.visible = opacity > 0.01;
      const eyeP = i === 0 ? mount.left : mount.right;
      const bodyToEyeM = pose4(eyeP, mount.rotation).invert();
      const world = new THREE.Matrix4().makeTranslation(...eyes[i].position)
        .multiply(new THREE.Matrix4().makeRotationY(eyes[i].yaw))
        .multiply(this.toDome).multiply(bodyToEyeM).multiply(tool);
      e.group.matrix.copy(world);
      e.group.matrixWorldNeedsUpdate = true;
      e.hinge.rotation.set(0, opening * this.shape.finger_open_angle, 0);
    });
  }

  // World positions of the tool point and the markers per eye (for diagnostics).
  worldPoints() {
    return this.eyes.map((e) => ({
      tool: new THREE.Vector3().applyMatrix4(e.group.matrix).toArray(),
      markers: this.shape.markers.map((m) => new THREE.Vector3(...m).applyMatrix4(e.group.matrix).toArray()),
    }));
  }
}

// Where a tool-frame point of the ghost lands in each eye's image (pixels of the full
// frame the server describes, y down), or null outside the lens.
export function ghostPixels(ghost, mount, info, toolPoint) {
  const body = [0, 1, 2].map((k) => ghost.p[k] + mv(ghost.r, toolPoint)[k]);
  return [0, 1].map((eye) => {
    const lens = (eye && info.lens_right) || info.lens;
    const px = eyePixel(lens, bodyToEye(mount, eye, body));
    return px && [px[0] + eye * lens.width, px[1]];
  });
}

// The desktop fallback's ghost: outlines of the jaws and the markers over the flat video.
export class GhostOverlay {
  constructor(video) {
    this.video = video;
    this.canvas = document.createElement('canvas');
    this.canvas.id = 'ghost-overlay';
    video.insertAdjacentElement('afterend', this.canvas);
  }

  draw(ghost, mount, info, shape, opacity, opening) {
    const v = this.video, c = this.canvas, g = c.getContext('2d');
    const rect = v.getBoundingClientRect(), stage = v.parentElement.getBoundingClientRect();
    Object.assign(c.style, { left: `${rect.left - stage.left}px`, top: `${rect.top - stage.top}px`,
                             width: `${rect.width}px`, height: `${rect.height}px` });
    if (c.width !== Math.round(rect.width) || c.height !== Math.round(rect.height)) {
      c.width = Math.round(rect.width); c.height = Math.round(rect.height);
    }
    g.clearRect(0, 0, c.width, c.height);
    if (!ghost || !mount || !info || !shape || opacity <= 0.01 || !v.videoWidth) return;
    // The element shows the full frame (both eyes) or one eye, cropped by object-fit: cover.
    const view = v.className || 'both';
    const shownW = view === 'both' ? info.width : info.lens.width, x0 = view === 'right' ? info.lens.width : 0;
    const k = Math.min(c.width / shownW, c.height / info.height);
    const ox = (c.width - shownW * k) / 2, oy = (c.height - info.height * k) / 2;
    const toCanvas = (px) => px && [ox + (px[0] - x0) * k, oy + px[1] * k];
    g.globalAlpha = Math.min(1, opacity * 1.3);
    g.strokeStyle = '#55ddff'; g.fillStyle = '#55ddff'; g.lineWidth = 2;
    const parts = outlinePoints(shape, opening);
    for (const pts of [parts.fixed, parts.finger]) {
      const eyes = pts.map((p) => ghostPixels(ghost, mount, info, p));
      for (const eye of [0, 1]) {
        const xy = eyes.map((e) => toCanvas(e[eye]));
        if (xy.filter(Boolean).length < 2) continue;
        // The box's edges: corners that differ in one coordinate.
        for (let a = 0; a < 8; a++) for (const bit of [1, 2, 4]) {
          const b = a ^ bit;
          if (b < a || !xy[a] || !xy[b]) continue;
          g.beginPath(); g.moveTo(...xy[a]); g.lineTo(...xy[b]); g.stroke();
        }
      }
    }
    for (const m of shape.markers) {
      for (const px of ghostPixels(ghost, mount, info, m)) {
        const xy = toCanvas(px);
        if (xy) { g.beginPath(); g.arc(xy[0], xy[1], 4, 0, 2 * Math.PI); g.fill(); }
      }
    }
    g.globalAlpha = 1;
  }
}
