// Sign-in: the name (and the token or password when the server asks for one), with the form's CSRF token.
(function () {
  const mode = document.body.dataset.mode;
  const secretRow = document.getElementById('secret-row');
  if (mode !== 'name') {
    secretRow.hidden = false;
    document.getElementById('secret-label').textContent = mode === 'token' ? 'Access token' : 'Password';
  }
  document.getElementById('login-form').addEventListener('submit', async (ev) => {
    ev.preventDefault();
    const err = document.getElementById('login-error');
    err.textContent = '';
    const body = {
      name: document.getElementById('name').value.trim(),
      secret: document.getElementById('secret').value,
      csrf: document.querySelector('meta[name=login-csrf]').content,
    };
    try {
      const r = await fetch('/api/login', { method: 'POST', credentials: 'same-origin',
        headers: { 'Content-Type': 'application/json' }, body: JSON.stringify(body) });
      const data = await r.json().catch(() => ({}));
      if (!r.ok) { err.textContent = data.error || r.statusText; return; }
      window.location.assign('/');
    } catch (e) {
      err.textContent = 'the server did not answer: ' + e.message;
    }
  });
})();
