// Scans page: the scan table (QA, failures, flags) and the landmark editor: an explicit
// active landmark, undo/redo, live distances to the expected places, covered ears that keep
// their points until saved, and a warning before unsaved edits are dropped.
import { THREE, api, buildMesh, canvas, clearGroup, esc, faceFrame, frame, group, hex, hint,
  loadTexture, panel, pick, requestRender, setCaption, setLabels, setStatus, side, viewer } from './core.js';

// 16 distinct colours: 8 face landmarks, left ear (4), right ear (4).
export const COLOURS = [0xe6194b, 0x3cb44b, 0xffe119, 0x4363d8, 0xf58231, 0x911eb4, 0x42d4f4, 0xf032e6,
  0xbfef45, 0x469990, 0x9a6324, 0x800000, 0x808000, 0x000075, 0xdcbeff, 0xaaffc3];
const RIM_MM = 5;  // flag clicks this far behind the surface beside them
const UPDATE = '.venv/bin/python -m snakemake --cores all';
const st = { data: null, mesh: null, markers: null, covered: { left: false, right: false },
  undo: [], redo: [], saved: null, list: [], onlyFlagged: false, lmFlagged: false, msg: null };
const sideOf = (k) => (k < 8 ? null : (k < 12 ? 'left' : 'right'));
const snapshot = () => JSON.stringify({ lm: viewer.landmarks, covered: st.covered });

export function dirty() { return st.data !== null && st.saved !== null && snapshot() !== st.saved; }
viewer.dirty = dirty;

function distances() {  // mm from each landmark to its expected place (null: unknown)
  const d = st.data;
  return viewer.landmarks.map((p, k) => {
    const e = d.expected && d.expected[k];
    if (!p || !e) return null;
    return Math.hypot(p[0] - e[0], p[1] - e[1], p[2] - e[2]) * d.mm_per_unit;
  });
}
viewer.distances = distances;

function drawMarkers() {
  if (st.markers) group.remove(st.markers);
  const m = new THREE.Group();
  const d = st.data;
  const box = new THREE.Box3().setFromObject(st.mesh);
  const r = box.getSize(new THREE.Vector3()).length() * 0.007;
  const dist = distances();
  const labels = [];
  viewer.landmarks.forEach((p, k) => {
    const e = d.expected && d.expected[k];
    const show = k === viewer.active || (dist[k] !== null && dist[k] > d.flag_mm);
    if (e && show) {
      const w = new THREE.Mesh(new THREE.SphereGeometry(r * 1.1, 10, 8),
        new THREE.MeshBasicMaterial({ color: COLOURS[k], wireframe: true }));
      w.position.set(...e);
      m.add(w);
      if (p) m.add(new THREE.Line(new THREE.BufferGeometry().setFromPoints([new THREE.Vector3(...p), new THREE.Vector3(...e)]),
        new THREE.LineBasicMaterial({ color: COLOURS[k] })));
    }
    if (!p) return;
    const covered = sideOf(k) && st.covered[sideOf(k)];
    const s = new THREE.Mesh(new THREE.SphereGeometry(k === viewer.active ? r * 1.6 : r, 14, 10),
      new THREE.MeshBasicMaterial({ color: COLOURS[k], transparent: covered, opacity: covered ? 0.35 : 1 }));
    s.position.set(...p);
    m.add(s);
    const dd = dist[k] === null ? '' : ` ${dist[k].toFixed(1)} mm`;
    const flag = dist[k] !== null && dist[k] > d.flag_mm;
    const text = k === viewer.active ? `${k + 1} ${d.names[k].replace(/_/g, ' ')}${dd}` : `${k + 1}${flag ? ' ⚑' + dd : ''}`;
    labels.push({ position: p, text, colour: COLOURS[k], active: k === viewer.active });
  });
  st.markers = m;
  group.add(m);
  setLabels(labels);
}

