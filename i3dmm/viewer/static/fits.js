// Fits page: a test scan (textured) and one method's prediction, coloured by its distance
// to the scan on one fixed mm scale shared by every fit (or by its own colours), the part
// beyond the scan's extent (neck cut) in grey, side by side or overlaid with an opacity.
import { THREE, api, buildMesh, clearGroup, esc, faceFrame, frame, group, hint, loadTexture,
  panel, requestRender, setCaption, setLabels, setStatus, viewer } from './core.js';

const GREY = [0.62, 0.62, 0.62];
const fs = { list: [], scan: null, method: 'i3dmm', data: null, texture: null, raw: null, fit: null, views: [],
  scaleMm: 10, layout: 'side', opacity: 0.6, colour: 'distance', markBeyond: true, showScan: true, showFit: true };
viewer.fits = fs;

function rampColour(stops, t) {
  t = Math.min(1, Math.max(0, t));
  for (let i = 1; i < stops.length; i++) {
    const [p0, c0] = stops[i - 1], [p1, c1] = stops[i];
    if (t <= p1) { const u = (t - p0) / (p1 - p0 || 1); return c0.map((c, k) => c + u * (c1[k] - c)); }
  }
  return stops[stops.length - 1][1];
}

function fitColours(d) {  // per-vertex RGB of the prediction for the chosen colouring
  if (fs.colour === 'own' && d.fit.colors) return d.fit.colors;
  const out = new Float32Array(d.distance_mm.length * 3);
  d.distance_mm.forEach((v, i) => {
    const c = fs.markBeyond && d.outside[i] ? GREY : rampColour(d.stops, v / fs.scaleMm);
    out.set(c, 3 * i);
  });
  return out;
}
viewer.fitColour = (mm) => rampColour(fs.data.stops, mm / fs.scaleMm);

function ticks(max) {  // 4-6 round ticks from 0 to max
  const step = [0.5, 1, 2, 2.5, 5, 10, 20, 50].find((s) => max / s <= 6) || max / 5;
  const out = [];
  for (let v = 0; v <= max + 1e-9; v += step) out.push(v);
  if (out[out.length - 1] < max - 1e-9) out.push(max);
  return out;
}

function colourBar(d) {
  const el = document.getElementById('colorbar');
  el.hidden = fs.colour !== 'distance';
  const ramp = d.stops.map(([p, c]) => `rgb(${c.map((x) => Math.round(x * 255)).join(',')}) ${(p * 100).toFixed(0)}%`);
  let html = `<div class="title">distance to the scan (mm), the same scale for every fit</div><div class="ramp" style="background: linear-gradient(to right, ${ramp.join(', ')})"></div>`;
  for (const v of ticks(fs.scaleMm)) {
    html += `<div class="tick" style="left:${(v / fs.scaleMm) * 320}px"><span>${v}${v >= fs.scaleMm ? '+' : ''}</span></div>`;
  }
  if (fs.markBeyond) html += `<div class="beyond" style="left:0; top:34px"><i></i>beyond the scan's extent (neck cut, holes): ${(100 * d.outside_share).toFixed(0)}% of the prediction</div>`;
  el.innerHTML = html;
  viewer.colourBar = { max: fs.scaleMm, ticks: ticks(fs.scaleMm) };
}

