// The dataset browser's only script: the listing filters and the clip page's 3D player.
// Plain JavaScript, nothing fetched from the network. Works from a web server and from disk (file://).
'use strict';

(function () {
  // -- listing pages: filter the rows by joint count, category and name --------------------------------------
  function setUpFilters() {
    const form = document.getElementById('filters');
    const table = document.getElementById('clips');
    if (!form || !table) return;
    const rows = Array.from(table.querySelectorAll('tbody tr'));
    const jmin = document.getElementById('jmin');
    const jmax = document.getElementById('jmax');
    const category = document.getElementById('category');
    const text = document.getElementById('text');
    const shown = document.getElementById('shown');
    const initial = { jmin: jmin.value, jmax: jmax.value };

    // filter state in the address (#jmin=..&jmax=..&category=..&q=..), so a filtered list can be linked
    const params = new URLSearchParams(location.hash.slice(1));
    if (params.has('jmin')) jmin.value = params.get('jmin');
    if (params.has('jmax')) jmax.value = params.get('jmax');
    if (params.has('category')) category.value = params.get('category');
    if (params.has('q')) text.value = params.get('q');

    function apply() {
      const lo = jmin.value === '' ? -Infinity : Number(jmin.value);
      const hi = jmax.value === '' ? Infinity : Number(jmax.value);
      const cat = category.value;
      const q = text.value.trim().toLowerCase();
      let n = 0;
      for (const row of rows) {
        const j = Number(row.dataset.joints);
        const ok = j >= lo && j <= hi && (cat === '' || row.dataset.category === cat) &&
          (q === '' || row.dataset.text.includes(q));
        row.hidden = !ok;
        if (ok) n += 1;
      }
      shown.textContent = `${n} of ${rows.length} clips shown`;
      document.body.dataset.shown = String(n);
      const p = new URLSearchParams();
      if (jmin.value !== initial.jmin) p.set('jmin', jmin.value);
      if (jmax.value !== initial.jmax) p.set('jmax', jmax.value);
      if (cat) p.set('category', cat);
      if (q) p.set('q', q);
      const hash = p.toString();
      history.replaceState(null, '', hash ? `#${hash}` : location.pathname + location.search);
    }
    form.addEventListener('input', apply);
    form.addEventListener('change', apply);
    form.addEventListener('submit', (ev) => ev.preventDefault());
    form.addEventListener('reset', () => setTimeout(apply, 0));
    apply();
  }

  // -- clip pages: the review app's player on the clip's GLB --------------------------------------------------
  function loadScript(src) {
    return new Promise((resolve, reject) => {
      const s = document.createElement('script');
      s.src = src;
      s.onload = resolve;
      s.onerror = () => reject(new Error(`could not load ${src}`));
      document.head.appendChild(s);
    });
  }

  async function clipUrl(el) {
    // a page from disk may not fetch() files: the GLB comes as base64 in a script there
    if (location.protocol !== 'file:') return el.dataset.glb;
    await loadScript(el.dataset.glbScript);
    const b64 = window.MOBJAVERSE_GLB;
    delete window.MOBJAVERSE_GLB;
    return `data:model/gltf-binary;base64,${b64}`;
  }

  async function setUpPlayer() {
    const el = document.getElementById('player');
    if (!el) return;
    document.body.dataset.player = 'loading';
    try {
      if (typeof MobjaversePlayer === 'undefined') throw new Error('the 3D player (static/player.js) is missing');
      const player = await MobjaversePlayer.create(el, { url: await clipUrl(el), fps: Number(el.dataset.fps) });
      document.addEventListener('keydown', (ev) => {
        if (ev.target.closest('input, select, textarea')) return;
        if (ev.key === ' ') { ev.preventDefault(); player.toggle(); }
        else if (ev.key === 'ArrowRight') player.step(1);
        else if (ev.key === 'ArrowLeft') player.step(-1);
        else if (ev.key === 'k' || ev.key === 'K') player.setSkeleton(!player.showSkeleton);
      });
      document.body.dataset.player = 'ready';
    } catch (err) {
      const p = document.createElement('p');
      p.className = 'none';
      p.textContent = `3D view unavailable: ${err.message}`;
      el.replaceWith(p);
      document.body.dataset.player = 'error';
    }
  }

  function start() { setUpFilters(); setUpPlayer(); }
  if (document.readyState === 'loading') document.addEventListener('DOMContentLoaded', start);
  else start();
})();