function landmarkList() {
  const d = st.data;
  const dist = distances();
  let html = `<h3>${esc(d.scan)}: landmarks</h3><div>Pick the active landmark, then click the surface. Units: ${esc(d.units)}; distance to the expected place in mm (flag above ${d.flag_mm} mm).</div>`;
  html += `<label><input type="checkbox" id="lm-flagged" ${st.lmFlagged ? 'checked' : ''}> flagged only</label>`;
  d.names.forEach((n, k) => {
    const flagged = dist[k] !== null && dist[k] > d.flag_mm;
    if (st.lmFlagged && !flagged) return;
    const covered = sideOf(k) && st.covered[sideOf(k)];
    const txt = viewer.landmarks[k] ? (dist[k] === null ? '–' : `${dist[k].toFixed(1)} mm`) : 'none';
    const cls = `lm${k === viewer.active ? ' active' : ''}${flagged ? ' flagged' : ''}${covered ? ' covered' : ''}`;
    html += `<div class="${cls}" data-k="${k}" title="${flagged ? 'further than ' + d.flag_mm + ' mm from where the alignment puts the mean face' : ''}"><span class="swatch" style="background:${hex(COLOURS[k])}"></span><span>${k + 1} ${esc(n.replace(/_/g, ' '))}</span><span class="d">${txt}${flagged ? ' ⚑' : ''}</span></div>`;
  });
  for (const s of ['left', 'right']) {
    html += `<label><input type="checkbox" id="cover-${s}" ${st.covered[s] ? 'checked' : ''}> ${s} ear covered (its points are kept until you save)</label><br>`;
  }
  html += `<button id="undo" ${st.undo.length ? '' : 'disabled'} title="Ctrl+Z">undo</button><button id="redo" ${st.redo.length ? '' : 'disabled'} title="Ctrl+Shift+Z">redo</button>`;
  html += `<br><button id="save" title="Ctrl+S">Save landmarks</button> <button id="revert">Revert</button>${dirty() ? ' <span class="flag">unsaved edits</span>' : ''}`;
  if (st.msg) html += `<div id="save-msg" class="msg${st.msg.bad ? ' bad' : ''}">${st.msg.html}</div>`;
  return html;
}

function refresh() {
  drawMarkers();
  side.innerHTML = landmarkList();
  side.querySelectorAll('.lm').forEach((div) => div.addEventListener('click', () => setActive(Number(div.dataset.k))));
  for (const s of ['left', 'right']) {
    document.getElementById('cover-' + s).addEventListener('change', (e) => edit(() => { st.covered[s] = e.target.checked; }));
  }
  document.getElementById('lm-flagged').addEventListener('change', (e) => { st.lmFlagged = e.target.checked; refresh(); });
  document.getElementById('undo').addEventListener('click', undo);
  document.getElementById('redo').addEventListener('click', redo);
  document.getElementById('save').addEventListener('click', saveLandmarks);
  document.getElementById('revert').addEventListener('click', () => { if (st.data) showScan(st.data, st.texture); });
}

export function setActive(k) { viewer.active = Math.max(0, Math.min(15, k)); refresh(); }

function edit(change) {  // every edit is one undo step
  const before = snapshot();
  change();
  if (snapshot() === before) { refresh(); return; }
  st.undo.push(before);
  st.redo = [];
  st.msg = null;
  refresh();
}
function restore(s) { const o = JSON.parse(s); viewer.landmarks = o.lm; st.covered = o.covered; }
export function undo() { if (!st.undo.length) return; st.redo.push(snapshot()); restore(st.undo.pop()); refresh(); }
export function redo() { if (!st.redo.length) return; st.undo.push(snapshot()); restore(st.redo.pop()); refresh(); }

// How far (mm) the click lies behind the surface a few pixels beside it: a click just off an
// ear's rim lands on the skull behind it and looks right on screen.
function behindRim(x, y, hit) {
  const cam = hit.point.distanceTo(pickRay(x, y));
  let worst = 0;
  for (const [dx, dy] of [[4, 0], [-4, 0], [0, 4], [0, -4]]) {
    const h = pick([st.mesh], x + dx, y + dy);
    if (h) worst = Math.max(worst, cam - h.point.distanceTo(pickRay(x + dx, y + dy)));
  }
  return worst * st.data.mm_per_unit;
}
function pickRay(x, y) { return new THREE.Vector3(...viewer.pixelRay(x, y).origin); }

