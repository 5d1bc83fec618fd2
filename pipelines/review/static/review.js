// The review page: one clip at a time, keyboard-first. Every decision is acknowledged by the server only after
// it is committed to the database; the page shows "saved" then, and not before.
(function () {
  'use strict';
  const csrf = document.querySelector('meta[name=csrf-token]').content;
  const reasons = JSON.parse(document.body.dataset.reasons);
  const $ = (id) => document.getElementById(id);
  let current = null;
  let player = null;
  let busy = false;
  let pickedReason = null;

  if (window.MobjaversePlayer && window.MobjaversePlayer.CSS) {
    const style = document.createElement('style');
    style.textContent = window.MobjaversePlayer.CSS;
    document.head.appendChild(style);
  }

  function actionId() {
    const b = new Uint8Array(16);
    crypto.getRandomValues(b);
    return Array.from(b, (x) => x.toString(16).padStart(2, '0')).join('');
  }

  async function api(path, body, tries = 3) {
    let lastError = null;
    for (let k = 0; k < tries; k++) {
      let r;
      try {
        r = await fetch(path, { method: 'POST', credentials: 'same-origin',
          headers: { 'Content-Type': 'application/json', 'X-CSRF-Token': csrf }, body: JSON.stringify(body || {}) });
      } catch (e) { // network error: the same action id makes the retry safe
        lastError = e;
        await new Promise((res) => setTimeout(res, 500 * (k + 1)));
        continue;
      }
      const data = await r.json().catch(() => ({ error: r.statusText }));
      if (r.status === 401) { window.location.assign('/login'); throw new Error('signed out'); }
      if (!r.ok) { const e = new Error(data.error || r.statusText); e.status = r.status; throw e; }
      return data;
    }
    throw new Error('the server does not answer (' + (lastError && lastError.message) + ')');
  }

  function setStatus(text, error = false) {
    const s = $('status');
    s.textContent = text;
    s.className = error ? 'error' : '';
  }

  function showProgress(p) {
    if (!p) return;
    const you = p.you || { accept: 0, reject: 0, skip: 0 };
    $('progress-you').textContent = `you: ${you.accept} accepted, ${you.reject} rejected, ${you.skip} skipped`;
    let all = `all: ${p.done} / ${p.total} clips done`;
    if (p.agreement && p.agreement.pairs) all += `, agreement ${(100 * p.agreement.agreement).toFixed(0)}% ` +
      `(κ ${p.agreement.kappa}, ${p.agreement.pairs} pairs)`;
    $('progress-all').textContent = all;
    const body = $('team-table');
    body.replaceChildren();
    for (const [name, c] of Object.entries(p.reviewers || {}).sort()) {
      const tr = document.createElement('tr');
      for (const v of [name, c.accept, c.reject, c.skip]) {
        const td = document.createElement('td');
        td.textContent = String(v);
        tr.appendChild(td);
      }
      body.appendChild(tr);
    }
  }

  function showMeta(c) {
    $('clip-id').textContent = c.clip_id;
    const rows = [['name', c.clip_name], ['joints', c.joints], ['frames', `${c.frames} at ${c.fps} fps`],
      ['category', c.category || 'unknown'], ['split', c.split || '—'], ['source', c.source],
      ['format', c.source_format], ['licence', c.licence || 'unknown'], ['view', c.mesh ? 'skinned mesh' : 'bones']];
    const dl = $('meta');
    dl.replaceChildren();
    for (const [k, v] of rows) {
      const dt = document.createElement('dt'); dt.textContent = k;
      const dd = document.createElement('dd'); dd.textContent = String(v);
      dd.dataset.key = k;
      dl.append(dt, dd);
    }
    const vlm = c.vlm;
    $('vlm').hidden = !vlm && !c.needs_review;
    if (vlm) {
      const label = (vlm.label ?? vlm.verdict ?? '?').replace(/_/g, ' ');
      const conf = typeof vlm.confidence === 'number' ? ` (confidence ${vlm.confidence.toFixed(2)})` : '';
      $('vlm-verdict').textContent = `${label}${conf}${vlm.judge ? ', judge ' + vlm.judge : ''}`;
      $('vlm-rationale').textContent = vlm.rationale || '';
    }
    if (c.needs_review) $('vlm-verdict').textContent = (vlm ? $('vlm-verdict').textContent + ' · ' : '') +
      'sent to review by the VLM stage';
  }

  async function showPreviews(c) {
    const video = $('preview-video'), gif = $('preview-gif'), sheet = $('preview-sheet'), err = $('preview-error');
    for (const el of [video, gif, sheet]) {
      el.hidden = true;
      if (el.src) { URL.revokeObjectURL(el.src); el.removeAttribute('src'); }
    }
    err.textContent = '';
    if (!$('previews').open) return;
    // the GIF (what the default render stage makes, and what an on-demand render makes with the MP4), else
    // the MP4 (a render stage set to make only that), then the contact sheet
    const wanted = [[['gif', gif], ['mp4', video]], [['sheet.png', sheet]]];
    for (const choices of wanted) {
      let message = '';
      for (const [kind, el] of choices) {
        const r = await fetch(c.previews[kind], { credentials: 'same-origin' });
        if (!current || current.num !== c.num) return;
        if (!r.ok) { const d = await r.json().catch(() => ({})); message = d.error || r.statusText; continue; }
        el.src = URL.createObjectURL(await r.blob());
        el.hidden = false;
        if (el === video) video.play().catch(() => {});
        message = '';
        break;
      }
      if (message) err.textContent = message;
    }
  }

  async function showPlayer(c) {
    $('player-error').textContent = '';
    if (!window.MobjaversePlayer) { $('player-error').textContent = 'the 3D player bundle is missing (make viewer)'; return; }
    try {
      if (!player) player = await window.MobjaversePlayer.create($('player'), { fps: c.fps });
      await player.load(c.model_url, c.fps);
    } catch (e) {
      $('player-error').textContent = 'the 3D view failed: ' + e.message;
    }
  }

  async function loadNext() {
    document.body.dataset.state = 'loading';
    hideReasons();
    const data = await api('/api/next');
    showProgress(data.progress);
    current = data.clip;
    if (!current) {
      if (player) { player.dispose(); player = null; }
      $('clip-id').textContent = 'The queue is done: no clip is waiting for you.';
      $('meta').replaceChildren();
      $('vlm').hidden = true;
      document.body.dataset.state = 'done';
      document.body.dataset.clip = '';
      return;
    }
    document.body.dataset.clip = current.clip_id;
    showMeta(current);
    await showPlayer(current);
    showPreviews(current);
    document.body.dataset.state = 'ready';
  }

  async function decide(verdict, reason = null, note = '') {
    if (busy || !current) return;
    busy = true;
    document.body.dataset.state = 'saving';
    const c = current;
    try {
      const data = await api('/api/decide', { num: c.num, verdict, reason, note, action_id: actionId() });
      setStatus(`saved: ${verdict}${reason ? ' (' + reason + ')' : ''} ${c.clip_id} [#${data.decision}]`);
      document.body.dataset.lastSaved = String(data.decision);
      await loadNext();
    } catch (e) {
      setStatus('not saved: ' + e.message, true);
      if (e.status === 409) await loadNext();
      else document.body.dataset.state = 'ready';
    } finally {
      busy = false;
    }
  }

  async function undo() {
    if (busy) return;
    busy = true;
    try {
      const data = await api('/api/undo');
      setStatus(`undone: ${data.verdict} of ${data.clip_id}` + (data.returned ? '' : ' (another reviewer has it now)'));
      await loadNext();
    } catch (e) {
      setStatus(e.message, true);
    } finally {
      busy = false;
    }
  }

  function showReasons() {
    if (!current || busy) return;
    pickedReason = null;
    $('reasons').hidden = false;
    $('note-row').hidden = true;
    $('note').value = '';
  }

  function hideReasons() {
    $('reasons').hidden = true;
    pickedReason = null;
  }

  function pickReason(k, withNote) {
    const reason = reasons[k];
    if (reason === undefined) return;
    pickedReason = reason;
    if (withNote || reason === 'other') {
      $('note-row').hidden = false;
      $('note').focus();
      setStatus(`reason: ${reason}; write a note, Enter saves`);
      return;
    }
    decide('reject', reason);
  }

  const list = $('reason-list');
  reasons.forEach((r, k) => {
    const li = document.createElement('li');
    li.textContent = r.replace(/_/g, ' ');
    li.addEventListener('click', () => pickReason(k, false));
    list.appendChild(li);
  });

  $('note').addEventListener('keydown', (ev) => {
    if (ev.key === 'Enter') {
      ev.preventDefault();
      const note = $('note').value.trim();
      if (pickedReason === 'other' && !note) { setStatus('"other" needs a note', true); return; }
      if (pickedReason) decide('reject', pickedReason, note);
    } else if (ev.key === 'Escape') {
      hideReasons();
      $('note').blur();
    }
    ev.stopPropagation();
  });

  document.addEventListener('keydown', (ev) => {
    if (ev.target && (ev.target.tagName === 'INPUT' || ev.target.tagName === 'TEXTAREA')) return;
    if (ev.ctrlKey && ev.key.toLowerCase() === 'z') { ev.preventDefault(); undo(); return; }
    if (ev.ctrlKey || ev.metaKey || ev.altKey) return;
    if (!$('reasons').hidden) {
      const digit = ev.code && ev.code.startsWith('Digit') ? Number(ev.code.slice(5)) : NaN;
      if (digit >= 1 && digit <= reasons.length) { ev.preventDefault(); pickReason(digit - 1, ev.shiftKey); return; }
      if (ev.key === 'Escape') { hideReasons(); setStatus(''); return; }
    }
    const key = ev.key.toLowerCase();
    if (key === 'a') decide('accept');
    else if (key === 'r') showReasons();
    else if (key === 's') decide('skip');
    else if (key === 'u') undo();
    else if (key === ' ' && player) { ev.preventDefault(); player.toggle(); }
    else if (key === 'arrowright' && player) player.step(1);
    else if (key === 'arrowleft' && player) player.step(-1);
    else if (key === 'k' && player) player.setSkeleton(!player.showSkeleton);
    else if (key === '?') $('help').open = !$('help').open;
  });

  $('accept').addEventListener('click', () => decide('accept'));
  $('reject').addEventListener('click', showReasons);
  $('skip').addEventListener('click', () => decide('skip'));
  $('undo').addEventListener('click', undo);
  $('previews').addEventListener('toggle', () => { if (current) showPreviews(current); });
  $('sign-out').addEventListener('click', async () => {
    await api('/api/logout').catch(() => {});
    window.location.assign('/login');
  });
  // Buttons must not keep the focus, or Space would press them instead of pausing the player.
  document.querySelectorAll('button').forEach((b) => b.addEventListener('mouseup', () => b.blur()));

  // Keep the lease while the reviewer is working on a clip; a page left alone lets it expire, so an abandoned
  // clip returns to the queue. If the lease was lost meanwhile, the server hands out another clip.
  let lastActivity = Date.now();
  for (const ev of ['keydown', 'pointerdown', 'wheel']) document.addEventListener(ev, () => { lastActivity = Date.now(); });
  setInterval(async () => {
    if (busy || !current || Date.now() - lastActivity > 4 * 60 * 1000) return;
    try {
      const data = await api('/api/next', {}, 1);
      if (!busy && current && (!data.clip || data.clip.num !== current.num)) {
        setStatus('this clip went back to the queue while you were away; here is the next one', true);
        await loadNext();
      }
    } catch (e) { /* the next action reports it */ }
  }, 60 * 1000);

  loadNext().catch((e) => setStatus(e.message, true));
})();
