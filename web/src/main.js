// The FAME UI: connects to the server's WebSocket, builds the 3D view and the panels from the
// `hello` message, sends the operator's commands and draws every `state` frame.

import './style.css';
import { RobotView } from './scene.js';
import { TimePlot, ForcePlot, LatentView } from './charts.js';

const $ = (id) => document.getElementById(id);

/** What tests and the console can look at: `window.fame`. */
const fame = {
  hello: null, state: null, connected: false, control: false, frames: 0, replies: [], events: [], view: null,
  // Connections opened (1 + reconnects) and backlogs taken (`history` messages).
  connections: 0, histories: 0,
};
window.fame = fame;

let socket = null;
let nextId = 1;
const pending = new Map();

function connect() {
  // The control token comes with the page's URL (fame serve prints it); without it the server
  // lets this page watch but not drive.
  const token = new URLSearchParams(location.search).get('token');
  const query = token ? `?token=${encodeURIComponent(token)}` : '';
  const url = `${location.protocol === 'https:' ? 'wss' : 'ws'}://${location.host}/ws${query}`;
  socket = new WebSocket(url);
  socket.onopen = () => {
    fame.connections += 1;
    leastAgeMs = Infinity;
    fame.openedAtMs = performance.now();
    setConnected(true);
  };
  socket.onclose = () => {
    setConnected(false);
    setTimeout(connect, 1000); // the server restarted or the network blinked: try again
  };
  socket.onmessage = (m) => {
    const msg = JSON.parse(m.data);
    if (msg.type === 'state') onState(msg);
    else if (msg.type === 'history') onHistory(msg);
    else if (msg.type === 'hello') onHello(msg);
    else if (msg.type === 'ack' || msg.type === 'error') onReply(msg);
    else if (msg.type === 'event') onEvent(msg);
    else if (msg.type === 'access') onAccess(msg);
  };
}

/** Whether this page controls the robot or only watches (the server decides, by the token), and
 * who holds the one controlling seat. */
function onAccess(msg) {
  fame.control = msg.control;
  fame.viewer = msg.viewer;
  $('access').title = msg.why;
  showSeat(msg.holder);
  if (!msg.control) toast(msg.why, 'warning');
}

/** The header's access badge: control, another viewer controls (with Take over), or view only. */
function showSeat(holder) {
  fame.holder = holder;
  const mine = fame.control && holder === fame.viewer;
  $('access').textContent = !fame.control ? 'view only' : mine ? 'control' : `viewer ${holder ?? '–'} controls`;
  $('access').className = mine ? 'access control' : 'access';
  $('take-over').hidden = !fame.control || mine;
}

function setConnected(on) {
  fame.connected = on;
  showLag();
}

/** A page this far behind the server (ms) says so, in amber. */
const LAG_SHOWN_MS = 500;
/** The smallest age a frame had on arrival: the two clocks' offset plus the network's least
 * delay. A frame's age beyond it is how far behind this page shows the robot. */
let leastAgeMs = Infinity;

function measureLag(s) {
  if (s.wall_time_ms == null) return;
  const age = Date.now() - s.wall_time_ms;
  leastAgeMs = Math.min(leastAgeMs, age);
  fame.lagMs = age - leastAgeMs;
  fame.maxLagMs = Math.max(fame.maxLagMs ?? 0, fame.lagMs);
}

/** The connection badge: offline, live, or live but behind by the measured lag (amber). */
function showLag() {
  const badge = $('conn');
  const lag = fame.lagMs ?? 0;
  const behind = fame.connected && lag >= LAG_SHOWN_MS;
  badge.textContent = !fame.connected ? 'offline' : behind ? `live · ${(lag / 1000).toFixed(1)} s behind` : 'live';
  badge.className = `conn${fame.connected ? ' live' : ''}${behind ? ' lagging' : ''}`;
  badge.title = fame.connected
    ? `the newest frame shown is ${(lag / 1000).toFixed(2)} s older than the freshest this page has had`
    : 'not connected: retrying every second';
}

/** Sends a command; resolves with the server's reply (ack or error). */
function send(message) {
  if (!socket || socket.readyState !== WebSocket.OPEN) {
    toast('not connected', 'error');
    return Promise.resolve({ type: 'error', message: 'not connected' });
  }
  const id = nextId++;
  socket.send(JSON.stringify({ ...message, id }));
  return new Promise((resolve) => pending.set(id, resolve));
}

