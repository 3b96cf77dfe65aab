// Model page: a head of the trained model. The base is the mean, a random sample, a fit
// (shown exactly: every slider is an offset from it, 0 = as fitted) or one fit's geometry
// with another's colours; each change asks for the 16^3 preview, then the fine head, and
// a newer change cancels the older requests (here and on the server).
import { api, buildMesh, clearGroup, download, esc, frame, group, hint, panel, setCaption, setStatus,
  THREE, viewer } from './core.js';

const ms = { info: null, base: { kind: 'mean' }, offsets: {}, coefficients: {}, seq: 0, mesh: null,
  abort: null, client: Math.random().toString(36).slice(2), timer: null };
viewer.model = ms;

function baseName(b) {
  if (b.kind === 'fit') return `fit of ${b.scan}`;
  if (b.kind === 'transfer') return `geometry of ${b.geometry}, colours of ${b.colour}`;
  if (b.kind === 'sample') return `random sample (seed ${b.seed})`;
  return 'mean head';
}
const moved = () => Object.values(ms.offsets).some((a) => a.some((v) => v !== 0));

function caption(res) {
  const off = moved() ? ' + slider offsets' : (ms.base.kind === 'fit' ? ', as fitted' : '');
  setCaption(`${baseName(ms.base)}${off} · grid ${res}³`);
}

function progress(text) {
  const el = document.getElementById('progress');
  el.hidden = !text; el.textContent = text || '';
}

async function requestHead() {
  const seq = ++ms.seq;
  if (ms.abort) ms.abort.abort();  // the browser drops the stale answers ...
  const abort = new AbortController();
  ms.abort = abort;
  viewer.ready = false;
  const info = ms.info;
  for (const res of [info.coarse_resolution, info.resolution]) {
    const t0 = performance.now();
    if (res === info.resolution) {
      clearInterval(ms.timer);
      ms.timer = setInterval(() => progress(`building the ${res}³ head ... ${((performance.now() - t0) / 1000).toFixed(1)} s`), 200);
    }
    let d;
    try {
      d = await api('model/mesh', { base: ms.base, offsets: ms.offsets, resolution: res, client: ms.client, seq }, abort.signal);
    } catch (e) {
      if (seq !== ms.seq) return;  // ... and the server stops building them
      clearInterval(ms.timer); progress(''); throw e;
    }
    if (seq !== ms.seq) return;
    if (d.cancelled) continue;
    if (ms.mesh) group.remove(ms.mesh);
    ms.mesh = buildMesh(d.mesh, null);
    group.add(ms.mesh);
    ms.coefficients = d.coefficients;
    showCoefficients();
    viewer.meshVersion += 1;
    viewer.meshResolution = res;
    viewer.meshPositions = d.mesh.positions.length;
    viewer.meshSum = d.mesh.positions.reduce((a, x, i) => a + x * ((i % 7) + 1), 0);
    viewer.lastSeconds = d.seconds;
    viewer.lastRoundTripMs = performance.now() - t0;
    viewer.roundTrips = [...(viewer.roundTrips || []), { res, ms: viewer.lastRoundTripMs, seconds: d.seconds }];
    caption(res);
    setStatus(`grid ${res}: extraction ${d.seconds.toFixed(2)} s, ${d.faces} triangles`);
  }
  clearInterval(ms.timer); progress('');
  viewer.ready = true;
}
function headOrError() { requestHead().catch((e) => { setStatus('error: ' + e.message); viewer.error = e.message; }); }
viewer.shownMesh = () => ms.mesh && { positions: Array.from(ms.mesh.geometry.getAttribute('position').array),
  indices: Array.from(ms.mesh.geometry.getIndex().array) };

function showCoefficients() {
  for (const s of ms.info.spaces) {
    for (let k = 0; k < s.components; k++) {
      const el = document.getElementById(`v-${s.name}-${k}`);
      if (!el) continue;
      const off = ms.offsets[s.name][k], c = (ms.coefficients[s.name] || [])[k];
      el.textContent = `${off >= 0 ? '+' : ''}${off.toFixed(2)} → ${c === undefined ? '–' : c.toFixed(2)} sd`;
      el.classList.toggle('far', c !== undefined && Math.abs(c) > ms.info.sigmas);
      el.title = `offset from the base ${off.toFixed(3)} sd; coefficient of the head ${c === undefined ? '–' : c.toFixed(3)} sd`;
    }
  }
}

