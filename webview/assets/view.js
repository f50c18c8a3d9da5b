// The view page: every head of /scene.json drawn with three.js, moved by live frames from the
// WebSocket /ws or by a take from /take.bin, and the plotted head's busiest channels as curves.
// `window.faceView` exposes what the page shows, for tests and for the console.
import * as THREE from 'three';

const BACKGROUND = 0x20242a;
const HISTORY = 300; // frames of curves shown live
const CURVES = 8; // channels plotted
const COLORS = ['#ff7043', '#42a5f5', '#66bb6a', '#ffca28', '#ab47bc', '#26c6da', '#ec407a', '#d4e157'];

const view = { heads: [], frame: -1, time: 0, rendered: 0, errors: [], ready: false, seek: null };
window.faceView = view;

function fail(message) {
  view.errors.push(String(message));
  document.getElementById('error').textContent = String(message);
}
window.addEventListener('error', (e) => fail(e.message));
window.addEventListener('unhandledrejection', (e) => fail(e.reason));

// A head's blob (webview::Head::encode): magic, counts, positions, triangles, sparse shapes.
function parseHead(buffer) {
  const magic = new TextDecoder().decode(new Uint8Array(buffer, 0, 4));
  if (magic !== 'FRH1') throw new Error(`not a head blob (${magic})`);
  const header = new DataView(buffer);
  const vertices = header.getUint32(4, true);
  const triangles = header.getUint32(8, true);
  const shapes = header.getUint32(12, true);
  let at = 16;
  const positions = new Float32Array(buffer, at, 3 * vertices);
  at += 12 * vertices;
  const index = new Uint32Array(buffer, at, 3 * triangles);
  at += 12 * triangles;
  const morphs = [];
  for (let s = 0; s < shapes; s++) {
    const count = header.getUint32(at, true);
    at += 4;
    const moved = new Uint32Array(buffer, at, count);
    at += 4 * count;
    const offsets = new Float32Array(buffer, at, 3 * count);
    at += 12 * count;
    const dense = new Float32Array(3 * vertices);
    for (let i = 0; i < count; i++) {
      dense.set(offsets.subarray(3 * i, 3 * i + 3), 3 * moved[i]);
    }
    morphs.push(new THREE.Float32BufferAttribute(dense, 3));
  }
  if (at !== buffer.byteLength) throw new Error('head blob has trailing bytes');
  return { positions, index, morphs };
}

function makeHead(row, info, buffer, side) {
  const { positions, index, morphs } = parseHead(buffer);
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute('position', new THREE.Float32BufferAttribute(positions, 3));
  geometry.setIndex(new THREE.BufferAttribute(index, 1));
  geometry.morphAttributes.position = morphs;
  geometry.morphTargetsRelative = true;
  geometry.computeVertexNormals();
  const material = new THREE.MeshStandardMaterial({ color: 0xd9b39b, roughness: 0.6, metalness: 0.0, side: THREE.DoubleSide });
  const mesh = new THREE.Mesh(geometry, material);
  mesh.updateMorphTargets();

  // Framed on the drawn surface: rigs may carry vertices no triangle uses.
  const box = new THREE.Box3();
  const corner = new THREE.Vector3();
  for (const i of index) box.expandByPoint(corner.fromArray(positions, 3 * i));
  const center = box.getCenter(new THREE.Vector3());
  const size = box.getSize(new THREE.Vector3());
  const pivot = new THREE.Group();
  pivot.add(mesh);
  mesh.position.copy(center).negate();
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(BACKGROUND);
  scene.add(pivot);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x404050, 1.2));
  const extent = Math.max(size.x, size.y, 1e-6);
  const fov = 30;
  const distance = (0.62 * extent) / Math.tan((fov / 2) * Math.PI / 180) + size.z / 2;
  const camera = new THREE.PerspectiveCamera(fov, 1, distance / 100, distance * 10);
  camera.position.set(0, 0, distance);
  const light = new THREE.DirectionalLight(0xffffff, 2.0);
  light.position.set(0.4 * distance, 0.6 * distance, distance);
  scene.add(light);

  const element = document.createElement('div');
  element.className = 'head';
  const label = document.createElement('div');
  label.className = 'label';
  label.textContent = info.label;
  const rig = document.createElement('div');
  rig.className = 'rig';
  rig.textContent = `${info.rig} · ${info.shapes.length} shapes`;
  const canvas = document.createElement('canvas');
  canvas.style.width = canvas.style.height = `${side}px`;
  element.append(label, canvas, rig);
  row.append(element);
  const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(devicePixelRatio);
  renderer.setSize(side, side, false);
  return { label: info.label, shapes: info.shapes, mesh, pivot, scene, camera, renderer, canvas };
}

// Sets every head's weights and the head's rotation; `weights[h]` has one entry per shape.
function apply(weights, angles) {
  view.heads.forEach((head, h) => {
    const influences = head.mesh.morphTargetInfluences;
    const w = weights[h];
    for (let k = 0; k < influences.length; k++) influences[k] = w[k];
    if (angles) head.pivot.rotation.set(angles[1], angles[0], angles[2], 'YXZ');
  });
}

function render() {
  for (const head of view.heads) head.renderer.render(head.scene, head.camera);
  view.rendered += 1;
}