function placeAt(point, rimMm) {
  const k = viewer.active;  // stays active: a second click refines the same landmark
  edit(() => {
    viewer.landmarks[k] = point;
    if (sideOf(k)) st.covered[sideOf(k)] = false;
  });
  viewer.rimMm = rimMm;
  if (rimMm > RIM_MM) {
    st.msg = { bad: true, html: esc(`${st.data.names[k].replace(/_/g, ' ')} landed ${rimMm.toFixed(1)} mm behind the surface next to it (an edge, e.g. the ear's rim): check it from another side, or undo (Ctrl+Z)`) };
    refresh();
  }
}

function renderTable() {
  let html = `<label><input type="checkbox" id="only-flagged" ${st.onlyFlagged ? 'checked' : ''}> flagged or failed only</label>`;
  html += '<table><tr><th>scan</th><th>split</th><th>watertight</th><th>landmark resid. (mm)</th><th>status</th></tr>';
  for (const s of st.list) {
    if (st.onlyFlagged && !s.flagged.length && !s.failure) continue;
    const wt = s.watertight === null ? '–' : (s.watertight ? '<span class="ok">yes</span>' : '<span class="bad">no</span>');
    const res = s.residual_mm === null ? '–' : s.residual_mm.toFixed(2);
    let status = s.failure ? `<span class="bad" title="${esc(s.failure)}">failed</span>` : 'ok';
    if (s.flagged.length) status += ` <span class="flag" title="${esc(s.flagged.join(', '))}">${s.flagged.length} flag${s.flagged.length > 1 ? 's' : ''}</span>`;
    html += `<tr class="scan${s.scan === viewer.scan ? ' selected' : ''}" data-scan="${esc(s.scan)}"><td>${esc(s.scan)}</td><td>${esc(s.split)}</td><td>${wt}</td><td>${res}</td><td>${status}</td></tr>`;
  }
  panel.innerHTML = html + '</table>';
  panel.querySelectorAll('tr.scan').forEach((tr) => tr.addEventListener('click', () => openScan(tr.dataset.scan)));
  document.getElementById('only-flagged').addEventListener('change', (e) => { st.onlyFlagged = e.target.checked; renderTable(); });
}

function showScan(d, texture) {
  clearGroup();
  st.data = d; st.texture = texture;
  viewer.landmarks = d.landmarks.map((p) => (p ? [...p] : null));
  st.covered = { left: !d.landmarks[8], right: !d.landmarks[12] };
  st.undo = []; st.redo = [];
  st.saved = snapshot();
  st.mesh = buildMesh(d.mesh, texture);
  group.add(st.mesh);
  const box = new THREE.Box3().setFromObject(st.mesh);
  const [front, up] = faceFrame(d.landmarks, box);
  frame(box, front, up);
  refresh();
  viewer.meshVersion += 1;
}

// Ask before unsaved edits are dropped; true when it is fine to go on.
export function confirmDrop() {
  if (!dirty()) return true;
  return window.confirm(`The landmarks of ${st.data.scan} have unsaved edits. Drop them?`);
}

export async function openScan(scan) {
  if (st.data && scan !== st.data.scan && !confirmDrop()) return false;
  const t0 = performance.now();
  setStatus('loading ' + scan + ' ...');
  viewer.ready = false;
  const d = await api('scans/' + encodeURIComponent(scan));
  const texture = d.mesh.uv ? await loadTexture('/api/scans/' + encodeURIComponent(scan) + '/texture.png') : null;
  viewer.scan = scan;
  viewer.active = 0;
  st.msg = null;
  showScan(d, texture);
  panel.querySelectorAll('tr.scan').forEach((tr) => tr.classList.toggle('selected', tr.dataset.scan === scan));
  viewer.loadMs.scan = performance.now() - t0;
  setStatus(`${scan}: ${d.mesh.indices.length / 3} triangles`);
  setCaption(`scan ${scan} (${d.mesh.uv ? 'textured' : 'untextured'}) with its 16 landmarks`);
  hint.textContent = 'click: place the active landmark · double-click: orbit centre · ? help';
  viewer.ready = true;
  return true;
}