function onReply(msg) {
  fame.replies.push(msg);
  if (fame.replies.length > 100) fame.replies.shift();
  if (msg.type === 'error') toast(msg.message, 'error');
  for (const w of msg.warnings ?? []) toast(w, 'warning');
  const resolve = pending.get(msg.id);
  if (resolve) {
    pending.delete(msg.id);
    resolve(msg);
  }
}

function toast(text, kind) {
  const el = document.createElement('div');
  el.className = `toast ${kind}`;
  el.textContent = text;
  $('toasts').appendChild(el);
  setTimeout(() => el.remove(), kind === 'error' ? 6000 : kind === 'info' ? 15000 : 4000);
  return el;
}

// ---------------------------------------------------------------- hello: build the UI

let view = null;
let plots = null;
let latent = null;
let built = false;

/** How long the 3D view waits for the server's backlog before it is built anyway, ms. */
const VIEW_WAITS_FOR_HISTORY_MS = 500;
let viewPending = null;

function buildView(hello) {
  if (view) return;
  clearTimeout(viewPending);
  view = new RobotView($('scene'), hello, {
    handTarget: (hand, position) => send({ type: 'hand_target', hand: handName(hand), position }),
    force: (hand, force) => send({ type: 'force', hand: handName(hand), force }),
    meshMissing: (link) => toast(`the mesh of ${link} could not be loaded (3 retries): an orange box stands in for it`, 'warning'),
  });
  fame.view = view;
  if (fame.state) view.update(fame.state, showEstimate(fame.state));
}

function onHello(hello) {
  fame.hello = hello;
  if (built) return refreshControllers(hello); // a reconnect: keep the page, refresh the lists
  built = true;
  // The 3D view takes seconds to build on a slow machine (WebGL on a software renderer): the
  // panels come first, the server's backlog goes into them, then the view is built.
  viewPending = setTimeout(() => buildView(hello), VIEW_WAITS_FOR_HISTORY_MS);
  refreshControllers(hello);
  buildSimulationControls(hello);
  buildPoseControls(hello);
  buildForceControls(hello);
  buildProbe();
  const axes = (prefix) => [
    { label: `${prefix}x`, color: '#dc2626' }, { label: `${prefix}y`, color: '#16a34a' }, { label: `${prefix}z`, color: '#2563eb' },
  ];
  plots = {
    left: new ForcePlot($('plot-left'), 'Left'),
    right: new ForcePlot($('plot-right'), 'Right'),
    velocity: new TimePlot($('plot-velocity'), 'Pelvis velocity (m/s), pelvis frame: solid true, dashed HIM estimate', [
      ...axes('v'), ...axes('v̂').map((s) => ({ ...s, dash: [4, 3] })),
    ], 'm/s'),
    height: new TimePlot($('plot-height'), 'Base height (m); dashed = h_cmd', [
      { label: 'height', color: '#111827' }, { label: 'h_cmd', color: '#9333ea', dash: [5, 4] },
    ], 'm'),
  };
  latent = new LatentView($('latent-bars'), $('latent-heat'));
  fame.latent = latent;
  // Seconds of robot time the plots span now (tests: a late page's plots are full at once).
  fame.plotSpanS = () => {
    const t = plots.height.data[0];
    return t.length ? t[t.length - 1] - t[0] : 0;
  };
  // The largest step of robot time between two points of the plots (a gap after a pause).
  fame.plotGapS = () => {
    const t = plots.height.data[0];
    let gap = 0;
    for (let k = 1; k < t.length; k++) gap = Math.max(gap, t[k] - t[k - 1]);
    return gap;
  };
  $('force-mode').onchange = (e) => ['left', 'right'].forEach((h) => plots[h].setMode(e.target.value));
  buildViewerHabits();
  requestAnimationFrame(drawPanels);
}

// ---------------------------------------------------------------- viewer habits

/** The frames of the last 30 s, kept in the browser for the history slider. */
const HISTORY_S = 30;
const history = [];
/** The frame shown while scrubbing (null: live). */
let replay = null;

function keepFrame(s) {
  if (history.length && s.time_s < history[history.length - 1].time_s) history.length = 0; // a reset
  history.push(s);
  while (history.length && history[0].time_s < s.time_s - HISTORY_S) history.shift();
}