// The curves of the plotted head's `CURVES` busiest channels over `series` (frames × shapes),
// with a marker at `marker` (an index into `series`).
function drawCurves(names, series, marker) {
  const canvas = document.getElementById('curves');
  const width = canvas.clientWidth, height = canvas.clientHeight;
  canvas.width = width * devicePixelRatio;
  canvas.height = height * devicePixelRatio;
  const g = canvas.getContext('2d');
  g.scale(devicePixelRatio, devicePixelRatio);
  g.clearRect(0, 0, width, height);
  if (series.length === 0) return;
  const peak = names.map((_, k) => series.reduce((m, f) => Math.max(m, Math.abs(f[k])), 0));
  const shown = names.map((_, k) => k).sort((a, b) => peak[b] - peak[a]).slice(0, CURVES).filter((k) => peak[k] > 0);
  const left = 8, right = 170, top = 10, bottom = 22;
  const x = (i) => left + ((width - left - right) * i) / Math.max(series.length - 1, 1);
  const y = (v) => top + (height - top - bottom) * (1 - Math.min(Math.max(v, 0), 1));
  g.strokeStyle = '#3a3f47';
  g.lineWidth = 1;
  for (const v of [0, 0.5, 1]) {
    g.beginPath();
    g.moveTo(left, y(v));
    g.lineTo(width - right, y(v));
    g.stroke();
  }
  shown.forEach((k, c) => {
    g.strokeStyle = COLORS[c];
    g.lineWidth = 1.5;
    g.beginPath();
    series.forEach((f, i) => (i === 0 ? g.moveTo(x(i), y(f[k])) : g.lineTo(x(i), y(f[k]))));
    g.stroke();
    g.fillStyle = COLORS[c];
    g.font = '12px system-ui, sans-serif';
    g.fillText(`${names[k]} ${series[marker][k].toFixed(2)}`, width - right + 10, top + 14 + 16 * c);
  });
  g.strokeStyle = '#d8dce2';
  g.beginPath();
  g.moveTo(x(marker), top);
  g.lineTo(x(marker), height - bottom);
  g.stroke();
  g.fillStyle = '#9aa3ad';
  g.fillText('weight 0–1', left, height - 6);
}

function live(scene) {
  const status = document.getElementById('status');
  const history = [];
  let latest = null;
  const connect = () => {
    const ws = new WebSocket(`ws://${location.host}/ws`);
    ws.onmessage = (event) => {
      const frame = JSON.parse(event.data);
      apply(frame.weights, frame.angles);
      view.frame = frame.index;
      view.time = frame.time_s;
      history.push(frame.weights[scene.plotted]);
      if (history.length > HISTORY) history.shift();
      latest = frame;
    };
    ws.onclose = () => {
      status.textContent = 'stream closed; reconnecting…';
      setTimeout(connect, 1000);
    };
  };
  connect();
  const names = scene.heads[scene.plotted].shapes;
  const tick = () => {
    if (latest) {
      status.textContent = `frame ${latest.index} · ${latest.time_s.toFixed(2)} s · ${latest.status}`;
      drawCurves(names, history, history.length - 1);
      latest = null;
    }
    render();
    requestAnimationFrame(tick);
  };
  status.textContent = 'waiting for frames…';
  requestAnimationFrame(tick);
}

async function play(scene) {
  const take = scene.take;
  const data = new Float32Array(await (await fetch(take.url)).arrayBuffer());
  const sizes = scene.heads.map((h) => h.shapes.length);
  const stride = sizes.reduce((a, b) => a + b, 0) + (take.angles ? 9 : 0);
  if (data.length !== stride * take.frames) throw new Error(`take.bin holds ${data.length} values, expected ${stride * take.frames}`);
  const frameAt = (f) => {
    const weights = [];
    let at = f * stride;
    for (const n of sizes) {
      weights.push(data.subarray(at, at + n));
      at += n;
    }
    return { weights, angles: take.angles ? data.subarray(at, at + 9) : null };
  };
  const plotted = [];
  for (let f = 0; f < take.frames; f++) plotted.push(frameAt(f).weights[scene.plotted]);
  const names = scene.heads[scene.plotted].shapes;
  const controls = document.getElementById('controls');
  const seek = document.getElementById('seek');
  const button = document.getElementById('play');
  const counter = document.getElementById('counter');
  controls.style.display = 'flex';
  seek.max = String(take.frames - 1);
  document.getElementById('status').textContent = `${take.frames} frames at ${+take.fps.toFixed(2)} fps`;
  let playing = true, start = performance.now(), from = 0;
  const show = (f) => {
    const { weights, angles } = frameAt(f);
    apply(weights, angles);
    view.frame = f;
    view.time = f / take.fps;
    seek.value = String(f);
    counter.textContent = `frame ${f + 1} / ${take.frames} · ${(f / take.fps).toFixed(2)} s`;
    drawCurves(names, plotted, f);
  };
  view.seek = (f) => {
    playing = false;
    button.textContent = 'play';
    show(Math.min(Math.max(Math.round(f), 0), take.frames - 1));
    render();
  };
  seek.addEventListener('input', () => view.seek(Number(seek.value)));
  button.addEventListener('click', () => {
    playing = !playing;
    button.textContent = playing ? 'pause' : 'play';
    from = view.frame;
    start = performance.now();
  });
  const tick = (now) => {
    // A frame's timestamp may precede the `performance.now()` taken when playback started.
    const elapsed = Math.max(now - start, 0) / 1000;
    if (playing) show((from + Math.floor(elapsed * take.fps)) % take.frames);
    render();
    requestAnimationFrame(tick);
  };
  show(0);
  requestAnimationFrame(tick);
}

async function main() {
  const scene = await (await fetch('/scene.json')).json();
  document.title = scene.title;
  document.getElementById('title').textContent = scene.title;
  const row = document.getElementById('heads');
  // A report's many heads get smaller canvases, so the curves stay in sight.
  const side = scene.heads.length <= 3 ? 320 : 240;
  for (const info of scene.heads) {
    const buffer = await (await fetch(info.mesh)).arrayBuffer();
    view.heads.push(makeHead(row, info, buffer, side));
  }
  view.ready = true;
  if (scene.live) live(scene);
  else await play(scene);
}

main().catch(fail);
