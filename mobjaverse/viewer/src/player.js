// In-page 3D player of one Mobjaverse clip: three.js, playing the project's own glTF export
// (mobjaverse/writers/gltf.py): the asset's skinned mesh when the export has one, the bones otherwise.
//
//   const player = await MobjaversePlayer.create(container, { url, fps });
//   await player.load(nextUrl, nextFps);      // the next clip, in the same WebGL context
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
  // One renderer, camera and set of controls per container; clips are swapped with load() so that the
  // WebGL context and its compiled shaders are reused from clip to clip.
  constructor(container, opts = {}) {
    this.container = container;
    this.playing = opts.autoplay !== false;
    this.showSkeleton = opts.skeleton !== false;
    this.fps = 30;
    this.frame = 0;
    this.numFrames = 1;
    this.elapsed = 0;
    this.last = performance.now();
    this.listeners = [];
    this.clip = null; // { gltf, mixer, joints, skeleton, grid }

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
    this.camera = new THREE.PerspectiveCamera(40, 1, 0.01, 1000);
    this.controls = new OrbitControls(this.camera, this.canvas);
    this.controls.enableDamping = true;
    this.controls.addEventListener('change', () => { this.dirty = true; });

    this._buildControls();
    this._resize = () => this.resize();
    window.addEventListener('resize', this._resize);
    this.resize();
    this._loop = this._loop.bind(this);
    this._raf = requestAnimationFrame(this._loop);
  }

  // Fetch a glTF/GLB (same origin) and show it in place of the current clip.
  async load(url, fps) {
    const res = await fetch(url, { credentials: 'same-origin' });
    if (!res.ok) throw new Error(`could not load the clip (${res.status} ${res.statusText})`);
    const gltf = await new GLTFLoader().parseAsync(await res.arrayBuffer(), '');
    this._setClip(gltf, fps);
    return this;
  }

  _clearClip() {
    if (!this.clip) return;
    const { gltf, skeleton, grid } = this.clip;
    for (const root of [gltf.scene, skeleton.group, grid]) {
      this.scene.remove(root);
      root.traverse((o) => {
        if (o.geometry) o.geometry.dispose();
        if (o.material) [].concat(o.material).forEach((m) => m.dispose());
      });
    }
    this.clip.mixer.stopAllAction();
    this.clip = null;
  }

  _setClip(gltf, fps) {
    this._clearClip();
    this.fps = fps > 0 ? fps : 30;
    const mixer = new THREE.AnimationMixer(gltf.scene);
    const anim = gltf.animations[0];
    this.duration = anim ? anim.duration : 0;
    this.numFrames = Math.max(1, Math.round(this.duration * this.fps) + 1);
    if (anim) mixer.clipAction(anim).play();
    const joints = jointObjects(gltf);
    let hasMesh = false;
    gltf.scene.traverse((o) => {
      if (o.isMesh) {
        hasMesh = true;
        o.frustumCulled = false; // skinned vertices move far from the rest-pose bounds
        if (o.material) o.material.side = THREE.DoubleSide;
      }
    });
    this.hasMesh = hasMesh;
    this.scene.add(gltf.scene);
    this.clip = { gltf, mixer, joints };
    const bounds = this._motionBounds();
    const size = bounds.getSize(new THREE.Vector3());
    const extent = Math.max(size.x, size.y, size.z, 1e-3);
    const skeleton = new SkeletonOverlay(joints, extent * 0.015);
    skeleton.group.visible = this.showSkeleton;
    this.scene.add(skeleton.group);
    const grid = new THREE.GridHelper(extent * 4, 20, 0x556070, 0x39414d);
    grid.position.y = bounds.min.y;
    this.scene.add(grid);
    Object.assign(this.clip, { skeleton, grid });

    const center = bounds.getCenter(new THREE.Vector3());
    this.camera.near = extent * 0.01;
    this.camera.far = extent * 100;
    this.camera.position.copy(center).add(new THREE.Vector3(0.9, 0.55, 1.5).multiplyScalar(extent * 0.8));
    this.camera.updateProjectionMatrix();
    this.controls.target.copy(center);
    this.controls.update();
    this.slider.max = String(this.numFrames - 1);
    this.seek(0);
  }

  // Bounds of the joints and mesh over the whole clip (sampled), so the camera frames the motion.
  _motionBounds() {
    const { gltf, mixer, joints } = this.clip;
    const box = new THREE.Box3();
    const samples = Math.min(this.numFrames, 24);
    for (let s = 0; s < samples; s++) {
      const f = samples > 1 ? Math.round((s * (this.numFrames - 1)) / (samples - 1)) : 0;
      mixer.setTime(f / this.fps);
      gltf.scene.updateMatrixWorld(true);
      for (const j of joints) box.expandByPoint(j.getWorldPosition(new THREE.Vector3()));
    }
    if (this.hasMesh) box.union(new THREE.Box3().setFromObject(gltf.scene));
    if (box.isEmpty()) box.set(new THREE.Vector3(-0.5, 0, -0.5), new THREE.Vector3(0.5, 1, 0.5));
    return box;
  }

  _buildControls() {
    const bar = el('div', { class: 'mj-controls' }, this.container);
    this.playButton = el('button', { type: 'button', class: 'mj-play', title: 'play / pause (space)' }, bar);
    this.playButton.addEventListener('click', () => this.toggle());
    this.slider = el('input', { type: 'range', min: '0', max: '0', step: '1', value: '0',
      class: 'mj-scrub', 'aria-label': 'frame' }, bar);
    this.slider.addEventListener('input', () => { this.pause(); this.seek(Number(this.slider.value)); });
    this.label = el('span', { class: 'mj-frame' }, bar);
    const skl = el('label', { class: 'mj-skeleton' }, bar);
    this.skeletonBox = el('input', { type: 'checkbox' }, skl);
    this.skeletonBox.checked = this.showSkeleton;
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
    this.dirty = true;
  }

  seek(frame) {
    const f = ((Math.round(frame) % this.numFrames) + this.numFrames) % this.numFrames;
    this.frame = f;
    this.elapsed = f / this.fps;
    if (this.clip) {
      this.clip.mixer.setTime(f / this.fps);
      this.clip.gltf.scene.updateMatrixWorld(true);
      this.clip.skeleton.update();
    }
    this.dirty = true;
    this._syncUi();
    this.listeners.forEach((cb) => cb(f));
  }

  step(delta) { this.pause(); this.seek(this.frame + delta); }
  play() { this.playing = true; this.last = performance.now(); this._syncUi(); }
  pause() { this.playing = false; this._syncUi(); }
  toggle() { if (this.playing) this.pause(); else this.play(); }
  setSkeleton(on) {
    this.showSkeleton = !!on;
    if (this.clip) this.clip.skeleton.group.visible = this.showSkeleton;
    this.skeletonBox.checked = this.showSkeleton;
    this.dirty = true;
  }
  onFrame(cb) { this.listeners.push(cb); }

  // Draws only when something changed: a new frame (at the clip's fps), the camera, the overlay.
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
    if (this.dirty && this.clip) {
      this.dirty = false;
      this.renderer.render(this.scene, this.camera);
    }
  }

  dispose() {
    cancelAnimationFrame(this._raf);
    this._clearClip();
    window.removeEventListener('resize', this._resize);
    this.controls.dispose();
    this.renderer.dispose();
    this.container.replaceChildren();
    this.container.classList.remove('mj-player');
  }
}

// Start a player in `container` and load its first clip: `opts` = { url, fps, autoplay, skeleton }.
export async function create(container, opts) {
  const player = new Player(container, opts);
  try {
    if (opts.url) await player.load(opts.url, opts.fps);
  } catch (e) {
    player.dispose();
    throw e;
  }
  return player;
}

export { Player };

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