/** Shows the frame `back` seconds before the newest (0: live again). */
function scrubTo(back) {
  const newest = history[history.length - 1];
  if (!newest || back >= 0) {
    replay = null;
    $('timeline').value = 0;
    $('timeline-value').textContent = 'live';
    $('timeline-live').disabled = true;
    $('timeline-bar').classList.remove('replaying');
    if (fame.state) view?.update(fame.state, showEstimate(fame.state));
    return;
  }
  const t = newest.time_s + back;
  let frame = history[0];
  for (const f of history) if (f.time_s <= t) frame = f;
  replay = frame;
  $('timeline').value = back;
  $('timeline-value').textContent = `t = ${frame.time_s.toFixed(2)} s (${(frame.time_s - newest.time_s).toFixed(1)} s)`;
  $('timeline-live').disabled = false;
  $('timeline-bar').classList.add('replaying');
  view?.update(frame, showEstimate(frame));
}

function buildViewerHabits() {
  $('timeline').oninput = (e) => scrubTo(Number(e.target.value));
  $('timeline-live').onclick = () => scrubTo(0);
  for (const b of document.querySelectorAll('[data-camera]')) b.onclick = () => view?.cameraPreset(b.dataset.camera);
  for (const key of ['com', 'support', 'cop', 'capture']) {
    $(`show-${key}`).onchange = (e) => {
      if (!view) return;
      view.show[key] = e.target.checked;
      if (fame.state) view.update(replay ?? fame.state, showEstimate(replay ?? fame.state));
    };
  }
  const canvas = $('scene');
  // Ten read-outs a second at most (a ray against Unitree's meshes, 20k triangles a link, is not
  // free), the last position always read.
  let lastHover = 0;
  let pending = null;
  const hover = (e) => {
    lastHover = performance.now();
    pending = null;
    const tip = $('tooltip');
    const info = e.buttons || !view ? null : view.hoverInfo(e);
    tip.hidden = !info;
    if (info) {
      tip.textContent = info;
      Object.assign(tip.style, { left: `${e.clientX + 14}px`, top: `${e.clientY + 10}px` });
    }
  };
  canvas.addEventListener('pointermove', (e) => {
    const wait = 100 - (performance.now() - lastHover);
    if (wait <= 0) return hover(e);
    if (pending) clearTimeout(pending);
    pending = setTimeout(() => hover(e), wait);
  });
  canvas.addEventListener('pointerleave', () => {
    if (pending) clearTimeout(pending);
    pending = null;
    $('tooltip').hidden = true;
  });
  document.addEventListener('keydown', onKey);
}

const toggle = (id) => {
  const box = $(id);
  box.checked = !box.checked;
  box.dispatchEvent(new Event('change'));
};

/** MuJoCo-viewer habits (listed under ?). Keys typed into a field stay with the field. */
function onKey(e) {
  if (e.target.closest('input, select, textarea') || e.ctrlKey || e.metaKey || e.altKey) return;
  const simulation = fame.state?.robot === 'simulation';
  const actions = {
    ' ': () => simulation && send({ type: fame.state?.paused ? 'resume' : 'pause' }),
    ArrowRight: () => simulation && fame.state?.paused && send({ type: 'step', ticks: 1 }),
    ArrowLeft: () => scrubTo(Math.max(-HISTORY_S, Number($('timeline').value) - 1)),
    Backspace: () => simulation && send({ type: 'reset', preset: null, clear_forces: false }),
    1: () => view?.cameraPreset('front'),
    2: () => view?.cameraPreset('side'),
    3: () => view?.cameraPreset('top'),
    r: () => view?.cameraPreset('reset'),
    f: () => toggle('follow'),
    e: () => toggle('show-estimate'),
    l: () => scrubTo(0),
    b: () => ['show-com', 'show-support', 'show-cop', 'show-capture'].forEach(toggle),
    '?': () => ($('help').hidden = !$('help').hidden),
    Escape: () => ($('help').hidden = true),
  };
  const action = actions[e.key] ?? actions[e.key.toLowerCase()];
  if (!action) return;
  e.preventDefault();
  action();
  fame.lastKey = e.key;
}

function handName(i) {
  return i === 0 ? 'left' : 'right';
}

function refreshControllers(hello) {
  const select = $('controller');
  select.innerHTML = '';
  for (const c of hello.controllers) select.add(new Option(c, c, false, c === hello.controller));
  for (const s of hello.skipped_bundles ?? []) toast(`bundle skipped: ${s}`, 'warning');
}

