// The 3D view: the robot drawn from the server's `hello` (primitives, or Unitree's meshes with
// --meshes), posed from each state frame; hand handles to drag (pose via server-side IK, or a
// force pulled out of the hand); true and estimated force arrows; the envelope point cloud.
// The world is z-up, in metres, as the server's.

import * as THREE from 'three';
import { OrbitControls } from 'three/examples/jsm/controls/OrbitControls.js';
import { STLLoader } from 'three/examples/jsm/loaders/STLLoader.js';

/** Metres of arrow per newton (40 N draws 0.4 m). */
export const ARROW_M_PER_N = 0.01;

const HAND_COLORS = [0x3b82f6, 0xef4444];

export class RobotView {
  constructor(canvas, hello, callbacks) {
    this.canvas = canvas;
    this.callbacks = callbacks; // { handTarget(hand, position), force(hand, vector) }
    this.dragMode = 'pose';
    this.follow = true;
    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio, 2));
    this.renderer.shadowMap.enabled = true;
    this.renderer.shadowMap.type = THREE.PCFSoftShadowMap;
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0xeef1f5);
    this.camera = new THREE.PerspectiveCamera(45, 1, 0.02, 100);
    this.camera.up.set(0, 0, 1);
    this.camera.position.set(2.4, -2.0, 1.5);
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.target.set(0, 0, 0.9);
    this.controls.enableDamping = true;
    this.addEnvironment();
    // Meshes drawn, and the links whose mesh could not be loaded (drawn as stand-ins).
    this.meshesLoaded = 0;
    this.meshFailures = [];
    this.onMeshMissing = callbacks.meshMissing;
    this.bodies = hello.bodies.map((b) => this.addBody(b));
    this.addHands();
    this.addBalance();
    // The probe's clouds, one per hand, moved with the hand they were probed at.
    this.envelope = new THREE.Group();
    this.envelopeClouds = [];
    this.scene.add(this.envelope);
    this.show = { com: true, support: true, cop: true, capture: true };
    this.raycaster = new THREE.Raycaster();
    this.drag = null;
    this.lastFrame = null;
    this.bindPointer();
    this.resize();
    new ResizeObserver(() => this.resize()).observe(canvas.parentElement);
    this.renderer.setAnimationLoop(() => this.render());
  }

  addEnvironment() {
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x8d9199, 1.2));
    const sun = new THREE.DirectionalLight(0xffffff, 2.2);
    sun.position.set(2, -3, 5);
    sun.castShadow = true;
    sun.shadow.mapSize.set(2048, 2048);
    Object.assign(sun.shadow.camera, { left: -2, right: 2, top: 2, bottom: -2, near: 0.5, far: 12 });
    this.sun = sun;
    this.scene.add(sun, sun.target);
    const ground = new THREE.Mesh(
      new THREE.PlaneGeometry(40, 40),
      new THREE.MeshStandardMaterial({ color: 0xd9dde3, roughness: 0.95 }),
    );
    ground.receiveShadow = true;
    this.scene.add(ground);
    const grid = new THREE.GridHelper(40, 80, 0x9aa3af, 0xc4cad3);
    grid.rotation.x = Math.PI / 2;
    grid.position.z = 0.001;
    this.scene.add(grid);
  }

  /** A mesh, retried after 0.5, 1 and 2 s when its download fails (a reset connection, a busy
   * server); then a translucent box stands in for it and `onMeshMissing` says so. */
  loadMesh(bodyName, v, holder, material, attempt) {
    new STLLoader().load(v.url, (geometry) => {
      geometry.computeVertexNormals();
      const mesh = new THREE.Mesh(geometry, material);
      mesh.scale.set(...v.scale);
      mesh.castShadow = true;
      holder.add(mesh);
      this.meshesLoaded += 1;
    }, undefined, () => {
      if (attempt < MESH_RETRIES) {
        setTimeout(() => this.loadMesh(bodyName, v, holder, material, attempt + 1), 500 * 2 ** attempt);
        return;
      }
      const standIn = new THREE.Mesh(
        new THREE.BoxGeometry(0.06, 0.06, 0.06),
        new THREE.MeshStandardMaterial({ color: 0xf97316, transparent: true, opacity: 0.6 }),
      );
      standIn.name = `${bodyName} (stand-in)`;
      holder.add(standIn);
      this.meshFailures.push(bodyName);
      this.onMeshMissing?.(bodyName, v.url);
    });
  }

  addBody(body) {
    const group = new THREE.Group();
    group.name = body.name;
    for (const v of body.visuals) {
      const material = new THREE.MeshStandardMaterial({
        color: robotColor(v.rgba),
        roughness: 0.55,
        metalness: 0.1,
        transparent: v.rgba[3] < 1,
        opacity: v.rgba[3],
      });
      const holder = new THREE.Group();
      setPose(holder, v.origin);
      group.add(holder);
      const put = (geometry, alongZ) => {
        const mesh = new THREE.Mesh(geometry, material);
        if (alongZ) mesh.rotation.x = Math.PI / 2; // three's cylinders run along y, URDF's along z
        mesh.castShadow = true;
        mesh.receiveShadow = true;
        holder.add(mesh);
      };
      switch (v.shape) {
        case 'box': put(new THREE.BoxGeometry(...v.size), false); break;
        case 'cylinder': put(new THREE.CylinderGeometry(v.radius, v.radius, v.length, 24), true); break;
        case 'capsule': put(new THREE.CapsuleGeometry(v.radius, v.length, 6, 16), true); break;
        case 'sphere': put(new THREE.SphereGeometry(v.radius, 24, 16), false); break;
        case 'mesh':
          this.loadMesh(body.name, v, holder, material, 0);
          break;
        default: break;
      }
    }
    this.scene.add(group);
    return group;
  }

  addHands() {
    this.hands = HAND_COLORS.map((color, i) => {
      const handle = new THREE.Mesh(
        new THREE.SphereGeometry(0.045, 24, 16),
        new THREE.MeshStandardMaterial({ color, transparent: true, opacity: 0.55, depthTest: false }),
      );
      handle.renderOrder = 2;
      handle.userData.hand = i;
      const truth = new THREE.ArrowHelper(new THREE.Vector3(0, 0, -1), new THREE.Vector3(), 0.1, COLORS.truth, 0.05, 0.03);
      const estimate = new THREE.ArrowHelper(new THREE.Vector3(0, 0, -1), new THREE.Vector3(), 0.1, COLORS.estimate, 0.05, 0.03);
      const pull = new THREE.ArrowHelper(new THREE.Vector3(0, 0, -1), new THREE.Vector3(), 0.1, COLORS.pull, 0.06, 0.04);
      // The estimate's head is a wider wire cone around the truth's solid one: both stay visible
      // when they agree exactly.
      estimate.cone.material.wireframe = true;
      estimate.userData.headScale = 1.8;
      for (const a of [truth, estimate, pull]) {
        a.visible = false;
        a.line.material.depthTest = false;
        a.cone.material.depthTest = false;
        a.renderOrder = 3;
        this.scene.add(a);
      }
      this.scene.add(handle);
      return { handle, truth, estimate, pull };
    });
  }

  /** The balance overlay: the COM (a sphere and its ground point on a vertical line), the
   * support polygon (outline and fill on the ground), the centre of pressure, the capture point. */
  addBalance() {
    const onGround = (mesh) => {
      mesh.renderOrder = 4;
      mesh.material.depthTest = false;
      this.scene.add(mesh);
      return mesh;
    };
    const disc = (radius, color) => onGround(new THREE.Mesh(
      new THREE.CircleGeometry(radius, 32), new THREE.MeshBasicMaterial({ color, transparent: true, opacity: 0.95 })));
    const ring = (radius, color) => onGround(new THREE.Mesh(
      new THREE.RingGeometry(radius * 0.65, radius, 32), new THREE.MeshBasicMaterial({ color, side: THREE.DoubleSide })));
    const com = onGround(new THREE.Mesh(new THREE.SphereGeometry(0.035, 20, 14), new THREE.MeshBasicMaterial({ color: COLORS.com })));
    const comGround = ring(0.035, COLORS.com);
    const comLine = new THREE.Line(new THREE.BufferGeometry().setFromPoints([new THREE.Vector3(), new THREE.Vector3()]),
      new THREE.LineDashedMaterial({ color: COLORS.com, dashSize: 0.03, gapSize: 0.02, depthTest: false }));
    comLine.renderOrder = 4;
    this.scene.add(comLine);
    const polygon = new THREE.LineLoop(new THREE.BufferGeometry(), new THREE.LineBasicMaterial({ color: COLORS.support, depthTest: false }));
    polygon.renderOrder = 4;
    this.scene.add(polygon);
    const fill = onGround(new THREE.Mesh(new THREE.BufferGeometry(),
      new THREE.MeshBasicMaterial({ color: COLORS.support, transparent: true, opacity: 0.18, side: THREE.DoubleSide })));
    const cop = disc(0.02, COLORS.cop);
    const capture = ring(0.03, COLORS.capture);
    this.balance = { com, comGround, comLine, polygon, fill, cop, capture };
  }

  updateBalance(b) {
    const o = this.balance;
    const z = 0.004; // just above the floor's grid
    const show = this.show;
    o.com.visible = o.comGround.visible = o.comLine.visible = show.com;
    o.com.position.set(...b.com_m);
    o.comGround.position.set(b.com_m[0], b.com_m[1], z);
    o.comLine.geometry.setFromPoints([new THREE.Vector3(...b.com_m), new THREE.Vector3(b.com_m[0], b.com_m[1], z)]);
    o.comLine.computeLineDistances();
    const corners = b.support_polygon_m.map(([x, y]) => new THREE.Vector3(x, y, z));
    o.polygon.visible = o.fill.visible = show.support && corners.length >= 3;
    if (corners.length >= 3) {
      o.polygon.geometry.setFromPoints(corners);
      const shape = new THREE.Shape(corners.map((c) => new THREE.Vector2(c.x, c.y)));
      o.fill.geometry.dispose();
      o.fill.geometry = new THREE.ShapeGeometry(shape);
      o.fill.position.z = z - 0.001;
    }
    o.cop.visible = show.cop && Boolean(b.cop_m);
    if (b.cop_m) o.cop.position.set(b.cop_m[0], b.cop_m[1], z + 0.001);
    o.capture.visible = show.capture && Boolean(b.capture_point_m);
    if (b.capture_point_m) o.capture.position.set(b.capture_point_m[0], b.capture_point_m[1], z + 0.002);
  }

  /** Camera presets: front, side, top, or back to the start (follow keeps tracking the pelvis). */
  cameraPreset(name) {
    const t = this.controls.target;
    const offsets = { front: [2.8, 0, 0.4], side: [0, -2.8, 0.4], top: [0.01, 0, 3.2], reset: [2.4, -2.0, 0.6] };
    const o = offsets[name] ?? offsets.reset;
    if (name === 'reset' && this.lastFrame) t.set(this.lastFrame.bodies[0][0], this.lastFrame.bodies[0][1], 0.9);
    this.camera.position.set(t.x + o[0], t.y + o[1], t.z + o[2]);
    this.camera.lookAt(t);
    this.controls.update();
  }

  /** What is under the pointer: a hand (its forces) or a body (its name), for the tooltip. */
  hoverInfo(e) {
    if (!this.lastFrame) return null;
    this.raycaster.setFromCamera(this.ndc(e), this.camera);
    const hands = this.raycaster.intersectObjects(this.hands.map((h) => h.handle));
    if (hands.length) {
      const i = hands[0].object.userData.hand;
      const h = this.lastFrame.hands[i];
      const fmt = (v) => (v ? `[${v.map((x) => x.toFixed(1)).join(', ')}] N` : 'no ground truth');
      const estimated = this.lastFrame.fallen ? 'none while the robot is down' : fmt(h.force_estimated_n);
      return `${i ? 'right' : 'left'} hand\ntrue force ${fmt(h.force_true_n)}\nestimated ${estimated}`;
    }
    const bodies = this.raycaster.intersectObjects(this.bodies, true);
    if (bodies.length) {
      let o = bodies[0].object;
      while (o && !this.bodies.includes(o)) o = o.parent;
      if (o) return o.name.replace(/_link$/, '');
    }
    return null;
  }

  /** Poses everything from a `state` frame. */
  update(frame, showEstimate) {
    this.lastFrame = frame;
    if (frame.balance) this.updateBalance(frame.balance);
    // The probe's clouds ride with their hands.
    for (const cloud of this.envelopeClouds) cloud.position.set(...frame.hands[cloud.userData.hand].point_m);
    frame.bodies.forEach((p, i) => this.bodies[i] && setPose(this.bodies[i], p));
    frame.hands.forEach((h, i) => {
      const hand = this.hands[i];
      const point = new THREE.Vector3(...h.point_m);
      if (!(this.drag && this.drag.hand === i && this.drag.mode === 'pose')) hand.handle.position.copy(point);
      setArrow(hand.truth, point, h.force_true_n ?? [0, 0, 0]);
      setArrow(hand.estimate, point, showEstimate ? h.force_estimated_n : [0, 0, 0]);
    });
    if (this.follow) {
      const pelvis = frame.bodies[0];
      const delta = new THREE.Vector3(pelvis[0], pelvis[1], 0.9).sub(this.controls.target);
      this.controls.target.add(delta);
      this.camera.position.add(delta);
    }
    const pelvis = frame.bodies[0];
    this.sun.position.set(pelvis[0] + 2, pelvis[1] - 3, 5);
    this.sun.target.position.set(pelvis[0], pelvis[1], 0);
  }

  /** Draws the probe's result: per probed hand a cloud of points, one per direction at
   * direction × critical force (1 cm per N) from the hand, coloured by that force (red: topples
   * easily; green: stood the probe's maximum), anchored to the hand as it moves. */
  showEnvelope(result, visible) {
    this.envelope.clear();
    this.envelopeClouds = [];
    const hands = result.hands === 'right' ? [1] : result.hands === 'both' ? [0, 1] : [0];
    for (const h of hands) {
      const positions = [];
      const colors = [];
      for (const p of result.points) {
        const d = new THREE.Vector3(...p.direction).multiplyScalar(p.critical_n * ARROW_M_PER_N);
        positions.push(...d.toArray());
        const c = envelopeColor(p.critical_n / result.max_force_n);
        colors.push(c.r, c.g, c.b);
      }
      const geometry = new THREE.BufferGeometry();
      geometry.setAttribute('position', new THREE.Float32BufferAttribute(positions, 3));
      geometry.setAttribute('color', new THREE.Float32BufferAttribute(colors, 3));
      const cloud = new THREE.Points(geometry, new THREE.PointsMaterial({ size: 0.045, vertexColors: true, depthTest: false }));
      cloud.renderOrder = 5;
      cloud.userData.hand = h;
      cloud.position.set(...(this.lastFrame?.hands[h].point_m ?? result.hand_points_m[h]));
      this.envelope.add(cloud);
      this.envelopeClouds.push(cloud);
    }
    this.envelope.visible = visible;
  }

  bindPointer() {
    const el = this.canvas;
    el.addEventListener('pointerdown', (e) => {
      const hit = this.pick(e);
      if (hit === null) return;
      e.preventDefault();
      el.setPointerCapture(e.pointerId);
      this.controls.enabled = false;
      const start = this.hands[hit].handle.position.clone();
      const normal = new THREE.Vector3();
      this.camera.getWorldDirection(normal);
      this.drag = { hand: hit, mode: this.dragMode, plane: new THREE.Plane().setFromNormalAndCoplanarPoint(normal, start), origin: start, lastSent: 0 };
    });
    el.addEventListener('pointermove', (e) => {
      if (!this.drag) return;
      const p = this.planePoint(e);
      if (!p) return;
      this.dragTo(p, false);
    });
    const end = (e) => {
      if (!this.drag) return;
      const p = this.planePoint(e);
      if (p) this.dragTo(p, true);
      this.hands[this.drag.hand].pull.visible = false;
      this.drag = null;
      this.controls.enabled = true;
    };
    el.addEventListener('pointerup', end);
    el.addEventListener('pointercancel', end);
  }

  dragTo(p, final) {
    const d = this.drag;
    const now = performance.now();
    const due = final || now - d.lastSent > 50; // 20 commands/s while dragging
    if (d.mode === 'pose') {
      this.hands[d.hand].handle.position.copy(p);
      if (due) {
        this.callbacks.handTarget(d.hand, p.toArray());
        d.lastSent = now;
      }
    } else {
      const force = p.clone().sub(d.origin).divideScalar(ARROW_M_PER_N);
      setArrow(this.hands[d.hand].pull, d.origin, force.toArray());
      if (due) {
        this.callbacks.force(d.hand, force.toArray().map((v) => Math.round(v * 10) / 10));
        d.lastSent = now;
      }
    }
  }

  ndc(e) {
    const r = this.canvas.getBoundingClientRect();
    return new THREE.Vector2(((e.clientX - r.left) / r.width) * 2 - 1, -((e.clientY - r.top) / r.height) * 2 + 1);
  }

  pick(e) {
    this.raycaster.setFromCamera(this.ndc(e), this.camera);
    const hits = this.raycaster.intersectObjects(this.hands.map((h) => h.handle));
    return hits.length ? hits[0].object.userData.hand : null;
  }

  planePoint(e) {
    this.raycaster.setFromCamera(this.ndc(e), this.camera);
    const out = new THREE.Vector3();
    return this.raycaster.ray.intersectPlane(this.drag.plane, out) ? out : null;
  }

  /** Page coordinates of a hand handle (for tests and tooltips). */
  handScreenPosition(hand) {
    const p = this.hands[hand].handle.position.clone().project(this.camera);
    const r = this.canvas.getBoundingClientRect();
    return { x: r.left + ((p.x + 1) / 2) * r.width, y: r.top + ((1 - p.y) / 2) * r.height };
  }

  resize() {
    const parent = this.canvas.parentElement;
    const w = parent.clientWidth;
    const h = parent.clientHeight;
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / Math.max(h, 1);
    this.camera.updateProjectionMatrix();
  }

  render() {
    this.controls.update();
    this.renderer.render(this.scene, this.camera);
  }
}

