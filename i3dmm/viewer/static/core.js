// The viewer's shared parts: one three.js canvas, the JSON API, meshes, camera framing,
// picking, 3D labels, exports (PNG, PLY) and the keyboard table; the pages import them.
import * as THREE from './vendor/three.module.min.js';
import { OrbitControls } from './vendor/OrbitControls.js';

export { THREE };
export const canvas = document.getElementById('canvas');
export const panel = document.getElementById('panel');
export const side = document.getElementById('side');
export const hint = document.getElementById('hint');
const statusEl = document.getElementById('status');
const captionEl = document.getElementById('caption');
const labelsEl = document.getElementById('labels');

export const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
renderer.setPixelRatio(1);
export const scene = new THREE.Scene();
scene.background = new THREE.Color(0xffffff);
export const camera = new THREE.PerspectiveCamera(30, 1, 0.01, 1e6);
export const controls = new OrbitControls(camera, canvas);
controls.zoomToCursor = true;  // the wheel zooms towards the point under the cursor
export const group = new THREE.Group();
scene.add(group);
for (const name of ['add', 'remove']) {  // every change of the scene asks for a frame
  const f = group[name].bind(group);
  group[name] = (...objs) => { const r = f(...objs); requestRender(); return r; };
}
scene.add(new THREE.AmbientLight(0xffffff, 1.2));
const headLight = new THREE.DirectionalLight(0xffffff, 1.8);
camera.add(headLight);
headLight.position.set(0.3, 0.5, 1);
scene.add(camera);

// state read by the browser tests (window.viewer)
export const viewer = { page: null, ready: false, meshVersion: 0, scan: null, landmarks: null,
  active: 0, lastSeconds: null, loadMs: {}, downloads: [] };
window.viewer = viewer;