export async function saveLandmarks() {
  const lm = viewer.landmarks;
  const fail = (text) => { st.msg = { bad: true, html: esc(text) }; refresh(); };
  if (!lm.slice(0, 8).every((p) => p)) { fail('all 8 face landmarks are needed'); return; }
  const ears = {};
  for (const [s, off] of [['left', 8], ['right', 12]]) {
    const pts = lm.slice(off, off + 4);
    if (st.covered[s]) { ears[s] = null; continue; }
    if (!pts.every((p) => p)) { fail(`place all 4 ${s} ear points or tick "${s} ear covered"`); return; }
    ears[s] = pts;
  }
  try {
    const out = await api(`scans/${encodeURIComponent(viewer.scan)}/landmarks`, { face_3d: lm.slice(0, 8), ears_3d: ears });
    const active = viewer.active;
    showScan(out.view, st.texture);
    viewer.active = active;
    st.msg = { bad: false, html: `saved ${esc(out.file)} (the previous file is kept as a .bak backup).\nTo update the results, run in the project folder:\n<code>${UPDATE}</code>\n(only this scan's jobs and what depends on them run again)` };
    refresh();
    viewer.saved = out.saved;
    viewer.saves = (viewer.saves || 0) + 1;
    const row = st.list.find((s) => s.scan === out.saved);
    if (row) { row.flagged = out.view.flagged.map((k) => out.view.names[k]); renderTable(); }
  } catch (e) { fail('refused: ' + e.message); }
}

let down = null;
canvas.addEventListener('pointerdown', (e) => { down = [e.clientX, e.clientY]; });
canvas.addEventListener('pointerup', (e) => {
  if (viewer.page !== 'scans' || !down || !st.mesh || e.button !== 0) return;
  const moved = Math.hypot(e.clientX - down[0], e.clientY - down[1]);
  down = null;
  if (moved > 3 || e.detail > 1) return;  // a drag rotates the view; a double-click re-centres
  const hit = pick([st.mesh], e.clientX, e.clientY);
  if (hit) placeAt(hit.point.toArray(), behindRim(e.clientX, e.clientY, hit));
});

export function scanKey(e) {  // keyboard of the Scans page; true when handled
  const ctrl = e.ctrlKey || e.metaKey;
  const key = e.key.toLowerCase();
  if (ctrl && key === 'z' && !e.shiftKey) { undo(); return true; }
  if (ctrl && ((key === 'z' && e.shiftKey) || key === 'y')) { redo(); return true; }
  if (ctrl && key === 's') { saveLandmarks(); return true; }
  if (ctrl || e.altKey) return false;
  if (/^[1-8]$/.test(e.key)) { setActive(Number(e.key) - 1); return true; }
  if (e.key === '[') { setActive(viewer.active - 1); return true; }
  if (e.key === ']') { setActive(viewer.active + 1); return true; }
  return false;
}

export function shownMeshes() { return st.mesh ? [st.mesh] : []; }

export async function scansPage() {
  const t0 = performance.now();
  side.hidden = false;
  st.list = await api('scans');
  renderTable();
  const keep = viewer.scan && st.list.some((s) => s.scan === viewer.scan) ? viewer.scan : null;
  st.data = null;
  if (st.list.length) await openScan(keep || st.list[0].scan);
  else { side.innerHTML = ''; viewer.ready = true; }
  viewer.loadMs.page = performance.now() - t0;
}
export function leaveScans() { st.mesh = null; side.hidden = true; requestRender(); }
