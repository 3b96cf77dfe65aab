// The i3dmm viewer page: three pages (Scans, Fits, Model) over one three.js canvas; the
// router, the toolbar (reset view, PNG, PLY, codes) and the keyboard.
import { clearGroup, download, meshPLY, panel, resetView, requestRender, screenshot, setCaption,
  toggleHelp, viewer } from './core.js';
import * as fits from './fits.js';
import * as model from './model.js';
import * as scans from './scans.js';

const PAGES = { scans, fits, model };
let current = null;

function shownMeshes() { return current ? PAGES[current].shownMeshes() : []; }
function baseName() { return `i3dmm-${viewer.page}${viewer.scan && viewer.page === 'scans' ? '-' + viewer.scan : ''}`; }

document.getElementById('reset-view').addEventListener('click', resetView);
document.getElementById('export-png').addEventListener('click', () => screenshot(baseName() + '.png'));
document.getElementById('export-ply').addEventListener('click', () => {
  const meshes = shownMeshes();
  if (meshes.length) download(baseName() + '.ply', new Blob([meshPLY(meshes)], { type: 'text/plain' }));
});
document.getElementById('export-codes').addEventListener('click', () => model.exportCodes());
document.getElementById('help-button').addEventListener('click', () => toggleHelp());

window.addEventListener('keydown', (e) => {
  if (e.target.closest && e.target.closest('input, select, textarea') && e.target.type !== 'range' && e.target.type !== 'checkbox') return;
  if (current === 'scans' && scans.scanKey(e)) { e.preventDefault(); return; }
  if (e.ctrlKey || e.metaKey || e.altKey) return;
  if (e.key === '?') toggleHelp();
  else if (e.key === 'Escape') toggleHelp(false);
  else if (e.key === 'r' || e.key === 'R') resetView();
  else if (e.key === 'p' || e.key === 'P') screenshot(baseName() + '.png');
  else return;
  e.preventDefault();
});
window.addEventListener('beforeunload', (e) => { if (scans.dirty()) { e.preventDefault(); e.returnValue = ''; } });

async function route() {
  const page = (location.hash || '#scans').slice(1);
  if (current === 'scans' && page !== 'scans') {
    if (!scans.confirmDrop()) { history.replaceState(null, '', '#scans'); return; }
    scans.leaveScans();
  }
  if (current === 'model' && page !== 'model') model.leaveModel();
  current = page in PAGES ? page : 'scans';
  viewer.page = current;
  viewer.ready = false;
  viewer.error = '';
  document.querySelectorAll('header nav a').forEach((a) => a.classList.toggle('active', a.dataset.page === current));
  document.getElementById('colorbar').hidden = true;
  document.getElementById('export-codes').hidden = current !== 'model';
  setCaption('');
  clearGroup();
  try {
    await PAGES[current][current + 'Page']();
  } catch (e) {
    panel.innerHTML = `<div class="bad"></div>`;
    panel.firstChild.textContent = e.message;
    viewer.error = e.message;
    viewer.ready = true;
  }
}

window.addEventListener('hashchange', route);
requestRender();
route();