function buildSimulationControls(hello) {
  $('controller').onchange = (e) => send({ type: 'controller', name: e.target.value });
  $('pause').onclick = () => send({ type: fame.state?.paused ? 'resume' : 'pause' });
  $('safety-start').onclick = () => send({ type: 'safety', action: 'start' });
  $('take-over').onclick = () => send({ type: 'take_over' });
  $('safety-damp').onclick = () => send({ type: 'safety', action: 'damp' });
  $('safety-rearm').onclick = () => send({ type: 'safety', action: 'rearm' });
  $('step').onclick = () => send({ type: 'step', ticks: 1 });
  $('speed').onchange = (e) => send({ type: 'speed', value: Number(e.target.value) });
  const presetSelect = $('reset-preset');
  for (const p of hello.presets) presetSelect.add(new Option(`${p.id}`, p.id));
  presetSelect.add(new Option('current pose', ''), 0);
  presetSelect.value = '';
  $('reset').onclick = () => send({
    type: 'reset', preset: presetSelect.value || null, clear_forces: $('reset-clear').checked,
  });
  const [hmin, hmax] = hello.limits.base_height_m;
  Object.assign($('height'), { min: hmin, max: hmax });
  $('height').oninput = (e) => {
    $('height-value').textContent = `${Number(e.target.value).toFixed(2)} m`;
    send({ type: 'base_height', value: Number(e.target.value) });
  };
  $('oracle').onchange = (e) => send({ type: 'oracle_forces', enabled: e.target.checked });
  $('auto-reset').onchange = (e) => send({ type: 'auto_reset', enabled: e.target.checked });
  const estimatorSelect = $('estimator');
  for (const name of hello.estimators ?? []) estimatorSelect.add(new Option(name, name));
  estimatorSelect.onchange = (e) => send({ type: 'estimator', name: e.target.value });
  $('push').onclick = () => send({ type: 'push', velocity: [0.5, 0, 0] });
  $('record').onclick = () => send({ type: 'record', enabled: !fame.state?.recording });
  $('drag-mode').onchange = (e) => view && (view.dragMode = e.target.value);
  $('debug-csv').onclick = () => {
    const csv = debuggerCsv();
    if (!csv) return toast('no frames with an explained estimate yet', 'warning');
    const link = Object.assign(document.createElement('a'), {
      href: URL.createObjectURL(new Blob([csv], { type: 'text/csv' })),
      download: `fame-estimator-${new Date().toISOString().replace(/[:.]/g, '-')}.csv`,
    });
    link.click();
    setTimeout(() => URL.revokeObjectURL(link.href), 10000);
  };
  fame.debuggerCsv = debuggerCsv;
  // Commands from the console (and tests): `await fame.send({type: 'pause'})` resolves with the reply.
  fame.send = send;
  fame.showLag = showLag;
  $('follow').onchange = (e) => view && (view.follow = e.target.checked);
  $('show-envelope').onchange = (e) => view && (view.envelope.visible = e.target.checked);
}

const jointSliders = [];

function buildPoseControls(hello) {
  for (const p of hello.presets) {
    const b = document.createElement('button');
    b.textContent = p.id;
    b.title = p.name;
    b.onclick = () => send({ type: 'preset', name: p.id });
    $('presets').appendChild(b);
  }
  for (const j of hello.upper_body) {
    const row = document.createElement('label');
    row.className = 'joint';
    const name = document.createElement('span');
    name.textContent = j.name.replace('_joint', '');
    const slider = Object.assign(document.createElement('input'), { type: 'range', min: j.lower, max: j.upper, step: 0.01 });
    const out = document.createElement('output');
    slider.oninput = () => {
      slider.dataset.editing = performance.now();
      out.textContent = Number(slider.value).toFixed(2);
      send({ type: 'joint', name: j.name, value: Number(slider.value) });
    };
    row.append(name, slider, out);
    $('joints').appendChild(row);
    jointSliders.push({ slider, out });
  }
}

const forceFields = [];