export function setStatus(text) { statusEl.textContent = text; }
export function setCaption(text) { captionEl.textContent = text; captionEl.hidden = !text; }
export const esc = (s) => String(s).replace(/[&<>"]/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;' }[c]));
export const hex = (c) => '#' + c.toString(16).padStart(6, '0');

export async function api(path, body, signal) {
  const opts = body === undefined ? { signal } : { signal,
    method: 'POST', headers: { 'Content-Type': 'application/json' }, body: JSON.stringify(body) };
  const res = await fetch('/api/' + path, opts);
  const data = await res.json();
  if (!res.ok) throw new Error(data.error || res.statusText);
  return data;
}

function resize() {
  const w = canvas.clientWidth, h = canvas.clientHeight;
  if (canvas.width !== w || canvas.height !== h) {
    renderer.setSize(w, h, false);
    camera.aspect = w / h;
    camera.updateProjectionMatrix();
  }
}

// Render on demand (a software-rendered page must not spin the CPU while the server works).
let pending = false;
export function requestRender() {
  if (pending) return;
  pending = true;
  requestAnimationFrame(() => {
    pending = false;
    resize();
    renderer.render(scene, camera);
    placeLabels();
    viewer.frames = (viewer.frames || 0) + 1;
  });
}
controls.addEventListener('change', requestRender);
window.addEventListener('resize', requestRender);
new ResizeObserver(requestRender).observe(canvas);

export function clearGroup() {
  for (const c of [...group.children]) {
    group.remove(c);
    c.traverse((o) => { if (o.geometry) o.geometry.dispose(); });
  }
  setLabels([]);
}

export function buildMesh(arrays, texture) {
  const g = new THREE.BufferGeometry();
  g.setAttribute('position', new THREE.Float32BufferAttribute(arrays.positions, 3));
  g.setIndex(arrays.indices);
  const mat = new THREE.MeshLambertMaterial({ side: THREE.DoubleSide, color: 0xbbbbbb });
  if (arrays.uv) g.setAttribute('uv', new THREE.Float32BufferAttribute(arrays.uv, 2));
  if (arrays.colors) g.setAttribute('color', new THREE.Float32BufferAttribute(arrays.colors, 3));
  if (arrays.uv && texture) {
    mat.map = texture;
    mat.color.set(0xffffff);
  } else if (arrays.colors) {
    mat.vertexColors = true;
    mat.color.set(0xffffff);
  }
  g.computeVertexNormals();
  return new THREE.Mesh(g, mat);
}

export function loadTexture(url) {
  return new Promise((resolve) => {
    new THREE.TextureLoader().load(url, (t) => { t.colorSpace = THREE.SRGBColorSpace; t.flipY = true; resolve(t); },
      undefined, () => resolve(null));
  });
}

// Frame the camera on a box, looking along -front with up (both unit THREE.Vector3).
let home = null;
export function frame(box, front, up) {
  home = [box.clone(), front.clone(), up.clone()];
  const centre = box.getCenter(new THREE.Vector3());
  const radius = box.getSize(new THREE.Vector3()).length() / 2;
  const dist = radius / Math.sin(THREE.MathUtils.degToRad(camera.fov / 2)) * 0.95;
  camera.position.copy(centre).addScaledVector(front, dist);
  camera.up.copy(up);
  camera.near = dist / 100; camera.far = dist * 100;
  camera.updateProjectionMatrix();
  controls.target.copy(centre);
  controls.update();
}
export function resetView() { if (home) frame(...home); }
viewer.setView = (position, target, up) => {  // for scripts and tests: look at target
  camera.position.set(...position); camera.up.set(...up);
  controls.target.set(...target); controls.update(); requestRender();
};

// Front and up of a head from its face landmarks (null rows allowed), else +z / +y.
export function faceFrame(lm, box) {
  const v = (r) => new THREE.Vector3(r[0], r[1], r[2]);
  if (lm && lm.slice(0, 8).every((r) => r)) {
    const eyes = v(lm[0]).add(v(lm[1])).add(v(lm[2])).add(v(lm[3])).multiplyScalar(0.25);
    const mouth = v(lm[5]).add(v(lm[6])).multiplyScalar(0.5);
    const up = eyes.clone().sub(mouth).normalize();
    const front = v(lm[4]).sub(box.getCenter(new THREE.Vector3()));
    front.addScaledVector(up, -front.dot(up)).normalize();
    return [front, up];
  }
  return [new THREE.Vector3(0, 0, 1), new THREE.Vector3(0, 1, 0)];
}

export function pixelRay(x, y) {  // client pixel -> world ray (tests compare against the mesh)
  const r = canvas.getBoundingClientRect();
  const ndc = new THREE.Vector2(((x - r.left) / r.width) * 2 - 1, -((y - r.top) / r.height) * 2 + 1);
  const ray = new THREE.Raycaster();
  ray.setFromCamera(ndc, camera);
  return { origin: ray.ray.origin.toArray(), direction: ray.ray.direction.toArray() };
}
viewer.pixelRay = pixelRay;
viewer.project = (p) => {
  const r = canvas.getBoundingClientRect();
  const v = new THREE.Vector3(...p).project(camera);
  return [r.left + (v.x + 1) / 2 * r.width, r.top + (1 - v.y) / 2 * r.height];
};

export function pick(objects, x, y) {  // first surface hit under a client pixel, or null
  const r = pixelRay(x, y);
  const ray = new THREE.Raycaster(new THREE.Vector3(...r.origin), new THREE.Vector3(...r.direction));
  const hits = ray.intersectObjects(objects.filter((o) => o && o.visible), false);
  return hits.length ? hits[0] : null;
}

// Double-click sets the orbit centre to the surface point under the cursor.
canvas.addEventListener('dblclick', (e) => {
  const hit = pick(group.children.filter((o) => o.isMesh), e.clientX, e.clientY);
  if (!hit) return;
  controls.target.copy(hit.point);
  controls.update();
  requestRender();
});

// 3D labels: DOM tags placed at projected points after every frame.
let labels = [];
export function setLabels(list) {  // [{ position: [x, y, z], text, colour, active }]
  labelsEl.innerHTML = '';
  labels = list.map((l) => {
    const el = document.createElement('div');
    el.className = 'label' + (l.active ? ' active' : '');
    el.textContent = l.text;
    el.style.borderLeftColor = hex(l.colour);
    labelsEl.appendChild(el);
    return { ...l, el };
  });
  requestRender();
}
function placeLabels() {
  const r = canvas.getBoundingClientRect();
  for (const l of labels) {
    const v = new THREE.Vector3(...l.position).project(camera);
    const off = v.z > 1 || Math.abs(v.x) > 1 || Math.abs(v.y) > 1;
    l.el.style.display = off ? 'none' : '';
    l.el.style.left = `${(v.x + 1) / 2 * r.width}px`;
    l.el.style.top = `${(1 - v.y) / 2 * r.height}px`;
  }
}

// Exports: a file download the tests can read back (viewer.downloads keeps name and size).
export function download(name, blob) {
  const url = URL.createObjectURL(blob);
  const a = document.createElement('a');
  a.href = url; a.download = name;
  document.body.appendChild(a); a.click(); a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10000);
  viewer.downloads.push({ name, size: blob.size });
}

export function screenshot(name) {
  renderer.render(scene, camera);
  canvas.toBlob((b) => download(name, b), 'image/png');
}

// ASCII PLY of meshes as shown (world coordinates, vertex colours where the mesh has them).
export function meshPLY(meshes) {
  const verts = [], faces = [];
  let base = 0;
  const p = new THREE.Vector3();
  for (const m of meshes) {
    m.updateMatrixWorld();
    const pos = m.geometry.getAttribute('position');
    const col = m.geometry.getAttribute('color');
    for (let i = 0; i < pos.count; i++) {
      p.fromBufferAttribute(pos, i).applyMatrix4(m.matrixWorld);
      const c = col ? [col.getX(i), col.getY(i), col.getZ(i)] : [0.75, 0.75, 0.75];
      verts.push(`${p.x} ${p.y} ${p.z} ${c.map((x) => Math.round(Math.min(1, Math.max(0, x)) * 255)).join(' ')}`);
    }
    const idx = m.geometry.getIndex().array;
    for (let i = 0; i < idx.length; i += 3) faces.push(`3 ${idx[i] + base} ${idx[i + 1] + base} ${idx[i + 2] + base}`);
    base += pos.count;
  }
  const header = ['ply', 'format ascii 1.0', `element vertex ${verts.length}`, 'property float x',
    'property float y', 'property float z', 'property uchar red', 'property uchar green',
    'property uchar blue', `element face ${faces.length}`, 'property list uchar int vertex_indices',
    'end_header'];
  return [...header, ...verts, ...faces].join('\n') + '\n';
}

export const KEYS = [
  ['?', 'this help (Esc closes it)'],
  ['drag / right-drag / wheel', 'rotate / pan / zoom towards the cursor'],
  ['double-click', 'orbit around the surface point under the cursor'],
  ['R', 'reset the view'],
  ['P', 'save the view as PNG'],
  ['Scans: click', 'place the active landmark on the surface (it stays active)'],
  ['Scans: 1-8', 'make a face landmark active (the list picks any of the 16)'],
  ['Scans: [ and ]', 'previous / next landmark'],
  ['Scans: Ctrl+Z, Ctrl+Shift+Z or Ctrl+Y', 'undo / redo a landmark edit'],
  ['Scans: Ctrl+S', 'save the landmarks'],
];
export function toggleHelp(show) {
  const el = document.getElementById('help');
  el.hidden = show === undefined ? !el.hidden : !show;
  el.innerHTML = '<h3>Keyboard and mouse</h3><table>' +
    KEYS.map(([k, v]) => `<tr><td>${esc(k)}</td><td>${esc(v)}</td></tr>`).join('') + '</table>';
}