function layout(reframe) {
  const d = fs.data;
  if (!d) return;
  const raw = fs.raw;
  const box = new THREE.Box3().setFromObject(raw);
  const [front, up] = faceFrame(d.landmarks, box);
  const right = new THREE.Vector3().crossVectors(up, front).normalize();
  const overlay = fs.layout === 'overlay';
  const width = box.getSize(new THREE.Vector3()).length() * 0.6;
  const labels = [];
  fs.views.forEach((v, i) => {
    const fit = v.mesh;
    fit.geometry.setAttribute('color', new THREE.Float32BufferAttribute(fitColours(v.data), 3));
    fit.material.vertexColors = true; fit.material.color.set(0xffffff); fit.material.needsUpdate = true;
    fit.position.set(0, 0, 0);
    if (!overlay) fit.position.addScaledVector(right, width * (i + 1));
    fit.material.transparent = overlay && fs.opacity < 1;
    fit.material.opacity = overlay ? fs.opacity : 1;
    fit.material.depthWrite = !fit.material.transparent;
    fit.material.polygonOffset = overlay; fit.material.polygonOffsetFactor = -1; fit.material.polygonOffsetUnits = -4;
    fit.visible = fs.showFit;
    if (!overlay) {
      const top = box.getCenter(new THREE.Vector3()).addScaledVector(up, box.getSize(new THREE.Vector3()).length() * 0.42).addScaledVector(right, width * (i + 1));
      labels.push({ position: top.toArray(), text: `${v.data.method} · median ${v.data.median_mm.toFixed(2)} mm`, colour: 0x263238 });
    }
  });
  raw.visible = fs.showScan;
  if (!overlay) labels.push({ position: box.getCenter(new THREE.Vector3()).addScaledVector(up, box.getSize(new THREE.Vector3()).length() * 0.42).toArray(), text: `scan ${d.scan}`, colour: 0x263238 });
  setLabels(labels);
  if (reframe) frame(new THREE.Box3().setFromObject(group), front, up);
  colourBar(d);
  const what = fs.colour === 'distance' ? `coloured by distance to the scan, 0-${fs.scaleMm} mm` : 'with their own colours';
  const names = fs.views.map((v) => v.data.method).join(', ');
  setCaption(overlay ? `${names} prediction over scan ${d.scan}, ${what}` : `left: scan ${d.scan} · right: ${names} prediction${fs.views.length > 1 ? 's' : ''}, ${what}`);
  requestRender();
}

function table(d) {
  const rows = d.table;
  let html = `<h3>${esc(d.scan)} · ${esc(d.method)}: median distance ${d.median_mm.toFixed(2)} mm, 95th percentile ${d.p95_mm.toFixed(2)} mm (inside the scan's extent)</h3>`;
  if (!rows.length) return html + '<div>no reconstruction table yet</div>';
  const metric = Object.keys(d.columns).filter((c) => c in rows[0]);
  const keys = Object.keys(rows[0]).filter((c) => !metric.includes(c) && c !== 'scan');
  html += '<table><tr>' + [...keys, ...metric].map((c) => `<th>${esc(d.columns[c] || c)}</th>`).join('') + '</tr>';
  for (const r of rows) {
    const shown = r.method === d.method || (d.method === 'i3dmm' && r.method === 'fit');
    html += `<tr${shown ? ' class="selected"' : ''}>` + [...keys, ...metric].map((c) => `<td>${typeof r[c] === 'number' ? r[c].toFixed(c === 'colour' ? 3 : 2) : esc(r[c] ?? '–')}</td>`).join('') + '</tr>';
  }
  return html + '</table><div>Chamfer: mean of both directions; F-score: share of points within the threshold in both directions; colour: mean RGB distance (colours in [0, 1]).</div>';
}

async function openFit(scan, method) {
  setStatus(`loading ${method} of ${scan} ...`);
  viewer.ready = false;
  const f = fs.list.find((x) => x.scan === scan);
  const methods = fs.layout === 'all' ? f.methods : [method];
  const views = [];
  for (const m of methods) views.push(await api(`fits/${encodeURIComponent(scan)}/${encodeURIComponent(m)}`));
  const d = views[methods.indexOf(method)] || views[0];
  if (scan !== fs.scan || !fs.texture) fs.texture = d.raw.uv ? await loadTexture(`/api/scans/${encodeURIComponent(scan)}/texture.png`) : null;
  fs.scan = scan; fs.method = d.method; fs.data = d;
  clearGroup();
  fs.raw = buildMesh(d.raw, fs.texture);
  fs.views = views.map((v) => ({ data: v, mesh: buildMesh(v.fit, null) }));
  fs.fit = fs.views.find((v) => v.data.method === d.method).mesh;
  group.add(fs.raw, ...fs.views.map((v) => v.mesh));
  layout(true);
  const sel = document.getElementById('method');
  sel.innerHTML = d.methods.map((m) => `<option${m === d.method ? ' selected' : ''}>${esc(m)}</option>`).join('');
  document.getElementById('fit-table').innerHTML = table(d);
  panel.querySelectorAll('tr.scan').forEach((tr) => tr.classList.toggle('selected', tr.dataset.scan === scan));
  hint.textContent = 'grey: beyond the scan\'s extent (not a fit error) · double-click: orbit centre · ? help';
  setStatus(`${scan} · ${methods.join(', ')}`);
  viewer.meshVersion += 1;
  viewer.ready = true;
}