/** The scene's colours, one meaning each (the legend lists them). */
export /** Downloads of a mesh tried again before a stand-in is drawn. */
const MESH_RETRIES = 3;

const COLORS = {
  truth: 0xf59e0b, estimate: 0x06b6d4, pull: 0xa855f7,
  com: 0x111827, support: 0x16a34a, cop: 0xdc2626, capture: 0xd946ef,
};

/** The URDF's colours, with orange parts turned grey: orange means "true force" here. */
function robotColor(rgba) {
  const [r, g, b] = rgba;
  const orange = r > 0.7 && g > 0.25 && g < 0.75 && b < 0.35;
  return orange ? new THREE.Color(0.55, 0.57, 0.6) : new THREE.Color(r, g, b);
}

/** Red (0: topples at no force) through yellow to green (1: stood the probe's maximum). */
export function envelopeColor(fraction) {
  return new THREE.Color().setHSL(0.33 * Math.max(0, Math.min(1, fraction)), 0.85, 0.45);
}

function setPose(object, p) {
  object.position.set(p[0], p[1], p[2]);
  object.quaternion.set(p[3], p[4], p[5], p[6]);
}

function setArrow(arrow, origin, force) {
  const f = new THREE.Vector3(...force);
  const n = f.length();
  arrow.visible = n > 0.5;
  if (!arrow.visible) return;
  const length = n * ARROW_M_PER_N;
  const head = arrow.userData.headScale ?? 1;
  arrow.position.copy(origin);
  arrow.setDirection(f.divideScalar(n));
  arrow.setLength(length, Math.min(0.08, 0.3 * length + 0.02), head * Math.min(0.05, 0.2 * length + 0.015));
}