function buildForceControls(hello) {
  ['left', 'right'].forEach((hand, i) => {
    const row = document.createElement('div');
    row.className = 'row force';
    row.append(Object.assign(document.createElement('span'), { textContent: hand, className: `hand-${hand}` }));
    const fields = ['x', 'y', 'z'].map((axis) => {
      const input = Object.assign(document.createElement('input'), {
        type: 'number', step: 1, value: 0, title: `${hand} F${axis} (N)`,
        min: -hello.limits.force_n, max: hello.limits.force_n,
      });
      input.dataset.axis = axis;
      // Typed values stay until applied; otherwise the fields follow the applied force.
      input.oninput = () => (input.dataset.dirty = '1');
      row.append(input);
      return input;
    });
    const apply = Object.assign(document.createElement('button'), { textContent: 'Apply' });
    apply.id = `apply-force-${hand}`;
    apply.onclick = () => {
      fields.forEach((f) => delete f.dataset.dirty);
      send({ type: 'force', hand, force: fields.map((f) => Number(f.value) || 0) });
    };
    row.append(apply);
    $('force-inputs').appendChild(row);
    forceFields[i] = fields;
  });
  for (const b of document.querySelectorAll('[data-load]')) {
    b.onclick = () => send({ type: 'load', hands: b.dataset.load, mass_kg: Number($('mass').value) || 0 });
  }
  $('random-forces').onclick = () => send({ type: 'random_forces' });
  $('clear-forces').onclick = () => send({ type: 'clear_forces' });
}

/** When the running probe started, for its ETA. */
let probeStarted = null;

function buildProbe() {
  $('probe').onclick = async () => {
    const reply = await send({
      type: 'probe',
      hands: $('probe-hands').value,
      directions: Number($('probe-directions').value),
      max_force: Number($('probe-max').value),
    });
    if (reply.type === 'ack') probeStarted = performance.now();
  };
  $('probe-cancel').onclick = () => send({ type: 'probe_cancel' });
  $('probe-max').oninput = () => ($('probe-scale').textContent = `0 … ${$('probe-max').value} N`);
}

/** "the left hand", "both hands". */
function handsWords(hands) {
  return hands === 'both' ? 'both hands' : `the ${hands} hand`;
}

function onEvent(msg) {
  fame.events.push(msg);
  if (fame.events.length > 200) fame.events.shift();
  if (msg.event === 'probe_progress') {
    $('probe-progress').max = msg.total;
    $('probe-progress').value = msg.done;
    probeStarted ??= performance.now();
    const elapsed = (performance.now() - probeStarted) / 1000;
    const eta = msg.done > 0 ? (elapsed / msg.done) * (msg.total - msg.done) : null;
    $('probe-note').textContent = `probing… ${msg.done}/${msg.total} directions, ${elapsed.toFixed(0)} s`
      + (eta == null ? ' (the first direction sets the pace)' : `, about ${Math.ceil(eta)} s left`);
  } else if (msg.event === 'probe_result') {
    probeStarted = null;
    $('probe-progress').value = 0;
    fame.probe = msg;
    if (msg.falls_unloaded) {
      view?.showEnvelope({ ...msg, points: [] }, false);
      $('probe-note').textContent = `${msg.controller}: this pose falls with no load at all, so it has no envelope to find.`;
      $('legend-envelope').hidden = true;
    } else {
      view?.showEnvelope(msg, $('show-envelope').checked);
      const toppled = msg.points.filter((p) => p.toppled).map((p) => p.critical_n);
      const weakest = toppled.length ? `${Math.min(...toppled).toFixed(0)} N` : `none up to ${msg.max_force_n} N`;
      $('probe-note').textContent = `${msg.controller}, ${handsWords(msg.hands)}: smallest toppling force ${weakest}; `
        + `${toppled.length} of ${msg.points.length} directions toppled below ${msg.max_force_n} N (median ${median(msg.points.map((p) => p.critical_n)).toFixed(0)} N). `
        + 'The cloud rides with the hand: red topples easily, green stood the maximum.';
      $('legend-envelope').hidden = false;
      $('legend-envelope-range').textContent = `0 (red) … ${msg.max_force_n} N (green)`;
      $('probe-scale').textContent = `0 … ${msg.max_force_n} N`;
    }
  } else if (msg.event === 'probe_cancelled') {
    probeStarted = null;
    $('probe-progress').value = 0;
    $('probe-note').textContent = 'probe cancelled';
  } else if (msg.event === 'probe_failed') {
    toast(`probe failed: ${msg.message}`, 'error');
  } else if (msg.event === 'recording_saved') {
    const el = toast(`recording saved (${(msg.bytes / 1e6).toFixed(1)} MB): `, 'info');
    const link = Object.assign(document.createElement('a'), { href: msg.url, textContent: msg.file, download: '' });
    el.appendChild(link);
  } else if (msg.event === 'recording_failed') {
    toast(`recording failed: ${msg.message}`, 'error');
  } else if (msg.event === 'control') {
    const was = fame.holder === fame.viewer;
    showSeat(msg.holder);
    if (was && msg.holder !== fame.viewer && msg.holder != null) toast(`viewer ${msg.holder} took over control`, 'warning');
  } else if (msg.event === 'notice') {
    toast(msg.message, 'warning');
  }
}