function controlsHtml() {
  return `<h3>Test scans</h3><table>${fs.list.map((f) => `<tr class="scan" data-scan="${esc(f.scan)}"><td>${esc(f.scan)}</td><td>${f.methods.length ? esc(f.methods.join(', ')) : 'no prediction yet'}</td></tr>`).join('')}</table>
  <div>method <select id="method"></select></div>
  <div>colour <select id="colour"><option value="distance">distance to the scan</option><option value="own">the prediction's own colours</option></select></div>
  <div>scale 0 – <input id="scale" type="number" min="0.5" step="0.5" value="${fs.scaleMm}" style="width:5em"> mm (the same for every fit)</div>
  <div><label><input type="checkbox" id="beyond" ${fs.markBeyond ? 'checked' : ''}> grey beyond the scan's extent</label></div>
  <div>layout <select id="layout"><option value="side">side by side</option><option value="overlay">overlay</option><option value="all">every method side by side</option></select>
  opacity <input id="opacity" type="range" min="0" max="1" step="0.05" value="${fs.opacity}"></div>
  <div><label><input type="checkbox" id="show-scan" checked> scan</label> <label><input type="checkbox" id="show-fit" checked> prediction</label></div>
  <div id="fit-table"></div>`;
}

export function shownMeshes() { return [fs.raw, ...fs.views.map((v) => v.mesh)].filter((m) => m && m.visible); }

export async function fitsPage() {
  const t0 = performance.now();
  const d = await api('fits');
  fs.list = d.fits;
  panel.innerHTML = controlsHtml();
  document.getElementById('layout').value = fs.layout;
  document.getElementById('colour').value = fs.colour;
  panel.querySelectorAll('tr.scan').forEach((tr) => tr.addEventListener('click', () => {
    const f = fs.list.find((x) => x.scan === tr.dataset.scan);
    if (f.methods.length) openFit(f.scan, f.methods.includes(fs.method) ? fs.method : f.methods[0]);
  }));
  const on = (id, ev, fn) => document.getElementById(id).addEventListener(ev, (e) => { fn(e.target); layout(e.target.id === 'layout'); });
  document.getElementById('method').addEventListener('change', (e) => openFit(fs.scan, e.target.value));
  on('colour', 'change', (t) => { fs.colour = t.value; });
  on('scale', 'change', (t) => { const v = Number(t.value); if (v > 0) fs.scaleMm = v; });
  on('beyond', 'change', (t) => { fs.markBeyond = t.checked; });
  document.getElementById('layout').addEventListener('change', (e) => {
    const reload = (e.target.value === 'all') !== (fs.layout === 'all');
    fs.layout = e.target.value;
    if (reload && fs.scan) openFit(fs.scan, fs.method); else layout(true);
  });
  on('opacity', 'input', (t) => { fs.opacity = Number(t.value); if (fs.layout !== 'overlay') { fs.layout = 'overlay'; document.getElementById('layout').value = 'overlay'; } });
  on('show-scan', 'change', (t) => { fs.showScan = t.checked; });
  on('show-fit', 'change', (t) => { fs.showFit = t.checked; });
  const keep = fs.list.find((f) => f.scan === fs.scan && f.methods.length);
  const first = keep || fs.list.find((f) => f.methods.length);
  if (first) await openFit(first.scan, first.methods.includes(fs.method) ? fs.method : first.methods[0]);
  else { clearGroup(); viewer.ready = true; }
  viewer.loadMs.page = performance.now() - t0;
}
