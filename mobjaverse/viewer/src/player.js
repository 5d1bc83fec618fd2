// In-page 3D player of one Mobjaverse clip: three.js, playing the project's own glTF export
// (mobjaverse/writers/gltf.py): the asset's skinned mesh when the export has one, the bones otherwise.
//
//   const player = await MobjaversePlayer.create(container, { url, fps });
//   player.play(); player.pause(); player.toggle(); player.seek(frame); player.step(+1);
//   player.setSkeleton(true | false); player.dispose();
//
// Frames are shown at the clip's own rate: the animation time is snapped to whole frames of `fps`, so a
// 30 fps clip advances 30 poses a second whatever the display's refresh rate. Everything (three.js, the
// loader, the controls) is bundled into static/player.js by esbuild; nothing is fetched but `url`.

import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

const BACKGROUND = 0x20242b;

function el(tag, attrs = {}, parent = null) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === 'text') e.textContent = v;
    else e.setAttribute(k, v);
  }
  if (parent) parent.appendChild(e);
  return e;
}

// Joint nodes of the export: every node that is not a mesh, by glTF node index.
function jointObjects(gltf) {
  const byIndex = new Map();
  gltf.scene.traverse((obj) => {
    const m = gltf.parser.associations.get(obj);
    if (m && m.nodes !== undefined && !obj.isMesh && !obj.isSkinnedMesh && !gltf.parser.json.nodes[m.nodes].mesh) {
      byIndex.set(m.nodes, obj);
    }
  });
  return [...byIndex.entries()].sort((a, b) => a[0] - b[0]).map((e) => e[1]);
}

class SkeletonOverlay {
  // Lines from each joint to its parent and a point per joint, drawn over the mesh (no depth test).
  constructor(joints, size) {
    this.joints = joints;
    const set = new Set(joints);
    this.pairs = [];
    joints.forEach((j, i) => {
      if (j.parent && set.has(j.parent)) this.pairs.push([joints.indexOf(j.parent), i]);
    });
    this.linePos = new Float32Array(Math.max(this.pairs.length, 1) * 6);
    this.pointPos = new Float32Array(joints.length * 3);
    const lg = new THREE.BufferGeometry();
    lg.setAttribute('position', new THREE.BufferAttribute(this.linePos, 3));
    const pg = new THREE.BufferGeometry();
    pg.setAttribute('position', new THREE.BufferAttribute(this.pointPos, 3));
    const common = { depthTest: false, depthWrite: false, transparent: true };
    this.lines = new THREE.LineSegments(lg, new THREE.LineBasicMaterial({ color: 0x4fd1ff, ...common }));
    this.points = new THREE.Points(pg, new THREE.PointsMaterial({ color: 0xffc857, size: size, ...common }));
    this.lines.renderOrder = 10;
    this.points.renderOrder = 11;
    this.lines.frustumCulled = false;
    this.points.frustumCulled = false;
    this.group = new THREE.Group();
    this.group.add(this.lines, this.points);
    this._v = new THREE.Vector3();
  }

  update() {
    const w = this.joints.map((j) => j.getWorldPosition(new THREE.Vector3()));
    w.forEach((p, i) => p.toArray(this.pointPos, 3 * i));
    this.pairs.forEach(([a, b], k) => {
      w[a].toArray(this.linePos, 6 * k);
      w[b].toArray(this.linePos, 6 * k + 3);
    });
    this.lines.geometry.attributes.position.needsUpdate = true;
    this.points.geometry.attributes.position.needsUpdate = true;
  }
}