function median(v) {
  const s = [...v].sort((a, b) => a - b);
  return s[Math.floor(s.length / 2)] ?? 0;
}

// ---------------------------------------------------------------- state frames

function onState(s) {
  fame.state = s;
  fame.frames += 1;
  measureLag(s);
  if (!plots) return;
  ingest(s);
  if (!replay) view?.update(s, showEstimate(s));
}

/** Estimates are drawn while the robot stands: after a fall they mean nothing. */
function showEstimate(s) {
  return $('show-estimate').checked && !s.fallen;
}

/** One frame into the history slider, the plots and the latent panel. After a fall the estimates
 * and the latent context stop (gaps in their lines, grey bars) until the robot stands again. */
function ingest(s, columns = 1) {
  keepFrame(s);
  const t = s.time_s;
  const none = [null, null, null];
  const standing = !s.fallen;
  s.hands.forEach((h, i) => plots[i ? 'right' : 'left'].push(
    t, h.force_true_n, standing ? h.force_estimated_n : none, standing ? h.force_encoder_n : none,
  ));
  plots.velocity.push(t, [...(s.base_velocity_true_mps ?? none), ...((standing && s.base_velocity_estimated_mps) || none)]);
  plots.height.push(t, [s.base_height_m, s.base_height_command_m]);
  latent.push(standing ? s.latent : null, columns);
}

/** The server's backlog (the last 30 s, decimated), sent when this page connects and after it
 * stopped reading for a while: the plots, the heat map and the history slider start full. */
function onHistory(msg) {
  fame.histories += 1;
  fame.historyAtMs = performance.now();
  if (!plots) return;
  if (!msg.frames.length) return buildView(fame.hello);
  history.length = 0;
  for (const p of Object.values(plots)) p.clear();
  latent.clear();
  const live = fame.state;
  for (const f of msg.frames) ingest(f, msg.every);
  // A live frame newer than the backlog's last goes back on top.
  if (live && live.time_s > msg.frames[msg.frames.length - 1].time_s) ingest(live);
  // The panels are full: now the 3D view (after this task, so that the plots draw first).
  if (!view) setTimeout(() => buildView(fame.hello), 0);
}