function zeroOffsets() {
  ms.offsets = Object.fromEntries(ms.info.spaces.map((s) => [s.name, new Array(s.components).fill(0)]));
}

function sliderPanel() {
  const info = ms.info;
  const opts = (sel) => info.fits.map((s) => `<option${s === sel ? ' selected' : ''}>${esc(s)}</option>`).join('');
  const b = ms.base;
  let html = '<h3>Base head</h3><button id="mean">Mean</button><button id="random">Random sample</button>';
  html += `<div>fit <select id="fit-select">${opts(b.kind === 'fit' ? b.scan : info.fits[0])}</select> <button id="show-fit" ${info.fits.length ? '' : 'disabled'}>Show fit</button></div>`;
  html += '<h3>Texture transfer</h3>';
  html += `geometry of <select id="geo-fit">${opts(b.kind === 'transfer' ? b.geometry : info.fits[0])}</select> colours of <select id="col-fit">${opts(b.kind === 'transfer' ? b.colour : info.fits[1] || info.fits[0])}</select> <button id="transfer" ${info.fits.length ? '' : 'disabled'}>Show</button>`;
  html += `<div><button id="as-fitted" title="every slider back to 0">${b.kind === 'fit' ? 'as fitted' : 'reset sliders'}</button></div>`;
  html += `<div>Sliders are offsets from the base (±${info.sigmas} sd of each component); the number after → is the shown head's coefficient (red: beyond ±${info.sigmas} sd). Grids ${info.coarse_resolution}³ then ${info.resolution}³ (the fits were extracted at ${info.fit_resolution}³).</div>`;
  for (const s of info.spaces) {
    html += `<h3>${esc(s.label)}</h3>`;
    for (let k = 0; k < s.components; k++) {
      html += `<div class="slider"><span>PC ${k + 1}</span><input type="range" id="s-${s.name}-${k}" data-space="${s.name}" data-k="${k}" min="${-info.sigmas}" max="${info.sigmas}" step="0.01" value="${ms.offsets[s.name][k]}"><span id="v-${s.name}-${k}"></span></div>`;
    }
  }
  panel.innerHTML = html;
  showCoefficients();
  panel.querySelectorAll('input[type=range]').forEach((el) => {
    el.addEventListener('input', () => { ms.offsets[el.dataset.space][Number(el.dataset.k)] = Number(el.value); showCoefficients(); });
    el.addEventListener('change', () => { ms.offsets[el.dataset.space][Number(el.dataset.k)] = Number(el.value); headOrError(); });
  });
  const val = (id) => document.getElementById(id).value;
  document.getElementById('mean').addEventListener('click', () => setBase({ kind: 'mean' }));
  document.getElementById('random').addEventListener('click', () => setBase({ kind: 'sample', seed: Math.floor(Math.random() * 1e9) }));
  document.getElementById('show-fit').addEventListener('click', () => setBase({ kind: 'fit', scan: val('fit-select') }));
  document.getElementById('transfer').addEventListener('click', () => setBase({ kind: 'transfer', geometry: val('geo-fit'), colour: val('col-fit') }));
  document.getElementById('as-fitted').addEventListener('click', () => { zeroOffsets(); sliderPanel(); headOrError(); });
}

export async function setBase(base) {
  viewer.ready = false;
  ms.base = base;
  zeroOffsets();
  ms.coefficients = (await api('model/base', { base })).coefficients;
  sliderPanel();
  await requestHead();
}

export async function exportCodes() {
  const d = await api('model/codes', { base: ms.base, offsets: ms.offsets });
  download('codes.json', new Blob([JSON.stringify(d, null, 1)], { type: 'application/json' }));
}

export function shownMeshes() { return ms.mesh ? [ms.mesh] : []; }

export async function modelPage() {
  const t0 = performance.now();
  clearGroup();
  ms.mesh = null;
  ms.info = await api('model');
  frame(new THREE.Box3(new THREE.Vector3(-1, -1, -1), new THREE.Vector3(1, 1, 1)),
    new THREE.Vector3(0.3, 0, 1).normalize(), new THREE.Vector3(0, 1, 0));
  hint.textContent = 'move a slider: the 16³ preview at once, then the fine head · ? help';
  const keep = ms.base.kind === 'fit' && ms.info.fits.includes(ms.base.scan) ? ms.base : { kind: 'mean' };
  await setBase(keep);
  viewer.loadMs.page = performance.now() - t0;
}
export function leaveModel() { clearInterval(ms.timer); progress(''); if (ms.abort) ms.abort.abort(); ms.seq += 1; }