class Player {
  constructor(container, gltf, opts) {
    this.container = container;
    this.fps = opts.fps > 0 ? opts.fps : 30;
    this.playing = opts.autoplay !== false;
    this.frame = 0;
    this.listeners = [];
    this.last = performance.now();
    this.elapsed = 0;

    container.classList.add('mj-player');
    this.viewport = el('div', { class: 'mj-viewport' }, container);
    this.renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    this.renderer.setClearColor(BACKGROUND);
    this.canvas = this.renderer.domElement;
    this.canvas.setAttribute('data-testid', 'player-canvas');
    this.viewport.appendChild(this.canvas);

    this.scene = new THREE.Scene();
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x444455, 2.0));
    const sun = new THREE.DirectionalLight(0xffffff, 2.0);
    sun.position.set(3, 5, 4);
    this.scene.add(sun);
    this.scene.add(gltf.scene);
    this.gltf = gltf;

    this.mixer = new THREE.AnimationMixer(gltf.scene);
    const clip = gltf.animations[0];
    this.duration = clip ? clip.duration : 0;
    this.numFrames = Math.max(1, Math.round(this.duration * this.fps) + 1);
    if (clip) this.mixer.clipAction(clip).play();

    this.joints = jointObjects(gltf);
    this.hasMesh = false;
    gltf.scene.traverse((o) => {
      if (o.isMesh) {
        this.hasMesh = true;
        o.frustumCulled = false; // skinned vertices move far from the rest-pose bounds
        if (o.material) o.material.side = THREE.DoubleSide;
      }
    });
    const bounds = this._motionBounds();
    const size = bounds.getSize(new THREE.Vector3());
    const extent = Math.max(size.x, size.y, size.z, 1e-3);
    this.skeleton = new SkeletonOverlay(this.joints, extent * 0.015);
    this.scene.add(this.skeleton.group);
    this.skeleton.group.visible = opts.skeleton !== false;
    const grid = new THREE.GridHelper(extent * 4, 20, 0x556070, 0x39414d);
    grid.position.y = bounds.min.y;
    this.scene.add(grid);

    this.camera = new THREE.PerspectiveCamera(40, 1, extent * 0.01, extent * 100);
    const center = bounds.getCenter(new THREE.Vector3());
    this.camera.position.copy(center).add(new THREE.Vector3(0.9, 0.55, 1.5).multiplyScalar(extent * 0.8));
    this.controls = new OrbitControls(this.camera, this.canvas);
    this.controls.target.copy(center);
    this.controls.enableDamping = true;
    this.controls.update();

    this._buildControls();
    this._resize = () => this.resize();
    window.addEventListener('resize', this._resize);
    this.resize();
    this.seek(0);
    this._loop = this._loop.bind(this);
    this._raf = requestAnimationFrame(this._loop);
  }

  // Bounds of the joints and mesh over the whole clip (sampled), so the camera frames the motion.
  _motionBounds() {
    const box = new THREE.Box3();
    const samples = Math.min(this.numFrames, 24);
    for (let s = 0; s < samples; s++) {
      const f = samples > 1 ? Math.round((s * (this.numFrames - 1)) / (samples - 1)) : 0;
      this.mixer.setTime(f / this.fps);
      this.gltf.scene.updateMatrixWorld(true);
      for (const j of this.joints) box.expandByPoint(j.getWorldPosition(new THREE.Vector3()));
    }
    if (this.hasMesh) box.union(new THREE.Box3().setFromObject(this.gltf.scene));
    if (box.isEmpty()) box.set(new THREE.Vector3(-0.5, 0, -0.5), new THREE.Vector3(0.5, 1, 0.5));
    return box;
  }

  _buildControls() {
    const bar = el('div', { class: 'mj-controls' }, this.container);
    this.playButton = el('button', { type: 'button', class: 'mj-play', title: 'play / pause (space)' }, bar);
    this.playButton.addEventListener('click', () => this.toggle());
    this.slider = el('input', { type: 'range', min: '0', max: String(this.numFrames - 1), step: '1', value: '0',
      class: 'mj-scrub', 'aria-label': 'frame' }, bar);
    this.slider.addEventListener('input', () => { this.pause(); this.seek(Number(this.slider.value)); });
    this.label = el('span', { class: 'mj-frame' }, bar);
    const skl = el('label', { class: 'mj-skeleton' }, bar);
    this.skeletonBox = el('input', { type: 'checkbox' }, skl);
    this.skeletonBox.checked = this.skeleton.group.visible;
    el('span', { text: ' skeleton' }, skl);
    this.skeletonBox.addEventListener('change', () => this.setSkeleton(this.skeletonBox.checked));
    this._syncUi();
  }

  _syncUi() {
    this.playButton.textContent = this.playing ? '❚❚' : '▶';
    this.slider.value = String(this.frame);
    this.label.textContent = `${this.frame + 1} / ${this.numFrames} @ ${this.fps.toFixed(0)} fps`;
    this.canvas.dataset.frame = String(this.frame);
    this.canvas.dataset.playing = this.playing ? '1' : '0';
  }

  resize() {
    const w = Math.max(this.viewport.clientWidth, 1);
    const h = Math.max(this.viewport.clientHeight, 1);
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
  }

  seek(frame) {
    const f = ((Math.round(frame) % this.numFrames) + this.numFrames) % this.numFrames;
    this.frame = f;
    this.elapsed = f / this.fps;
    this.mixer.setTime(f / this.fps);
    this.gltf.scene.updateMatrixWorld(true);
    this.skeleton.update();
    this._syncUi();
    this.listeners.forEach((cb) => cb(f));
  }

  step(delta) { this.pause(); this.seek(this.frame + delta); }
  play() { this.playing = true; this.last = performance.now(); this._syncUi(); }
  pause() { this.playing = false; this._syncUi(); }
  toggle() { if (this.playing) this.pause(); else this.play(); }
  setSkeleton(on) { this.skeleton.group.visible = !!on; this.skeletonBox.checked = !!on; }
  onFrame(cb) { this.listeners.push(cb); }

  _loop() {
    this._raf = requestAnimationFrame(this._loop);
    const now = performance.now();
    const dt = Math.min((now - this.last) / 1000, 0.25);
    this.last = now;
    if (this.playing && this.numFrames > 1) {
      this.elapsed = (this.elapsed + dt) % (this.numFrames / this.fps);
      const f = Math.floor(this.elapsed * this.fps + 1e-6);
      if (f !== this.frame) {
        const keep = this.elapsed;
        this.seek(f);
        this.elapsed = keep;
      }
    }
    this.controls.update();
    this.renderer.render(this.scene, this.camera);
  }

  dispose() {
    cancelAnimationFrame(this._raf);
    window.removeEventListener('resize', this._resize);
    this.controls.dispose();
    this.renderer.dispose();
    this.scene.traverse((o) => {
      if (o.geometry) o.geometry.dispose();
      if (o.material) o.material.dispose();
    });
    this.container.replaceChildren();
    this.container.classList.remove('mj-player');
  }
}

// Load a glTF/GLB from `url` (same origin, credentials included) and start a player in `container`.
export async function create(container, opts) {
  const res = await fetch(opts.url, { credentials: 'same-origin' });
  if (!res.ok) throw new Error(`could not load the clip (${res.status} ${res.statusText})`);
  const data = await res.arrayBuffer();
  const gltf = await new GLTFLoader().parseAsync(data, '');
  return new Player(container, gltf, opts);
}

// The default stylesheet of the controls, for pages that do not bring their own.
export const CSS = `
.mj-player { display: flex; flex-direction: column; background: #20242b; color: #dde3ea; font: 13px sans-serif; }
.mj-viewport { flex: 1; min-height: 200px; position: relative; }
.mj-viewport canvas { width: 100%; height: 100%; display: block; }
.mj-controls { display: flex; gap: 8px; align-items: center; padding: 6px 8px; background: #2b313a; }
.mj-controls .mj-scrub { flex: 1; }
.mj-controls button { min-width: 36px; }
.mj-frame { font-variant-numeric: tabular-nums; min-width: 120px; }
`;