function drawPanels() {
  // The next frame is asked for first: one bad field must not freeze every panel for good.
  requestAnimationFrame(drawPanels);
  const s = fame.state;
  showLag();
  if (s) {
    const badge = $('status-badge');
    const fell = s.fallen ? `fell at ${s.standing_s.toFixed(1)} s: ${s.fall_reason ?? 'fallen'}` : null;
    badge.textContent = fell ?? `standing for ${s.standing_s.toFixed(1)} s`;
    badge.className = `badge ${s.fallen ? 'fallen' : 'standing'}`;
    document.body.classList.toggle('fallen', s.fallen);
    $('fall-note').hidden = !s.fallen;
    $('fall-note').textContent = fell
      ? `The robot ${fell}. ${s.auto_reset ? 'Auto-reset restarts it 2 s after the fall.' : 'Reset (Backspace) to stand it up again, or tick auto-reset.'}`
      : '';
    if (document.activeElement !== $('auto-reset')) $('auto-reset').checked = s.auto_reset;
    $('auto-reset').disabled = s.robot !== 'simulation';
    $('hud-time').textContent = `t = ${s.time_s.toFixed(2)} s${s.paused ? ' · paused' : ''} · ${s.speed}×`;
    $('hud-controller').textContent = s.controller + (s.blend_remaining_s > 0 ? ' (blending)' : '')
      + (s.oracle_forces ? ' · oracle forces' : ` · ${s.estimator} estimator`);
    if (document.activeElement !== $('estimator')) $('estimator').value = s.estimator;
    $('hud-latency').textContent = `compute ${(s.tick_compute_us / 1000).toFixed(2)} ms per tick`;
    $('hud-latency').title = 'Server time for the last control tick: controller, estimator and physics (the budget is 20 ms at 1×)';
    $('pause').textContent = s.paused ? 'Resume' : 'Pause';
    $('record').textContent = s.recording ? '■ Stop recording' : '● Record';
    $('record').classList.toggle('recording', Boolean(s.recording));
    $('step').disabled = !s.paused;
    if (document.activeElement !== $('controller')) $('controller').value = s.controller;
    $('force-errors').textContent = s.hands
      .map((h, i) => `${i ? 'R' : 'L'}: ${h.error_n == null ? 'no ground truth' : `|F̂−F| ${h.error_n.toFixed(2)} N`}, σmin ${(h.sigma_min_m * 100).toFixed(1)} cm${h.near_singular ? ' ⚠ near singular' : ''}`)
      .join('   ');
    showRobotKind(s);
    $('tilt').textContent = s.torso_tilt_deg == null ? '–' : `${s.torso_tilt_deg.toFixed(1)}°`;
    $('tick').textContent = `${(s.tick_compute_us / 1000).toFixed(2)} ms of a ${(s.loop_period_us / 1000).toFixed(1)} ms period`;
    $('foot-left').className = `foot ${s.feet?.[0].contact ? 'on' : ''}`;
    $('foot-right').className = `foot ${s.feet?.[1].contact ? 'on' : ''}`;
    $('latent-note').textContent = s.latent ? '8 values from the encoder; heat map: last 7 s' : `${s.controller} has no latent context (FAME bundles do)`;
    s.upper_body_target_rad.forEach((q, k) => {
      const j = jointSliders[k];
      const editing = performance.now() - Number(j.slider.dataset.editing ?? 0) < 500;
      if (j && !editing) {
        j.slider.value = q;
        j.out.textContent = q.toFixed(2);
      }
    });
    s.hands.forEach((h, i) => forceFields[i].forEach((f, a) => {
      if (h.force_true_n && !f.dataset.dirty && document.activeElement !== f) f.value = Math.round(h.force_true_n[a] * 10) / 10;
    }));
    showDebugger(s);
    $('probe').disabled = s.probe_running;
    $('probe-cancel').disabled = !s.probe_running;
    // A view-only page cannot drive: its controls are off (the title says how to get control).
    if (!fame.control) {
      for (const el of document.querySelectorAll('.drives input, .drives select, .drives button')) {
        el.disabled = true;
        el.title = 'view only: open the control URL that fame serve printed to drive';
      }
    }
    for (const p of Object.values(plots)) p.draw();
    latent.draw();
  }
}

// ---------------------------------------------------------------- estimator debugger

/** Per arm joint, why the chosen hand's estimate is what it is (the frame's `explain`). */
function showDebugger(s) {
  const hand = Number($('debug-hand').value);
  const x = s.hands[hand]?.explain;
  const body = $('debug-table').tBodies[0];
  if (!x) {
    body.innerHTML = '';
    $('debug-sum').textContent = '–';
    $('debug-trust').textContent = 'no explanation in this frame';
    return;
  }
  const f = (v, d = 2) => (v == null ? '–' : v.toFixed(d));
  const vec = (v) => v.map((c) => f(c, 1)).join(', ');
  while (body.rows.length > x.joints.length) body.deleteRow(-1);
  while (body.rows.length < x.joints.length) {
    const row = body.insertRow();
    for (let k = 0; k < 5; k++) row.insertCell();
  }
  const sizes = x.contribution_n.map((c) => Math.hypot(...c));
  const largest = sizes.indexOf(Math.max(...sizes));
  x.joints.forEach((name, k) => {
    const cells = body.rows[k].cells;
    cells[0].textContent = name.replace(/^(left|right)_/, '');
    cells[1].textContent = f(x.tau_measured_nm[k]);
    cells[2].textContent = f(x.tau_model_nm[k]);
    cells[3].textContent = f(x.residual_nm[k]);
    cells[4].textContent = vec(x.contribution_n[k]);
    body.rows[k].className = k === largest ? 'largest' : '';
  });
  const sum = [0, 1, 2].map((a) => x.contribution_n.reduce((acc, c) => acc + c[a], 0));
  $('debug-sum').textContent = vec(sum);
  $('debug-trust').textContent = `confidence ${f(x.confidence)} · arm speed ${f(x.arm_speed_radps)} rad/s`;
  $('debug-error').textContent = errorOverWindow(hand, 5);
}

