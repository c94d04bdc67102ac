// AR3L inspector: the browser side of `ar3l-reward-server --ui-listen`.
//
// Plain JavaScript, no framework, no network but the server's own /api/v1. Rules kept
// throughout (tests/python/test_inspector_browser.py checks them):
// * No HTML is ever built from strings: every node comes from createElement/createElementNS,
//   text goes in with textContent (text nodes), attributes with setAttribute. Goals, VLM
//   answers and error messages are untrusted.
// * No inline event handlers; addEventListener only.
// * The bearer token (asked for on the first 401) lives in sessionStorage only and goes as
//   `Authorization: Bearer` on every API call, frame images included (fetched as blobs and
//   shown through object URLs). No cookies, no localStorage.
// * Nothing is written to the console.
'use strict';

(() => {
  const API = '/api/v1';
  const TOKEN_KEY = 'ar3l-inspector-token';
  const REFRESH_MS = 1000;
  const NO_PENDING_RETRY_MS = 3000;
  const PAGE_SIZE = 20;
  const MAX_CACHED_IMAGES = 400;
  const MAX_LIVE_SAMPLES = 3600; // an hour of the session page's 1 s refreshes
  const SVG_NS = 'http://www.w3.org/2000/svg';
  const LABEL_TEXT = { '0': 'first better', '1': 'second better', '-1': 'equal / unsure' };
  const STATUSES = ['pending', 'leased', 'labelled', 'failed'];

  // ---- small helpers -------------------------------------------------------------------------
  const $ = (id) => document.getElementById(id);

  function setAttrs(node, attrs) {
    if (!attrs) return node;
    for (const [key, value] of Object.entries(attrs)) {
      if (value === undefined || value === null || value === false) continue;
      if (/^on/i.test(key)) throw new Error('inline event handlers are not allowed');
      node.setAttribute(key, value === true ? '' : String(value));
    }
    return node;
  }

  function appendAll(node, children) {
    for (const child of children.flat(Infinity)) {
      if (child === undefined || child === null || child === false) continue;
      node.appendChild(child instanceof Node ? child : document.createTextNode(String(child)));
    }
    return node;
  }

  function el(tag, attrs, ...children) {
    return appendAll(setAttrs(document.createElement(tag), attrs), children);
  }

  function svgEl(tag, attrs, ...children) {
    return appendAll(setAttrs(document.createElementNS(SVG_NS, tag), attrs), children);
  }

  const hasOwn = (obj, key) => Object.prototype.hasOwnProperty.call(obj, key);
  const toCamel = (name) => name.replace(/_([a-z0-9])/g, (_, c) => c.toUpperCase());
  const toSnake = (name) => name.replace(/[A-Z]/g, (c) => '_' + c.toLowerCase());

  // A field of a JSON object under its snake_case or lowerCamelCase name (protobuf's JSON
  // mapping writes lowerCamelCase; the inspector's own objects use snake_case).
  function field(obj, name) {
    if (!obj || typeof obj !== 'object') return undefined;
    if (hasOwn(obj, name)) return obj[name];
    const camel = toCamel(name);
    if (hasOwn(obj, camel)) return obj[camel];
    const snake = toSnake(name);
    if (hasOwn(obj, snake)) return obj[snake];
    return undefined;
  }

  // A number (protobuf JSON writes 64-bit integers as strings); `fallback` when absent.
  function num(value, fallback = 0) {
    if (value === undefined || value === null || value === '') return fallback;
    const n = Number(value);
    return Number.isFinite(n) ? n : fallback;
  }

  const numField = (obj, name, fallback = 0) => num(field(obj, name), fallback);
  const arr = (value) => (Array.isArray(value) ? value : []);
  const enc = encodeURIComponent;

  function fmtNum(value, digits = 3) {
    if (value === undefined || value === null || value === '') return '–';
    const n = Number(value);
    if (!Number.isFinite(n)) return String(value);
    if (Number.isInteger(n)) return String(n);
    return n.toFixed(digits);
  }

  const pad2 = (n) => String(n).padStart(2, '0');

  function fmtTime(ms, withDate = true) {
    const n = num(ms, 0);
    if (!n) return '–';
    const d = new Date(n);
    const time = `${pad2(d.getHours())}:${pad2(d.getMinutes())}:${pad2(d.getSeconds())}`;
    if (!withDate) return time;
    return `${d.getFullYear()}-${pad2(d.getMonth() + 1)}-${pad2(d.getDate())} ${time}`;
  }

  function labelText(label) {
    if (label === undefined || label === null) return 'no label';
    return LABEL_TEXT[String(label)] || `label ${label}`;
  }

  function fmtValue(value) {
    if (value === undefined || value === null) return '–';
    if (typeof value === 'object') return JSON.stringify(value);
    if (typeof value === 'number' && !Number.isInteger(value)) return String(Number(value.toPrecision(6)));
    return String(value);
  }

  // Flattens nested objects into [dotted key, value] rows.
  function flatten(obj, prefix = '', out = []) {
    if (!obj || typeof obj !== 'object') return out;
    for (const key of Object.keys(obj).sort()) {
      const value = obj[key];
      const name = prefix ? `${prefix}.${key}` : key;
      if (value && typeof value === 'object' && !Array.isArray(value)) flatten(value, name, out);
      else out.push([name, value]);
    }
    return out;
  }

  // ---- status line -----------------------------------------------------------------------------
  function setStatus(text, kind = 'error') {
    const status = $('status');
    status.textContent = text || '';
    status.className = kind;
    status.hidden = !text;
  }

  function describeError(error) {
    if (error instanceof ApiError) return `${error.status}: ${error.message}`;
    if (error && error.message) return error.message;
    return String(error);
  }

  const showError = (error) => setStatus(`error: ${describeError(error)}`);

  // ---- API and token ---------------------------------------------------------------------------
  class ApiError extends Error {
    constructor(status, message) {
      super(message);
      this.name = 'ApiError';
      this.status = status;
    }
  }

  function readToken() {
    try {
      return sessionStorage.getItem(TOKEN_KEY) || '';
    } catch (_) {
      return '';
    }
  }

  let token = readToken();
  let tokenPrompt = null; // a Promise while #token-form is shown

  function updateTokenButton() {
    $('forget-token').hidden = !token;
  }

  function askToken(rejected) {
    if (tokenPrompt) return tokenPrompt;
    tokenPrompt = new Promise((resolve) => {
      const overlay = $('token-overlay');
      const form = $('token-form');
      const input = $('token-input');
      const message = $('token-error');
      message.textContent = rejected ? 'The server did not accept that token; enter it again.' : '';
      message.hidden = !rejected;
      input.value = '';
      overlay.hidden = false;
      input.focus();
      const onSubmit = (event) => {
        event.preventDefault();
        const value = input.value.trim();
        if (!value) return;
        form.removeEventListener('submit', onSubmit);
        token = value;
        try {
          sessionStorage.setItem(TOKEN_KEY, value);
        } catch (_) {
          // storage disabled: the token lives until the page is closed
        }
        input.value = '';
        overlay.hidden = true;
        updateTokenButton();
        tokenPrompt = null;
        resolve(value);
      };
      form.addEventListener('submit', onSubmit);
    });
    return tokenPrompt;
  }

  // Only paths of this origin get the token.
  function sameOriginPath(url) {
    const parsed = new URL(String(url), location.origin);
    if (parsed.origin !== location.origin) throw new Error(`refusing a foreign URL: ${url}`);
    return parsed.pathname + parsed.search;
  }

  async function request(url, { method = 'GET', body, accept = 'application/json', keepalive } = {}) {
    const path = sameOriginPath(url);
    for (;;) {
      const headers = { Accept: accept };
      const sent = token;
      if (sent) headers.Authorization = `Bearer ${sent}`;
      const init = { method, headers, cache: 'no-store', credentials: 'omit', redirect: 'error' };
      if (keepalive) init.keepalive = true;
      if (body !== undefined) {
        headers['Content-Type'] = 'application/json';
        init.body = JSON.stringify(body);
      }
      const response = await fetch(path, init);
      if (response.status === 401) {
        if (token !== sent) continue; // another call got a new token meanwhile
        await askToken(Boolean(sent));
        continue;
      }
      if (!response.ok) {
        let message = response.statusText || 'request failed';
        try {
          const data = await response.json();
          if (data && data.error && data.error.message) message = String(data.error.message);
        } catch (_) {
          // not JSON
        }
        throw new ApiError(response.status, message);
      }
      return response;
    }
  }

  async function api(path, options) {
    const response = await request(path, options);
    const text = await response.text();
    return text ? JSON.parse(text) : {};
  }

  const post = (path, body = {}) => api(path, { method: 'POST', body });
  const sessionPath = (id) => `${API}/sessions/${enc(id)}`;

  // ---- frame images (fetched with the token, shown through object URLs) ------------------------
  // The blobs are cached per frame URL (a view's images, the trace's frames); each <img> gets
  // an object URL of its own, revoked once the image has loaded (or was replaced), so no URL
  // is ever revoked while an image still reads it.
  const frameBlobs = new Map(); // frame URL -> Promise of a Blob
  const objectUrls = new WeakMap(); // img -> the object URL it is loading

  function frameBlob(url) {
    let promise = frameBlobs.get(url);
    if (promise) {
      frameBlobs.delete(url); // re-inserted below: most recently used last
    } else {
      promise = request(url, { accept: 'image/png, image/jpeg, image/*' }).then((response) => response.blob());
      promise.catch(() => frameBlobs.delete(url));
    }
    frameBlobs.set(url, promise);
    while (frameBlobs.size > MAX_CACHED_IMAGES) frameBlobs.delete(frameBlobs.keys().next().value);
    return promise;
  }

  function forgetImages() {
    frameBlobs.clear();
  }

  function releaseObjectUrl(img) {
    const url = objectUrls.get(img);
    if (url) {
      objectUrls.delete(img);
      URL.revokeObjectURL(url);
    }
  }

  function showBlob(img, blob) {
    const previous = objectUrls.get(img);
    const url = URL.createObjectURL(blob);
    objectUrls.set(img, url);
    img.src = url;
    if (previous) URL.revokeObjectURL(previous); // replaced before it loaded
  }

  // Loads `url` into `img` (the newest call wins when several race).
  function loadFrame(img, url) {
    if (!url) {
      img.removeAttribute('src');
      img.alt = 'no frame';
      return Promise.resolve();
    }
    if (!img.hasAttribute('data-frame-listeners')) {
      img.setAttribute('data-frame-listeners', '');
      img.addEventListener('load', () => releaseObjectUrl(img));
      img.addEventListener('error', () => releaseObjectUrl(img));
    }
    img.setAttribute('data-frame-url', url);
    img.classList.add('loading');
    return frameBlob(url).then(
      (blob) => {
        if (img.getAttribute('data-frame-url') !== url) return;
        img.classList.remove('loading', 'broken');
        showBlob(img, blob);
      },
      (error) => {
        if (img.getAttribute('data-frame-url') !== url) return;
        img.classList.remove('loading');
        img.classList.add('broken');
        img.alt = `frame not available (${describeError(error)})`;
      },
    );
  }

  function frameImage(cls, frame, zoom = 1) {
    const img = el('img', { class: `frame ${cls}`, alt: cls.replace('-', ' '), decoding: 'async' });
    const width = numField(frame, 'width');
    const height = numField(frame, 'height');
    if (width > 0 && height > 0) {
      img.setAttribute('data-width', width);
      img.setAttribute('data-height', height);
      img.width = width * zoom;
      img.height = height * zoom;
    }
    loadFrame(img, field(frame, 'url'));
    return img;
  }

  function frameCaption(which, frame) {
    if (!frame) return `${which}: no frame`;
    const parts = [which];
    const env = field(frame, 'env_id');
    if (env !== undefined && env !== '') parts.push(`env ${env}`);
    const episode = field(frame, 'episode_id');
    if (episode !== undefined && episode !== '') parts.push(`episode ${episode}`);
    if (field(frame, 'step') !== undefined) parts.push(`step ${field(frame, 'step')}`);
    if (numField(frame, 'width')) parts.push(`${numField(frame, 'width')}×${numField(frame, 'height')}`);
    return parts.join(' · ');
  }

  // ---- charts ------------------------------------------------------------------------------------
  function niceStep(span, count) {
    const raw = span / Math.max(1, count);
    const power = Math.pow(10, Math.floor(Math.log10(raw)));
    const f = raw / power;
    return (f <= 1 ? 1 : f <= 2 ? 2 : f <= 2.5 ? 2.5 : f <= 5 ? 5 : 10) * power;
  }

  function ticksWithStep(min, max, step) {
    const out = [];
    const first = Math.ceil(min / step - 1e-9);
    for (let i = first; i * step <= max + step * 1e-9 && out.length <= 50; i += 1) {
      out.push(Number((i * step).toPrecision(12)));
    }
    return out;
  }

  function ticks(min, max, count, integers) {
    if (!(max > min)) return [min];
    let step = niceStep(max - min, count);
    if (integers) step = Math.max(1, Math.round(step));
    return ticksWithStep(min, max, step);
  }

  // Ticks of a time axis (Unix ms) at whole seconds, minutes or hours.
  const TIME_STEPS = [1, 2, 5, 10, 15, 30, 60, 120, 300, 600, 900, 1800, 3600, 7200, 10800, 21600, 43200, 86400].map((s) => s * 1000);

  function timeTicks(min, max, count) {
    const span = max - min;
    const step = TIME_STEPS.find((s) => span / s <= count) || niceStep(span, count);
    const out = ticksWithStep(min, max, step);
    return out.length ? out : [min];
  }

  // A line chart: opts.series = [{name, label, points: [[x, y | null], ...]}]; a null y breaks
  // the line. Returns {node, x, y, invertX, plot}.
  function lineChart(opts) {
    const W = opts.width || 560;
    const H = opts.height || 220;
    const plot = { left: 58, right: W - 14, top: 40, bottom: H - 30 };
    const root = svgEl('svg', {
      id: opts.id,
      class: `chart ${opts.className || ''}`.trim(),
      viewBox: `0 0 ${W} ${H}`,
      width: W,
      height: H,
      role: 'img',
      'aria-label': opts.title,
    });
    const xs = [];
    const ys = [];
    for (const s of opts.series) {
      for (const p of s.points) {
        if (!Number.isFinite(p[0])) continue;
        xs.push(p[0]);
        if (p[1] !== null && Number.isFinite(p[1])) ys.push(p[1]);
      }
    }
    let xMin = xs.length ? Math.min(...xs) : 0;
    let xMax = xs.length ? Math.max(...xs) : 1;
    if (opts.xMin !== undefined) xMin = Math.min(xMin, opts.xMin);
    if (!(xMax > xMin)) xMax = xMin + 1;
    let yMin = ys.length ? Math.min(...ys) : 0;
    let yMax = ys.length ? Math.max(...ys) : 1;
    if (opts.yMin !== undefined) yMin = Math.min(yMin, opts.yMin);
    if (opts.yMax !== undefined) yMax = Math.max(yMax, opts.yMax);
    if (!(yMax > yMin)) {
      yMin -= 0.5;
      yMax += 0.5;
    } else if (opts.yMin === undefined || opts.yMax === undefined) {
      const padding = (yMax - yMin) * 0.05;
      if (opts.yMin === undefined) yMin -= padding;
      if (opts.yMax === undefined) yMax += padding;
    }
    const x = (v) => plot.left + ((v - xMin) / (xMax - xMin)) * (plot.right - plot.left);
    const y = (v) => plot.bottom - ((v - yMin) / (yMax - yMin)) * (plot.bottom - plot.top);
    const invertX = (px) => xMin + ((px - plot.left) / (plot.right - plot.left)) * (xMax - xMin);

    root.appendChild(svgEl('text', { class: 'chart-title', x: plot.left, y: 16 }, opts.title));
    const axes = svgEl('g', { class: 'axes' });
    for (const t of ticks(yMin, yMax, 4)) {
      axes.appendChild(svgEl('line', { class: 'grid', x1: plot.left, x2: plot.right, y1: y(t), y2: y(t) }));
      axes.appendChild(
        svgEl('text', { class: 'tick tick-y', x: plot.left - 6, y: y(t) + 4 }, (opts.yFormat || fmtTick)(t)),
      );
    }
    const xTicks = opts.xTime ? timeTicks(xMin, xMax, 5) : ticks(xMin, xMax, opts.xIntegers ? 6 : 5, opts.xIntegers);
    for (const t of xTicks) {
      axes.appendChild(svgEl('line', { class: 'tick-mark', x1: x(t), x2: x(t), y1: plot.bottom, y2: plot.bottom + 4 }));
      axes.appendChild(
        svgEl('text', { class: 'tick tick-x', x: x(t), y: plot.bottom + 17 }, (opts.xFormat || fmtTick)(t)),
      );
    }
    axes.appendChild(svgEl('line', { class: 'axis', x1: plot.left, x2: plot.right, y1: plot.bottom, y2: plot.bottom }));
    axes.appendChild(svgEl('line', { class: 'axis', x1: plot.left, x2: plot.left, y1: plot.top, y2: plot.bottom }));
    if (opts.xLabel) {
      axes.appendChild(svgEl('text', { class: 'axis-label', x: plot.right, y: H - 2 }, opts.xLabel));
    }
    root.appendChild(axes);

    const lines = svgEl('g', { class: 'lines' });
    for (const s of opts.series) {
      let d = '';
      let pen = false;
      let visible = 0;
      for (const [px, py] of s.points) {
        if (py === null || !Number.isFinite(py) || !Number.isFinite(px)) {
          pen = false;
          continue;
        }
        d += `${pen ? 'L' : 'M'}${x(px).toFixed(1)},${y(py).toFixed(1)}`;
        pen = true;
        visible += 1;
      }
      lines.appendChild(svgEl('path', { class: `series series-${s.name}`, d, 'data-points': visible }));
      if (visible > 0 && visible <= (opts.dotsUpTo || 40)) {
        for (const [px, py] of s.points) {
          if (py === null || !Number.isFinite(py) || !Number.isFinite(px)) continue;
          lines.appendChild(svgEl('circle', { class: `dot dot-${s.name}`, cx: x(px), cy: y(py), r: 2.5 }));
        }
      }
    }
    root.appendChild(lines);

    const legend = svgEl('g', { class: 'legend' });
    let lx = plot.right;
    for (const s of [...opts.series].reverse()) {
      const text = s.label || s.name;
      const width = 18 + text.length * 6.2;
      lx -= width;
      legend.appendChild(svgEl('rect', { class: `swatch swatch-${s.name}`, x: lx, y: 24, width: 10, height: 3 }));
      legend.appendChild(svgEl('text', { class: 'legend-text', x: lx + 13, y: 29 }, text));
      lx -= 8;
    }
    root.appendChild(legend);
    if (!ys.length) {
      root.appendChild(
        svgEl('text', { class: 'no-data', x: (plot.left + plot.right) / 2, y: (plot.top + plot.bottom) / 2 }, opts.empty || 'no data yet'),
      );
    }
    return { node: root, x, y, invertX, plot };
  }

  function fmtTick(v) {
    const a = Math.abs(v);
    if (a >= 10000) return v.toExponential(1);
    if (Number.isInteger(v)) return String(v);
    if (a >= 10) return v.toFixed(0);
    if (a >= 1) return v.toFixed(1);
    return v.toFixed(2);
  }

  const fmtClock = (ms) => fmtTime(ms, false);

  // ---- views ---------------------------------------------------------------------------------------
  let view = null; // {gen, cleanups, alive()}
  let generation = 0;

  function newView() {
    if (view) {
      for (const fn of view.cleanups.splice(0)) {
        try {
          fn();
        } catch (_) {
          // keep cleaning up
        }
      }
    }
    forgetImages();
    const gen = ++generation;
    view = { gen, cleanups: [], alive: () => generation === gen };
    view.onCleanup = (fn) => view.cleanups.push(fn);
    return view;
  }

  // Calls fn now and every REFRESH_MS (skipped while the last call runs, the tab is hidden or
  // the token is asked for). Returns the first call's promise.
  function autoRefresh(ctx, fn) {
    let busy = false;
    const tick = async () => {
      if (busy || document.hidden || tokenPrompt || !ctx.alive()) return;
      busy = true;
      try {
        await fn();
        if (ctx.alive()) {
          setStatus('');
          $('refresh-state').textContent = `updated ${fmtClock(Date.now())}`;
        }
      } catch (error) {
        if (ctx.alive()) showError(error);
      } finally {
        busy = false;
      }
    };
    const timer = setInterval(tick, REFRESH_MS);
    ctx.onCleanup(() => clearInterval(timer));
    return tick();
  }

  const sessionHash = (id, sub = '') => `#/s/${enc(id)}${sub ? '/' + sub : ''}`;

  function setCrumbs(items) {
    const nav = $('crumbs');
    nav.replaceChildren();
    items.forEach(([text, href], i) => {
      if (i > 0) nav.appendChild(el('span', { class: 'sep' }, '›'));
      nav.appendChild(href ? el('a', { href }, text) : el('span', { class: 'here' }, text));
    });
  }

  function sessionCrumbs(id, here) {
    const items = [['sessions', '#/'], [id, here ? sessionHash(id) : null]];
    if (here) items.push([here, null]);
    setCrumbs(items);
  }

  function sessionLinks(id, current) {
    const links = [
      ['', 'overview'],
      ['pairs', 'pair browser'],
      ['label', 'labelling'],
      ['trace', 'reward traces'],
    ];
    return el(
      'nav',
      { class: 'session-links' },
      links.map(([sub, text]) =>
        el('a', { href: sessionHash(id, sub), class: sub === current ? 'current' : null, id: `link-${sub || 'overview'}` }, text),
      ),
    );
  }

  function kvRows(tbody, rows) {
    const key = JSON.stringify(rows);
    if (tbody.getAttribute('data-rows') === key) return;
    tbody.setAttribute('data-rows', key);
    tbody.replaceChildren(
      ...rows.map(([k, v]) => el('tr', { 'data-key': k }, el('th', { scope: 'row' }, k), el('td', null, fmtValue(v)))),
    );
  }

  function kvTable(id) {
    const tbody = el('tbody');
    return { table: el('table', { id, class: 'kv' }, tbody), tbody };
  }

  function setText(node, text) {
    const value = String(text);
    if (node.textContent !== value) node.textContent = value;
  }

  // -- sessions list (#/)
  async function viewSessions(ctx) {
    setCrumbs([['sessions', null]]);
    const headers = ['session', 'goal', 'model version', 'labels', 'pending queries', 'env steps', 'created'];
    const tbody = el('tbody');
    const table = el(
      'table',
      { id: 'sessions-table', class: 'data' },
      el('thead', null, el('tr', null, headers.map((h) => el('th', { scope: 'col' }, h)))),
      tbody,
    );
    const empty = el('p', { id: 'no-sessions', class: 'empty', hidden: true }, 'No sessions yet.');
    $('main').replaceChildren(el('h1', null, 'Sessions'), table, empty);
    table.addEventListener('click', (event) => {
      const row = event.target.closest('tr.session-row');
      if (row && !event.target.closest('a')) location.hash = sessionHash(row.getAttribute('data-id'));
    });
    const rows = new Map();
    await autoRefresh(ctx, async () => {
      const data = await api(`${API}/sessions`);
      if (!ctx.alive()) return;
      const sessions = arr(data.sessions);
      const seen = new Set();
      sessions.forEach((s, index) => {
        const id = String(field(s, 'id'));
        seen.add(id);
        let row = rows.get(id);
        if (!row) {
          const cells = headers.map(() => el('td'));
          cells[0].appendChild(el('a', { href: sessionHash(id), class: 'session-link' }, id));
          cells[1].className = 'goal-cell';
          row = el('tr', { class: 'session-row', 'data-id': id, tabindex: 0 }, cells);
          row.addEventListener('keydown', (event) => {
            if (event.key === 'Enter') location.hash = sessionHash(id);
          });
          rows.set(id, row);
        }
        const cells = row.children;
        setText(cells[1], field(s, 'goal') || '');
        setText(cells[2], fmtNum(field(s, 'model_version')));
        setText(cells[3], fmtNum(field(s, 'labels')));
        setText(cells[4], fmtNum(field(s, 'queries_pending')));
        setText(cells[5], fmtNum(field(s, 'env_steps')));
        setText(cells[6], fmtTime(field(s, 'created_unix_ms')));
        if (tbody.children[index] !== row) tbody.insertBefore(row, tbody.children[index] || null);
      });
      for (const [id, row] of rows) {
        if (!seen.has(id)) {
          row.remove();
          rows.delete(id);
        }
      }
      empty.hidden = sessions.length > 0;
    });
  }

  // -- session page (#/s/<id>)
  function trainingSeries(points) {
    const metric = (p, name) => {
      const m = field(p, 'metrics') || {};
      const updates = field(m, 'updates');
      const value = field(m, name);
      // a version without updates (the initial models, an import) has no training figures
      if (updates !== undefined && updates !== null) return num(updates) > 0 ? num(value, 0) : null;
      return value === undefined || value === null ? null : num(value, NaN);
    };
    const audit = (p, name) => {
      const m = field(p, 'metrics') || {};
      const pairs = field(m, 'audit_pairs');
      const value = field(m, name);
      if (num(pairs) > 0) return num(value, 0);
      // 0 audit pairs = not measured for this version
      return pairs === undefined && value !== undefined && num(value) !== 0 ? num(value) : null;
    };
    // one point per model version (the newest entry of each)
    const byVersion = new Map();
    for (const p of points) byVersion.set(numField(p, 'version'), p);
    const versions = [...byVersion.keys()].sort((a, b) => a - b);
    const series = (fn, name) => versions.map((v) => [v, fn(byVersion.get(v), name)]);
    return {
      loss: [
        { name: 'absolute', label: 'absolute loss', points: series(metric, 'absolute_loss') },
        { name: 'relative', label: 'relative loss', points: series(metric, 'relative_loss') },
      ],
      accuracy: [
        { name: 'absolute', label: 'absolute', points: series(metric, 'absolute_accuracy') },
        { name: 'relative', label: 'relative', points: series(metric, 'relative_accuracy') },
        { name: 'audit-absolute', label: 'audit abs.', points: series(audit, 'audit_absolute_accuracy') },
        { name: 'audit-relative', label: 'audit rel.', points: series(audit, 'audit_relative_accuracy') },
      ],
    };
  }

  async function viewSession(ctx, id) {
    sessionCrumbs(id, null);
    const goal = el('p', { class: 'goal', id: 'session-goal' });
    const summary = {};
    const summaryItem = (key, label, attrs) => {
      summary[key] = el('span', Object.assign({ class: 'value' }, attrs), '–');
      return el('div', { class: 'stat' }, el('span', { class: 'name' }, label), summary[key]);
    };
    const stats = el(
      'div',
      { class: 'stats', id: 'session-summary' },
      summaryItem('model_version', 'model version', { id: 'model-version' }),
      summaryItem('labels', 'labels', { id: 'label-count' }),
      summaryItem('labels_human', 'human labels', { id: 'human-label-count' }),
      summaryItem('labels_overruled', 'overruled', { id: 'overruled-count' }),
      summaryItem('env_steps', 'env steps', { id: 'env-steps' }),
      summaryItem('frames', 'frames', { id: 'frame-count' }),
      summaryItem('train_updates', 'train updates', { id: 'train-updates' }),
      summaryItem('created', 'created', { id: 'created' }),
    );
    const queryStats = el(
      'div',
      { class: 'stats', id: 'query-counts' },
      STATUSES.map((s) => summaryItem(`q_${s}`, s, { id: `queries-${s}`, class: `value status-${s}` })),
    );
    const trainingCharts = el('div', { class: 'charts', id: 'training-charts' });
    const flowCharts = el('div', { class: 'charts', id: 'flow-charts' });
    const counters = kvTable('counters-table');
    const modelInfo = kvTable('model-info-table');
    const config = kvTable('config-table');
    $('main').replaceChildren(
      el('h1', null, 'Session ', el('span', { class: 'mono' }, id)),
      goal,
      sessionLinks(id, ''),
      stats,
      el('h2', null, 'Queries by status'),
      queryStats,
      el('h2', null, 'Training curves'),
      trainingCharts,
      el('h2', null, 'Labels and queue'),
      flowCharts,
      el(
        'div',
        { class: 'columns' },
        el('section', null, el('h2', null, 'Counters'), counters.table),
        el('section', null, el('h2', null, 'Model'), modelInfo.table),
        el('section', null, el('h2', null, 'Config'), config.table),
      ),
    );
    let lastTimeline = '';
    const live = [];
    await autoRefresh(ctx, async () => {
      const [info, timeline] = await Promise.all([
        api(sessionPath(id)),
        api(`${sessionPath(id)}/timeline`),
      ]);
      if (!ctx.alive()) return;
      const c = field(info, 'counters') || {};
      const q = field(info, 'queries') || {};
      setText(goal, field(info, 'goal') || field(field(info, 'config'), 'goal') || '');
      setText(summary.model_version, fmtNum(field(info, 'model_version') ?? 0));
      setText(summary.labels, fmtNum(numField(c, 'labels')));
      setText(summary.labels_human, fmtNum(numField(c, 'labels_human')));
      setText(summary.labels_overruled, fmtNum(numField(c, 'labels_overruled')));
      setText(summary.env_steps, fmtNum(numField(c, 'env_steps')));
      setText(summary.frames, fmtNum(numField(c, 'frames')));
      setText(summary.train_updates, fmtNum(numField(c, 'train_updates')));
      setText(summary.created, fmtTime(field(info, 'created_unix_ms')));
      for (const s of STATUSES) setText(summary[`q_${s}`], fmtNum(num(field(q, s), numField(c, `queries_${s}`))));
      kvRows(counters.tbody, flatten(c));
      kvRows(modelInfo.tbody, flatten(field(info, 'model_info') || {}));
      kvRows(config.tbody, flatten(field(info, 'config') || {}));

      // live samples of this page (browser clock), with the server's per-version points
      live.push({ t: Date.now(), labels: numField(c, 'labels'), pending: num(field(q, 'pending'), numField(c, 'queries_pending')) });
      if (live.length > MAX_LIVE_SAMPLES) live.shift();
      const points = arr(field(timeline, 'points'));
      const timed = points.filter((p) => numField(p, 'unix_ms') > 0);
      const byTime = (a, b) => a[0] - b[0];
      const pending = timed
        .map((p) => [numField(p, 'unix_ms'), num(field(p, 'queries_pending'), null)])
        .filter((p) => p[1] !== null)
        .concat(live.map((l) => [l.t, l.pending]))
        .sort(byTime);
      flowCharts.replaceChildren(
        lineChart({
          id: 'chart-labels',
          title: 'label throughput',
          series: [
            { name: 'labels', label: 'stored', points: live.map((l) => [l.t, l.labels]) },
            { name: 'loaded', label: 'trained on (per version)', points: timed.map((p) => [numField(p, 'unix_ms'), num(field(p, 'labels'), null)]) },
          ],
          xTime: true,
          xFormat: fmtClock,
          yMin: 0,
          xLabel: 'time',
        }).node,
        lineChart({ id: 'chart-queue', title: 'queue depth (pending queries)', series: [{ name: 'pending', label: 'pending', points: pending }], xTime: true, xFormat: fmtClock, yMin: 0, xLabel: 'time' }).node,
      );

      const key = JSON.stringify(points);
      if (key === lastTimeline) return;
      lastTimeline = key;
      const training = trainingSeries(points);
      trainingCharts.replaceChildren(
        lineChart({ id: 'chart-loss', title: 'loss per model version', series: training.loss, xLabel: 'model version', xIntegers: true, yMin: 0, empty: 'not trained yet' }).node,
        lineChart({ id: 'chart-accuracy', title: 'accuracy per model version', series: training.accuracy, xLabel: 'model version', xIntegers: true, yMin: 0, yMax: 1, yFormat: (v) => `${Math.round(v * 100)}%`, empty: 'not trained yet' }).node,
      );
    });
  }

  // -- pair browser (#/s/<id>/pairs)
  function labelEntry(label) {
    const effective = field(label, 'effective') !== false;
    const source = String(field(label, 'source_backend') || '');
    const entry = el('li', {
      class: `label-entry${effective ? ' effective' : ' overruled'}`,
      'data-source': source,
      'data-label': fmtValue(field(label, 'label')),
      'data-label-id': fmtValue(field(label, 'id')),
    });
    const head = el(
      'div',
      { class: 'label-head' },
      el('strong', { class: 'label-value' }, labelText(field(label, 'label'))),
      el('span', { class: 'source' }, source || 'unknown source'),
      effective ? el('span', { class: 'badge effective' }, 'effective') : el('span', { class: 'badge overruled' }, 'overruled · not effective'),
    );
    const meta = [];
    const add = (name, value) => {
      if (value === undefined || value === null || value === '') return;
      meta.push(el('span', { class: 'meta' }, el('span', { class: 'name' }, name), ' ', String(value)));
    };
    add('label', `#${fmtValue(field(label, 'id'))}`);
    add('model', field(label, 'model'));
    add('prompt', field(label, 'prompt_style'));
    const latency = field(label, 'latency_ms');
    if (latency !== undefined && latency !== null) add('latency', `${fmtNum(latency)} ms`);
    const tokensIn = field(label, 'input_tokens');
    const tokensOut = field(label, 'output_tokens');
    if (num(tokensIn) || num(tokensOut)) add('tokens', `${fmtNum(num(tokensIn))} in / ${fmtNum(num(tokensOut))} out`);
    add('at', fmtTime(field(label, 'created_unix_ms')));
    const overrules = field(label, 'overrules_label_id');
    if (overrules !== undefined && overrules !== null && overrules !== '' && num(overrules) !== 0) add('overrules', `#${overrules}`);
    entry.appendChild(head);
    entry.appendChild(el('div', { class: 'label-meta' }, meta));
    const raw = field(label, 'raw_answer');
    if (raw) {
      entry.appendChild(el('details', { class: 'raw-answer', open: String(raw).length <= 300 }, el('summary', null, 'raw answer'), el('pre', null, String(raw))));
    }
    return entry;
  }

  function renderPair(sid, query, zoom, onOverrule) {
    const qid = String(field(query, 'id'));
    const status = String(field(query, 'status') || '');
    const labels = arr(field(query, 'labels'));
    const first = field(query, 'first_frame');
    const second = field(query, 'second_frame');
    const head = el(
      'div',
      { class: 'pair-head' },
      el('strong', null, `query #${qid}`),
      el('span', { class: `badge status status-${status}` }, status || 'unknown'),
    );
    const meta = [];
    const add = (name, value) => {
      if (value === undefined || value === null || value === '') return;
      meta.push(el('span', { class: 'meta' }, el('span', { class: 'name' }, name), ' ', String(value)));
    };
    const selectedBy = field(query, 'selected_by');
    const score = field(query, 'selection_score');
    if (selectedBy) add('selected by', score !== undefined && score !== null ? `${selectedBy} (${fmtNum(score)})` : selectedBy);
    add('created', fmtTime(field(query, 'created_unix_ms')));
    if (num(field(query, 'attempts'))) add('attempts', field(query, 'attempts'));
    add('labeler', field(query, 'labeler_id'));
    if (num(field(query, 'lease_deadline_unix_ms'))) add('lease until', fmtTime(field(query, 'lease_deadline_unix_ms')));
    add('last error', field(query, 'last_error'));
    head.appendChild(el('span', { class: 'pair-meta' }, meta));

    const frames = el(
      'div',
      { class: 'frames' },
      el('figure', null, frameImage('first-frame', first, zoom), el('figcaption', null, frameCaption('first', first))),
      el('figure', null, frameImage('second-frame', second, zoom), el('figcaption', null, frameCaption('second', second))),
    );
    const history = el('ol', { class: 'label-history' }, labels.map(labelEntry));
    const side = el('div', { class: 'pair-labels' }, el('h3', null, labels.length ? 'label history' : 'no label yet'), history);
    const message = el('p', { class: 'pair-message', hidden: true });
    if (labels.length) {
      const buttons = [0, 1, -1].map((value) =>
        el('button', { type: 'button', class: 'overrule', 'data-label': value, title: `overrule: ${labelText(value)}` }, labelText(value)),
      );
      buttons.forEach((button) =>
        button.addEventListener('click', () => onOverrule(qid, Number(button.getAttribute('data-label')), buttons, message)),
      );
      side.appendChild(el('div', { class: 'overrule-bar' }, el('span', { class: 'name' }, 'overrule as human:'), buttons));
    }
    side.appendChild(message);
    return el('article', { class: 'pair', 'data-query-id': qid, 'data-status': status }, head, el('div', { class: 'pair-body' }, frames, side));
  }

  async function viewPairs(ctx, id, params) {
    sessionCrumbs(id, 'pairs');
    const status = params.get('status') || '';
    const label = params.get('label') || '';
    const source = params.get('source') || '';
    let zoom = Math.max(1, Math.min(8, Number(params.get('zoom')) || 1));

    const select = (name, options, value) =>
      el('select', { id: `filter-${name}`, name }, options.map(([v, text]) => el('option', { value: v, selected: v === value }, text)));
    const statusSelect = select('status', [['', 'any status'], ...STATUSES.map((s) => [s, s])], status);
    const labelSelect = select('label', [['', 'any label'], ['0', 'first better (0)'], ['1', 'second better (1)'], ['-1', 'equal / unsure (-1)']], label);
    const sourceInput = el('input', { id: 'filter-source', name: 'source', type: 'text', value: source, placeholder: 'any source', list: 'known-sources', size: 12 });
    const sources = el('datalist', { id: 'known-sources' }, ['human', 'scripted', 'gemini', 'openai', 'anthropic'].map((s) => el('option', { value: s })));
    const zoomSelect = el('select', { id: 'zoom', name: 'zoom' }, [1, 2, 3, 4].map((z) => el('option', { value: z, selected: z === zoom }, `${z}×`)));
    const form = el(
      'form',
      { id: 'pair-filters', class: 'filters' },
      el('label', null, 'status ', statusSelect),
      el('label', null, 'label ', labelSelect),
      el('label', null, 'source ', sourceInput, sources),
      el('button', { type: 'submit' }, 'apply'),
      el('label', { class: 'zoom' }, 'zoom ', zoomSelect),
    );
    const goal = el('p', { class: 'goal', id: 'pairs-goal' });
    const list = el('div', { id: 'pairs-list' });
    const empty = el('p', { id: 'no-pairs', class: 'empty', hidden: true }, 'No queries match.');
    const older = el('button', { id: 'older', type: 'button', hidden: true }, 'older');
    $('main').replaceChildren(el('h1', null, 'Pair browser'), goal, sessionLinks(id, 'pairs'), form, list, empty, el('div', { class: 'more' }, older));

    const filterParams = () => {
      const p = new URLSearchParams();
      if (statusSelect.value) p.set('status', statusSelect.value);
      if (labelSelect.value) p.set('label', labelSelect.value);
      if (sourceInput.value.trim()) p.set('source', sourceInput.value.trim());
      return p;
    };
    form.addEventListener('submit', (event) => {
      event.preventDefault();
      const p = filterParams();
      if (zoom !== 1) p.set('zoom', zoom);
      const query = p.toString();
      location.hash = `${sessionHash(id, 'pairs')}${query ? '?' + query : ''}`;
    });
    zoomSelect.addEventListener('change', () => {
      zoom = Number(zoomSelect.value) || 1;
      for (const img of list.querySelectorAll('img.frame')) {
        const w = Number(img.getAttribute('data-width'));
        const h = Number(img.getAttribute('data-height'));
        if (w > 0 && h > 0) {
          img.width = w * zoom;
          img.height = h * zoom;
        }
      }
    });

    const queriesUrl = (before, limit) => {
      const p = new URLSearchParams();
      if (status) p.set('status', status);
      if (label) p.set('label', label);
      if (source) p.set('source', source);
      if (before !== null && before !== undefined) p.set('before', before);
      p.set('limit', limit);
      return `${sessionPath(id)}/queries?${p}`;
    };

    // After an overrule, the query is read again (newest first below id + 1 = that query).
    async function reloadPair(qid) {
      const p = new URLSearchParams({ before: String(Number(qid) + 1), limit: '1' });
      const data = await api(`${sessionPath(id)}/queries?${p}`);
      const query = arr(field(data, 'queries')).find((q) => String(field(q, 'id')) === String(qid));
      return query || null;
    }

    const onOverrule = async (qid, value, buttons, message) => {
      buttons.forEach((b) => (b.disabled = true));
      message.hidden = true;
      try {
        const result = await post(`${sessionPath(id)}/queries/${enc(qid)}/overrule`, { label: value });
        if (!ctx.alive()) return;
        const fresh = await reloadPair(qid);
        if (!ctx.alive()) return;
        const old = list.querySelector(`.pair[data-query-id="${CSS.escape(String(qid))}"]`);
        if (fresh && old) {
          old.replaceWith(renderPair(id, fresh, zoom, onOverrule));
        } else if (old) {
          // fall back to the answer: the new label is effective, the others are not
          const history = old.querySelector('.label-history');
          for (const entry of history.querySelectorAll('.label-entry')) {
            entry.classList.remove('effective');
            entry.classList.add('overruled');
          }
          history.appendChild(labelEntry(Object.assign({ effective: true }, field(result, 'label') || {})));
          buttons.forEach((b) => (b.disabled = false));
        }
      } catch (error) {
        if (!ctx.alive()) return;
        buttons.forEach((b) => (b.disabled = false));
        message.textContent = error instanceof ApiError && error.status === 409
          ? `not overruled: ${error.message}`
          : `overrule failed: ${describeError(error)}`;
        message.hidden = false;
      }
    };

    let nextBefore = null;
    const load = async (before) => {
      older.disabled = true;
      try {
        const data = await api(queriesUrl(before, PAGE_SIZE));
        if (!ctx.alive()) return;
        setStatus('');
        setText(goal, field(data, 'goal') || '');
        const queries = arr(field(data, 'queries'));
        appendAll(list, queries.map((q) => renderPair(id, q, zoom, onOverrule)));
        nextBefore = field(data, 'next_before');
        older.hidden = nextBefore === null || nextBefore === undefined || nextBefore === '';
        empty.hidden = list.children.length > 0;
      } finally {
        older.disabled = false;
      }
    };
    older.addEventListener('click', () => {
      if (nextBefore !== null && nextBefore !== undefined) load(nextBefore).catch((error) => ctx.alive() && showError(error));
    });
    await load(null);
  }

  // -- labelling (#/s/<id>/label)
  async function viewLabel(ctx, id) {
    sessionCrumbs(id, 'labelling');
    const goal = el('p', { class: 'goal', id: 'label-goal' });
    const firstFig = el('figure', null);
    const secondFig = el('figure', null);
    const frames = el('div', { class: 'frames large', hidden: true }, firstFig, secondFig);
    const choice = (value, key, text) =>
      el('button', { type: 'button', class: 'answer', 'data-label': value, 'data-key': key }, el('kbd', null, key), ' ', text);
    const buttons = [choice(0, '1', 'first better'), choice(1, '2', 'second better'), choice(-1, '0', 'equal / unsure'), el('button', { type: 'button', class: 'skip', 'data-key': 's' }, el('kbd', null, 's'), ' skip')];
    const bar = el('div', { class: 'answer-bar', hidden: true }, buttons);
    const queryInfo = el('p', { class: 'query-info', id: 'label-query' });
    const message = el('p', { id: 'label-message', class: 'message' });
    const noPending = el('p', { id: 'no-pending', class: 'empty', hidden: true }, 'No pending query. Checking again every few seconds…');
    const count = el('span', { id: 'labelled-here' }, '0');
    const labelView = el(
      'section',
      { id: 'label-view' },
      goal,
      queryInfo,
      frames,
      bar,
      noPending,
      message,
      el('p', { class: 'help' }, 'Keys: ', el('kbd', null, '1'), ' first better · ', el('kbd', null, '2'), ' second better · ', el('kbd', null, '0'), ' equal / unsure · ', el('kbd', null, 's'), ' skip. Labelled in this visit: ', count, '.'),
    );
    $('main').replaceChildren(el('h1', null, 'Labelling'), sessionLinks(id, 'label'), labelView);

    let current = null;
    let busy = false;
    let retry = null;
    let labelled = 0;

    const giveBack = (query, keepalive) => {
      if (!query) return Promise.resolve();
      return request(`${sessionPath(id)}/queries/${enc(field(query, 'id'))}/skip`, { method: 'POST', body: {}, keepalive }).then(
        () => {},
        () => {},
      );
    };
    ctx.onCleanup(() => {
      if (retry) clearTimeout(retry);
      document.removeEventListener('keydown', onKey);
      window.removeEventListener('pagehide', onHide);
      const held = current;
      current = null;
      giveBack(held, true);
    });
    const onHide = () => {
      const held = current;
      current = null;
      giveBack(held, true);
    };
    window.addEventListener('pagehide', onHide);

    const show = (query) => {
      current = query;
      if (!query) {
        labelView.removeAttribute('data-query-id');
        frames.hidden = true;
        bar.hidden = true;
        noPending.hidden = false;
        queryInfo.textContent = '';
        retry = setTimeout(() => {
          retry = null;
          if (ctx.alive() && !current && !busy) next();
        }, NO_PENDING_RETRY_MS);
        return;
      }
      const first = field(query, 'first_frame');
      const second = field(query, 'second_frame');
      // small frames are enlarged by a whole factor (pixelated) up to about 384 px
      const side = Math.max(numField(first, 'width'), numField(first, 'height'), numField(second, 'width'), numField(second, 'height'));
      const zoom = side > 0 ? Math.max(1, Math.min(8, Math.floor(384 / side))) : 1;
      firstFig.replaceChildren(frameImage('first-frame', first, zoom), el('figcaption', null, frameCaption('1 · first', first)));
      secondFig.replaceChildren(frameImage('second-frame', second, zoom), el('figcaption', null, frameCaption('2 · second', second)));
      const parts = [`query #${field(query, 'id')}`];
      if (field(query, 'selected_by')) parts.push(`selected by ${field(query, 'selected_by')}`);
      if (num(field(query, 'attempts'))) parts.push(`${field(query, 'attempts')} earlier attempts`);
      queryInfo.textContent = parts.join(' · ');
      labelView.setAttribute('data-query-id', String(field(query, 'id')));
      noPending.hidden = true;
      frames.hidden = false;
      bar.hidden = false;
    };

    // Leases the next query. The one being skipped is still held meanwhile, so the server
    // offers a different one; it is given back afterwards.
    async function next(skipping) {
      if (retry) {
        clearTimeout(retry);
        retry = null;
      }
      busy = true;
      try {
        const data = await post(`${sessionPath(id)}/queries:lease`, {});
        const query = field(data, 'query') || null;
        if (!ctx.alive()) {
          giveBack(query);
          return;
        }
        if (skipping) await giveBack(skipping);
        setStatus('');
        show(query);
      } catch (error) {
        if (skipping) giveBack(skipping);
        if (ctx.alive()) {
          showError(error);
          show(null);
        }
      } finally {
        busy = false;
      }
    }

    async function answer(value) {
      if (busy || !current) return;
      busy = true;
      const query = current;
      const qid = field(query, 'id');
      try {
        await post(`${sessionPath(id)}/queries/${enc(qid)}/label`, { label: value });
        labelled += 1;
        count.textContent = String(labelled);
        message.textContent = `query #${qid}: ${labelText(value)}`;
      } catch (error) {
        if (!(error instanceof ApiError && error.status === 409)) {
          busy = false;
          if (ctx.alive()) showError(error);
          return;
        }
        message.textContent = `query #${qid} was not labelled: ${error.message}`;
      }
      if (!ctx.alive()) return;
      current = null;
      await next(null);
    }

    async function skip() {
      if (busy || !current) return;
      const query = current;
      message.textContent = `query #${field(query, 'id')} skipped`;
      current = null;
      await next(query);
    }

    buttons.forEach((button) =>
      button.addEventListener('click', () => {
        if (button.classList.contains('skip')) skip();
        else answer(Number(button.getAttribute('data-label')));
      }),
    );
    function onKey(event) {
      if (event.defaultPrevented || event.altKey || event.ctrlKey || event.metaKey || event.repeat) return;
      if (!$('token-overlay').hidden) return;
      const target = event.target;
      if (target && (target.isContentEditable || /^(INPUT|TEXTAREA|SELECT)$/.test(target.tagName))) return;
      const keys = { 1: 0, 2: 1, 0: -1 };
      if (hasOwn(keys, event.key)) {
        event.preventDefault();
        answer(keys[event.key]);
      } else if (event.key === 's' || event.key === 'S') {
        event.preventDefault();
        skip();
      }
    }
    document.addEventListener('keydown', onKey);

    const info = await api(sessionPath(id));
    if (!ctx.alive()) return;
    setText(goal, field(info, 'goal') || field(field(info, 'config'), 'goal') || '');
    await next(null);
  }

  // -- reward trace (#/s/<id>/trace)
  async function viewTrace(ctx, id, params) {
    sessionCrumbs(id, 'reward trace');
    const envSelect = el('select', { id: 'env-select' });
    const reload = el('button', { type: 'button', id: 'trace-reload' }, 'reload');
    const chartBox = el('div', { id: 'trace-chart-box', class: 'trace-chart-box' });
    const frame = el('img', { id: 'trace-frame', class: 'frame', alt: 'frame under the cursor' });
    const values = el('table', { id: 'trace-values', class: 'kv' }, el('tbody'));
    const side = el('div', { class: 'trace-side' }, el('figure', null, frame), values);
    const note = el('p', { class: 'empty', id: 'no-trace', hidden: true });
    $('main').replaceChildren(
      el('h1', null, 'Reward trace'),
      sessionLinks(id, 'trace'),
      el('div', { class: 'filters' }, el('label', null, 'env ', envSelect), reload),
      note,
      el('div', { class: 'trace' }, chartBox, side),
    );

    const data = await api(`${sessionPath(id)}/envs`);
    if (!ctx.alive()) return;
    const envs = arr(field(data, 'envs'));
    if (!envs.length) {
      note.textContent = field(data, 'enabled') === false
        ? 'Reward traces are off on this server (--ui-trace-steps 0).'
        : 'This session has rewarded no frames yet.';
      note.hidden = false;
      return;
    }
    const wanted = params.get('env');
    const chosen = envs.some((e) => String(field(e, 'env_id')) === wanted) ? wanted : String(field(envs[0], 'env_id'));
    for (const e of envs) {
      const envId = String(field(e, 'env_id'));
      envSelect.appendChild(el('option', { value: envId, selected: envId === chosen }, `${envId} (${fmtNum(field(e, 'steps'))} steps)`));
    }
    envSelect.addEventListener('change', () => {
      location.hash = `${sessionHash(id, 'trace')}?${new URLSearchParams({ env: envSelect.value })}`;
    });

    let steps = [];
    let chart = null;
    let cursor = null;
    let shownIndex = -1;
    // the frame loader shows the newest wanted step once the one loading is done
    let wantedStep = null;
    let loading = false;
    async function pump() {
      loading = true;
      while (wantedStep && ctx.alive()) {
        const step = wantedStep;
        wantedStep = null;
        await loadFrame(frame, field(step, 'frame_url'));
      }
      loading = false;
    }

    function select(i) {
      if (!steps.length || !chart) return;
      const index = Math.max(0, Math.min(steps.length - 1, i));
      if (index === shownIndex) return;
      shownIndex = index;
      const step = steps[index];
      const px = chart.x(numField(step, 'index', index));
      cursor.setAttribute('x1', px);
      cursor.setAttribute('x2', px);
      cursor.removeAttribute('visibility');
      frame.setAttribute('data-index', String(numField(step, 'index', index)));
      const rel = field(step, 'relative');
      kvRows(values.tBodies[0], [
        ['index', numField(step, 'index', index)],
        ['episode', field(step, 'episode_id') ?? ''],
        ['step', field(step, 'step') ?? ''],
        ['absolute', fmtNum(field(step, 'absolute'), 4)],
        ['relative', rel === null || rel === undefined ? '– (no comparison yet)' : fmtNum(rel, 4)],
        ['dual', fmtNum(field(step, 'dual'), 4)],
      ]);
      wantedStep = step;
      if (!loading) pump();
    }

    // nearest step to trace index x (steps sorted by index)
    function nearest(x) {
      let lo = 0;
      let hi = steps.length - 1;
      while (lo < hi) {
        const mid = (lo + hi) >> 1;
        if (numField(steps[mid], 'index', mid) < x) lo = mid + 1;
        else hi = mid;
      }
      if (lo > 0 && Math.abs(numField(steps[lo - 1], 'index', lo - 1) - x) <= Math.abs(numField(steps[lo], 'index', lo) - x)) lo -= 1;
      return lo;
    }

    async function loadTrace() {
      const trace = await api(`${sessionPath(id)}/trace?${new URLSearchParams({ env: chosen })}`);
      if (!ctx.alive()) return;
      steps = arr(field(trace, 'steps')).slice().sort((a, b) => numField(a, 'index') - numField(b, 'index'));
      const series = (name) =>
        steps.map((s, i) => {
          const v = field(s, name);
          return [numField(s, 'index', i), v === null || v === undefined ? null : num(v, NaN)];
        });
      chart = lineChart({
        id: 'trace-chart',
        title: `rewards of env ${chosen} (${steps.length} recent steps)`,
        width: 860,
        height: 320,
        series: [
          { name: 'absolute', label: 'absolute', points: series('absolute') },
          { name: 'relative', label: 'relative', points: series('relative') },
          { name: 'dual', label: 'dual', points: series('dual') },
        ],
        xLabel: 'index in the trace',
        xIntegers: true,
        dotsUpTo: 1,
        empty: 'no steps',
      });
      // episode boundaries
      for (let i = 1; i < steps.length; i += 1) {
        if (String(field(steps[i], 'episode_id')) !== String(field(steps[i - 1], 'episode_id'))) {
          const bx = (chart.x(numField(steps[i - 1], 'index', i - 1)) + chart.x(numField(steps[i], 'index', i))) / 2;
          chart.node.appendChild(svgEl('line', { class: 'episode-boundary', x1: bx, x2: bx, y1: chart.plot.top, y2: chart.plot.bottom }));
        }
      }
      cursor = svgEl('line', { class: 'cursor', x1: 0, x2: 0, y1: chart.plot.top, y2: chart.plot.bottom, visibility: 'hidden' });
      chart.node.appendChild(cursor);
      chart.node.appendChild(svgEl('rect', { class: 'hit-area', x: chart.plot.left, y: chart.plot.top, width: chart.plot.right - chart.plot.left, height: chart.plot.bottom - chart.plot.top }));
      chart.node.addEventListener('mousemove', (event) => {
        const matrix = chart.node.getScreenCTM();
        if (!matrix || !steps.length) return;
        const point = new DOMPoint(event.clientX, event.clientY).matrixTransform(matrix.inverse());
        select(nearest(chart.invertX(point.x)));
      });
      chartBox.replaceChildren(chart.node);
      shownIndex = -1;
      setStatus('');
      if (steps.length) select(steps.length - 1);
    }
    reload.addEventListener('click', () => loadTrace().catch((error) => ctx.alive() && showError(error)));
    await loadTrace();
  }

  function viewNotFound() {
    setCrumbs([['sessions', '#/'], ['not found', null]]);
    $('main').replaceChildren(el('h1', null, 'Not found'), el('p', null, 'No such page. ', el('a', { href: '#/' }, 'All sessions')));
  }

  // ---- router ------------------------------------------------------------------------------------
  function parseRoute() {
    let hash = location.hash.replace(/^#/, '');
    if (!hash.startsWith('/')) hash = `/${hash}`;
    const q = hash.indexOf('?');
    const path = q >= 0 ? hash.slice(0, q) : hash;
    const params = new URLSearchParams(q >= 0 ? hash.slice(q + 1) : '');
    const parts = path
      .split('/')
      .filter(Boolean)
      .map((p) => {
        try {
          return decodeURIComponent(p);
        } catch (_) {
          return p;
        }
      });
    if (!parts.length) return { view: 'sessions', params };
    if (parts[0] === 's' && parts.length >= 2 && parts.length <= 3) {
      const sub = parts[2] || '';
      const views = { '': 'session', pairs: 'pairs', label: 'label', trace: 'trace' };
      if (hasOwn(views, sub)) return { view: views[sub], id: parts[1], params };
    }
    return { view: 'notfound', params };
  }

  function route() {
    const ctx = newView();
    const r = parseRoute();
    setStatus('');
    $('refresh-state').textContent = '';
    document.body.setAttribute('data-view', r.view);
    document.title = r.id ? `${r.id} · AR3L inspector` : 'AR3L inspector';
    let done;
    switch (r.view) {
      case 'sessions':
        done = viewSessions(ctx);
        break;
      case 'session':
        done = viewSession(ctx, r.id);
        break;
      case 'pairs':
        done = viewPairs(ctx, r.id, r.params);
        break;
      case 'label':
        done = viewLabel(ctx, r.id);
        break;
      case 'trace':
        done = viewTrace(ctx, r.id, r.params);
        break;
      default:
        done = Promise.resolve(viewNotFound());
    }
    Promise.resolve(done).catch((error) => {
      if (ctx.alive()) showError(error);
    });
  }

  // A stray rejection must not reach the console: it goes to the status line.
  window.addEventListener('unhandledrejection', (event) => {
    event.preventDefault();
    showError(event.reason);
  });
  window.addEventListener('hashchange', route);
  function init() {
    $('forget-token').addEventListener('click', () => {
      token = '';
      try {
        sessionStorage.removeItem(TOKEN_KEY);
      } catch (_) {
        // nothing stored
      }
      updateTokenButton();
      route();
    });
    updateTokenButton();
    route();
  }
  if (document.readyState === 'loading') document.addEventListener('DOMContentLoaded', init, { once: true });
  else init();
})();