/** RMS of the estimate's error per axis over the frames of the last `seconds` (simulation). */
function errorOverWindow(hand, seconds) {
  const newest = history[history.length - 1];
  if (!newest) return '';
  const frames = history.filter((h) => h.time_s >= newest.time_s - seconds && !h.fallen && h.hands[hand].force_true_n);
  if (!frames.length) return 'error: no ground truth in the last 5 s';
  const rms = [0, 1, 2].map((a) => Math.sqrt(frames.reduce((acc, h) => {
    const e = h.hands[hand].force_estimated_n[a] - h.hands[hand].force_true_n[a];
    return acc + e * e;
  }, 0) / frames.length));
  return `error over the last ${seconds} s (RMS, ${frames.length} frames): x ${rms[0].toFixed(2)} · y ${rms[1].toFixed(2)} · z ${rms[2].toFixed(2)} N`;
}

/** The frames kept (up to 30 s) as CSV: per hand the forces and, per arm joint, the debugger's figures. */
function debuggerCsv() {
  const first = history.find((h) => h.hands[0].explain);
  if (!first) return null;
  const cols = ['time_s', 'fallen'];
  ['left', 'right'].forEach((side, i) => {
    for (const kind of ['true', 'estimated', 'encoder']) for (const a of 'xyz') cols.push(`${side}_force_${kind}_${a}_n`);
    cols.push(`${side}_confidence`, `${side}_arm_speed_radps`);
    for (const j of first.hands[i].explain.joints) {
      cols.push(`${j}_tau_measured_nm`, `${j}_tau_model_nm`, `${j}_residual_nm`, ...[...'xyz'].map((a) => `${j}_share_${a}_n`));
    }
  });
  const rows = [cols.join(',')];
  for (const h of history) {
    if (!h.hands.every((hand) => hand.explain)) continue;
    const row = [h.time_s, h.fallen ? 1 : 0];
    h.hands.forEach((hand) => {
      row.push(...(hand.force_true_n ?? ['', '', '']), ...hand.force_estimated_n, ...hand.force_encoder_n);
      row.push(hand.explain.confidence, hand.explain.arm_speed_radps);
      hand.explain.joints.forEach((_, k) => row.push(hand.explain.tau_measured_nm[k], hand.explain.tau_model_nm[k],
        hand.explain.residual_nm[k], ...hand.explain.contribution_n[k]));
    });
    rows.push(row.join(','));
  }
  return rows.join('\n');
}

/** The safety supervisor's states in words. */
const SAFETY_WORDS = {
  waiting_for_state: "waiting for the robot's state",
  zero_torque: 'motors off (zero torque)',
  soft_move: 'moving softly to the default pose',
  hold: 'holding the default pose: ready to start',
  running: 'controller running',
  damping: 'damping: stopped (re-arm to continue)',
};

/** A real robot: the safety panel shows, the simulator's controls (forces, pushes, resets, pause,
 * oracle forces) are disabled, and the panels say there is no ground truth. */
function showRobotKind(s) {
  const real = s.robot !== 'simulation';
  $('safety-panel').hidden = !real;
  const engine = { rapier: 'rapier', mujoco: 'MuJoCo' }[fame.hello?.engine];
  $('simulation-title').textContent = real ? 'Controller' : engine ? `Simulation · ${engine}` : 'Simulation';
  for (const id of ['pause', 'step', 'speed', 'reset', 'reset-preset', 'reset-clear', 'oracle', 'push']) $(id).disabled = real || (id === 'step' && !s.paused);
  // Forces are applied by the simulator: on a real robot the whole panel is off.
  for (const el of document.querySelectorAll('#hand-forces-panel input, #hand-forces-panel button')) el.disabled = real;
  document.body.classList.toggle('no-truth', !s.ground_truth);
  if (!real || !s.safety) return;
  const f = s.safety;
  $('safety-state').textContent = SAFETY_WORDS[f.state] ?? f.state;
  $('safety-state').title = f.state;
  $('safety-state').className = `badge safety-${f.state}`;
  $('safety-detail').textContent = f.detail;
  $('safety-start').disabled = f.state !== 'hold';
  $('safety-rearm').disabled = f.state !== 'damping';
  const age = f.state_age_ms == null ? 'none yet' : `last ${f.state_age_ms.toFixed(1)} ms ago`;
  $('safety-link').textContent = `${f.states} states, ${f.crc_errors} bad CRC, ${age}`;
}

connect();
