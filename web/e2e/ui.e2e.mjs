// End-to-end test of the UI in a real headless Chromium (Debian's, driven by playwright-core).
// Run by tests/ui_e2e.rs against a live `fame serve`; standalone:
//   FAME_URL=http://127.0.0.1:8080 node web/e2e/ui.e2e.mjs
// It loads the page, checks the robot is drawn (and keeps a screenshot), drags the left hand's
// gizmo and sees the arm's joints move in the streamed state, sets a force and sees the estimate
// converge to it, switches controller, resets to a preset, sees a clamped value's warning, probes
// the envelope (the cloud follows the hand), checks the balance overlay, the legends and
// read-outs, the keyboard, the history slider, and a fall with auto-reset.

import { launchChromium } from './browser.mjs';
import { mkdirSync, writeFileSync } from 'node:fs';
import { join } from 'node:path';

const url = process.env.FAME_URL ?? 'http://127.0.0.1:8080';
const artifacts = process.env.FAME_ARTIFACTS ?? 'e2e-artifacts';
const switchTo = process.env.FAME_SWITCH_TO; // a second controller to switch to, if any
mkdirSync(artifacts, { recursive: true });

const results = [];
const check = (name, ok, detail) => {
  results.push({ name, ok, detail });
  console.log(`${ok ? 'ok  ' : 'FAIL'} ${name}: ${JSON.stringify(detail)}`);
};

const browser = await launchChromium();
let failed = false;
try {
  const page = await browser.newPage({ viewport: { width: 1400, height: 900 } });
  const consoleErrors = [];
  page.on('console', (m) => m.type() === 'error' && consoleErrors.push(m.text()));
  page.on('pageerror', (e) => consoleErrors.push(String(e)));
  await page.goto(url);
  await page.waitForFunction(() => window.fame?.view && window.fame.state && window.fame.frames > 10, null, { timeout: 20000 });
  const state = () => page.evaluate(() => window.fame.state);
  const waitState = async (predicate, arg, timeout = 8000) => {
    try {
      await page.waitForFunction(predicate, arg, { timeout, polling: 50 });
      return true;
    } catch {
      return false;
    }
  };
  /** Drags a hand's sphere in `steps` moves of (dx, dy) px each, `pause` ms apart. */
  const dragHand = async (hand, dx, dy, steps, pause) => {
    const at = await page.evaluate((h) => window.fame.view.handScreenPosition(h), hand);
    await page.mouse.move(at.x, at.y);
    await page.mouse.down();
    for (let k = 1; k <= steps; k++) {
      await page.mouse.move(at.x + dx * k, at.y + dy * k);
      await page.waitForTimeout(pause);
    }
    await page.mouse.up();
    return at;
  };
  await page.waitForTimeout(500);

  // 1. The robot is drawn: the canvas has many pixels that are neither sky nor floor.
  const drawn = await page.evaluate(() => {
    const src = document.getElementById('scene');
    const c = document.createElement('canvas');
    c.width = src.width;
    c.height = src.height;
    const ctx = c.getContext('2d');
    ctx.drawImage(src, 0, 0);
    const { data } = ctx.getImageData(0, 0, c.width, c.height);
    let robot = 0;
    let lit = 0;
    for (let i = 0; i < data.length; i += 4) {
      const [r, g, b] = [data[i], data[i + 1], data[i + 2]];
      if (r + g + b > 0) lit++;
      // The robot's greys are darker than the sky (#eef1f5) and the floor (#d9dde3 and its grid).
      if (r < 150 && g < 150 && b < 160) robot++;
    }
    return { pixels: data.length / 4, lit, robot };
  });
  await page.screenshot({ path: join(artifacts, 'ui.png') });
  check('robot drawn', drawn.lit > 0.9 * drawn.pixels && drawn.robot > 0.01 * drawn.pixels, drawn);
  // The simulation panel names the physics engine the server runs (FAME_ENGINE: as the UI writes it).
  const title = await page.textContent('#simulation-title');
  check('engine named', !process.env.FAME_ENGINE || title.includes(process.env.FAME_ENGINE), { title });

  // 2. Drag the left hand's gizmo up and forward: the left arm's joints move in the stream.
  const before = await state();
  const leftArm = (s) => s.q_rad.slice(13, 20);
  await dragHand(0, -4, -9, 10, 40);
  const moved = await waitState(
    (q0) => window.fame.state.q_rad.slice(13, 20).some((q, i) => Math.abs(q - q0[i]) > 0.1),
    leftArm(before),
  );
  const after = await state();
  const change = Math.max(...leftArm(after).map((q, i) => Math.abs(q - leftArm(before)[i])));
  check('drag moves the left arm', moved, { max_joint_change_rad: change, hand_from: before.hands[0].point_m, hand_to: after.hands[0].point_m });
  await page.screenshot({ path: join(artifacts, 'ui-dragged.png') });

  // 3. A force typed in: the true force is applied and the estimate converges to it.
  const inputs = page.locator('#force-inputs .force').first().locator('input');
  for (const [i, v] of [[0, '10'], [1, '0'], [2, '-20']]) {
    await inputs.nth(i).fill(v);
  }
  await page.click('#apply-force-left');
  const converged = await waitState(() => {
    const h = window.fame.state.hands[0];
    return Math.abs(h.force_true_n[2] + 20) < 1e-3 && Math.abs(h.force_true_n[0] - 10) < 1e-3 && h.error_n < 2.0;
  });
  const h = (await state()).hands[0];
  check('estimate converges to the set force', converged, { truth: h.force_true_n, estimate: h.force_estimated_n, error_n: h.error_n });
  await page.screenshot({ path: join(artifacts, 'ui-force.png') });

  // 3a. The estimator debugger: per arm joint the measured and model torques, the residual and
  // its share of the estimate; the shares sum to the estimate; the window saves as CSV.
  {
    const debug = await page.evaluate(() => {
      const s = window.fame.state;
      const x = s.hands[0].explain;
      const sum = [0, 1, 2].map((a) => x.contribution_n.reduce((acc, c) => acc + c[a], 0));
      return {
        rows: document.querySelectorAll('#debug-table tbody tr').length,
        joints: x.joints.length,
        sum_gap_n: Math.hypot(...sum.map((v, a) => v - s.hands[0].force_estimated_n[a])),
        residual_gap_nm: Math.max(...x.residual_nm.map((r, k) => Math.abs(x.tau_model_nm[k] - x.tau_measured_nm[k] - r))),
        shown_sum: document.getElementById('debug-sum').textContent,
        trust: document.getElementById('debug-trust').textContent,
        error: document.getElementById('debug-error').textContent,
      };
    });
    const [download] = await Promise.all([page.waitForEvent('download'), page.click('#debug-csv')]);
    const { readFileSync } = await import('node:fs');
    const file = join(artifacts, 'estimator.csv');
    await download.saveAs(file);
    const lines = readFileSync(file, 'utf8').trim().split('\n');
    debug.csv_rows = lines.length - 1;
    debug.csv_columns = lines[0].split(',').length;
    debug.csv_consistent = lines.every((l) => l.split(',').length === debug.csv_columns);
    await page.screenshot({ path: join(artifacts, 'ui-debugger.png') });
    // The residual is low-passed (0.01 s): standing still it stays within the sensor noise of the model less the measurement.
    check('estimator debugger explains the estimate', debug.rows === 7 && debug.joints === 7 && debug.sum_gap_n < 0.01
      && debug.residual_gap_nm < 1.0 && /confidence/.test(debug.trust) && /RMS/.test(debug.error)
      && debug.csv_rows > 100 && debug.csv_columns === 2 + 2 * (9 + 2 + 7 * 6) && debug.csv_consistent, debug);
  }

  // 3b. Pull a force out of the left hand ("Drag: force"): a force appears on that hand.
  await page.click('#clear-forces');
  await page.selectOption('#drag-mode', 'force');
  await dragHand(0, 3, 8, 8, 30);
  const pulled = await waitState(() => {
    const f = window.fame.state.hands[0].force_true_n;
    return Math.hypot(...f) > 5 && window.fame.state.hands[1].force_true_n.every((v) => v === 0);
  });
  check('drag pulls a force out of the hand', pulled, { force: (await state()).hands[0].force_true_n });
  await page.selectOption('#drag-mode', 'pose');
  await page.click('#clear-forces');

  // 4. Switch controller (to the second one offered, if any) and back.
  const options = await page.$$eval('#controller option', (o) => o.map((x) => x.value));
  const target = switchTo ?? options.find((o) => o !== 'com_balance');
  if (target) {
    // From a fresh start at the nominal pose (the arm was dragged above), as the latent check
    // below loads a hand.
    await page.selectOption('#reset-preset', 'nominal');
    await page.check('#reset-clear');
    await page.click('#reset');
    await waitState(() => window.fame.state.time_s < 1.0);
    await page.selectOption('#controller', target);
    const switched = await waitState((name) => window.fame.state.controller === name, target);
    await page.waitForTimeout(300);
    const latent = (await state()).latent;
    check('switch controller', switched, { to: target, latent });
    // 4b. The latent panel follows a load: z_t (from the low-passed force estimate) and its bars
    // move when 25 N pulls the left hand down. z scatters from frame to frame (the estimate does,
    // on a swaying robot), so 50 frames are averaged before and after, and the shift of the
    // means must clear twice its standard error (tests/latent.rs makes the strict 3-sigma check).
    const bars = () => page.evaluate(() => document.getElementById('latent-bars').toDataURL());
    const sampleLatent = async () => {
      const rows = [];
      let raw = 0;
      let filtered = 0;
      for (let k = 0; k < 50; k++) {
        const s = await state();
        rows.push(s.latent);
        const h = s.hands[0];
        raw += Math.hypot(...h.force_estimated_n.map((v, i) => v - h.force_true_n[i])) / 50;
        filtered += Math.hypot(...h.force_encoder_n.map((v, i) => v - h.force_true_n[i])) / 50;
        await page.waitForTimeout(60);
      }
      const mean = rows[0].map((_, i) => rows.reduce((a, r) => a + r[i], 0) / rows.length);
      const scatter = Math.sqrt(rows.reduce((a, r) => a + r.reduce((b, v, i) => b + (v - mean[i]) ** 2, 0), 0) / rows.length);
      return { mean, se: scatter / Math.sqrt(rows.length), raw_error_n: raw, encoder_error_n: filtered };
    };
    await page.waitForTimeout(1000);
    const z0 = await sampleLatent();
    const bars0 = await bars();
    for (const [i, v] of [[0, '0'], [1, '0'], [2, '-25']]) {
      await inputs.nth(i).fill(v);
    }
    await page.click('#apply-force-left');
    const loaded = await waitState(() => Math.abs(window.fame.state.hands[0].force_true_n[2] + 25) < 1e-3);
    await page.waitForTimeout(1500);
    const z1 = await sampleLatent();
    const shift = Math.hypot(...z0.mean.map((v, i) => v - z1.mean[i]));
    const error = Math.hypot(z0.se, z1.se);
    const redrawn = (await bars()) !== bars0;
    const standing = !(await state()).fallen;
    check('latent panel follows a load', loaded && standing && redrawn && shift > 2 * error, { shift, standard_error: error, redrawn, standing });
    // The default (dynamic) estimate feeds the encoder unfiltered and stays near the truth.
    check('dynamic estimate near the truth', z1.raw_error_n < 5 && z1.encoder_error_n === z1.raw_error_n
      && (await state()).estimator === 'dynamic', { raw_error_n: z1.raw_error_n, encoder_error_n: z1.encoder_error_n });
    await page.screenshot({ path: join(artifacts, 'ui-latent.png') });
    // 4c. The estimator menu: the paper's quasi-static estimate, which the encoder then sees
    // through its 0.3 s low-pass. On the still robot (the distilled FAME stands without sway) it is
    // as near the truth as the dynamic one; where they part, under motion, tests/estimator_dynamic.rs
    // measures it.
    await page.selectOption('#estimator', 'quasi_static');
    const quasiOn = await waitState(() => window.fame.state.estimator === 'quasi_static'
      && Math.abs(window.fame.state.encoder_force_filter_s - 0.3) < 1e-6);
    const hud = await page.textContent('#hud-controller');
    await page.waitForTimeout(1000);
    const zq = await sampleLatent();
    check('estimator menu switches to quasi_static', quasiOn && hud.includes('quasi_static estimator')
      && zq.raw_error_n < 5 && zq.encoder_error_n < 5 && zq.encoder_error_n !== zq.raw_error_n,
    { hud, quasi_raw_error_n: zq.raw_error_n, quasi_encoder_error_n: zq.encoder_error_n, dynamic_raw_error_n: z1.raw_error_n });
    await page.selectOption('#estimator', 'dynamic');
    check('estimator menu switches back', await waitState(() => window.fame.state.estimator === 'dynamic'), {});
    await page.click('#clear-forces');
    await page.selectOption('#controller', 'com_balance');
    check('switch back', await waitState(() => window.fame.state.controller === 'com_balance'), {});
  } else {
    check('switch controller', false, { options, why: 'only one controller offered' });
  }

  // 4d. The force-aware controller holds the "hold" demo (5 kg in both hands at C1), which the
  // hand-written com_balance drops within a few seconds, and stays up while the left hand is dragged.
  if (options.includes('force_balance')) {
    await page.selectOption('#reset-preset', 'C1');
    await page.check('#reset-clear');
    await page.click('#reset');
    await waitState(() => window.fame.state.time_s < 1.0);
    await page.selectOption('#controller', 'force_balance');
    const onForceBalance = await waitState(() => window.fame.state.controller === 'force_balance');
    await page.fill('#mass', '5');
    await page.click('[data-load="both"]');
    const held = await waitState(() => window.fame.state.hands.every((h) => Math.abs(h.force_true_n[2] + 5 * 9.81) < 0.1));
    const t0 = (await state()).time_s;
    await waitState((t) => window.fame.state.time_s > t + 8, t0, 30000);
    const s8 = await state();
    // The demo as a newcomer sees it: C1, 5 kg in both hands, true vs estimated forces and the
    // balance overlay on screen.
    await page.screenshot({ path: join(artifacts, 'ui-c1-5kg.png') });
    await page.selectOption('#drag-mode', 'pose');
    await dragHand(0, 4, -4, 8, 30);
    await page.waitForTimeout(2000);
    const sDrag = await state();
    check('force_balance holds 5 kg in both hands', onForceBalance && held && !s8.fallen && !sDrag.fallen
      && s8.time_s > t0 + 8 && Math.abs(s8.base_height_m - s8.base_height_command_m) < 0.03,
    { held, fallen_after_8_s: s8.fallen, fallen_after_drag: sDrag.fallen, base_height_m: s8.base_height_m, h_cmd: s8.base_height_command_m });
    await page.click('#clear-forces');
    await page.selectOption('#controller', 'com_balance');
    await waitState(() => window.fame.state.controller === 'com_balance');
  } else {
    check('force_balance offered', false, { options });
  }

  // 4e. The shipped FAME holds the demo's loads as a user applies them: 5 kg in both hands at C1,
  // then 5 kg in the left hand at C5 (the harder of its two: C5 raises the left arm forward), 30 s each.
  if (options.includes('fame')) {
    const holds = async (preset, hand) => {
      await page.selectOption('#controller', 'fame');
      await waitState(() => window.fame.state.controller === 'fame');
      await page.selectOption('#reset-preset', preset);
      await page.check('#reset-clear');
      await page.click('#reset');
      const wasReset = await waitState(() => window.fame.state.time_s < 1.0, undefined, 20000);
      // Loaded about 1 s after the reset, while it still settles: the FAME shipped before 2026-12-22,
      // evening, dropped C1's load applied 0.7-1.2 s after a reset (results/demo_onset_sweep.sh).
      await waitState(() => window.fame.state.time_s > 0.9);
      await page.fill('#mass', '5');
      await page.click(`[data-load="${hand}"]`);
      const loaded = [hand === 'left' || hand === 'both', hand === 'right' || hand === 'both'];
      const applied = await waitState((want) => window.fame.state.hands.every((h, k) =>
        Math.abs(h.force_true_n[2] + (want[k] ? 5 * 9.81 : 0)) < 0.1), loaded);
      const t0 = (await state()).time_s;
      await waitState((t) => window.fame.state.fallen || window.fame.state.time_s > t + 30, t0, 60000);
      const s30 = await state();
      await page.click('#clear-forces');
      return { wasReset, applied, t0_s: t0, time_s: s30.time_s, fallen: s30.fallen, controller: s30.controller, base_height_m: s30.base_height_m };
    };
    const c1 = await holds('C1', 'both');
    const c5 = await holds('C5', 'left');
    check('fame holds 5 kg 30 s at C1 and C5', [c1, c5].every((r) => r.wasReset && r.applied && !r.fallen && r.controller === 'fame'
      && r.time_s > r.t0_s + 30 && r.base_height_m > 0.6), { c1, c5 });
    await page.selectOption('#controller', 'com_balance');
    await waitState(() => window.fame.state.controller === 'com_balance');
  } else {
    check('fame offered', false, { options });
  }

  // 5. Reset to C3: time restarts near 0 and the arm targets are C3's.
  const c3 = await page.evaluate(() => window.fame.hello.presets.find((p) => p.id === 'C3').q);
  await page.selectOption('#reset-preset', 'C3');
  await page.check('#reset-clear');
  await page.click('#reset');
  const reset = await waitState(
    (q) => window.fame.state.time_s < 1.0 && window.fame.state.upper_body_target_rad.every((v, i) => Math.abs(v - q[i]) < 1e-4)
      && window.fame.state.hands.every((x) => x.force_true_n.every((f) => f === 0)),
    c3,
    20000,
  );
  const s5 = await state();
  check('reset to C3', reset, { time_s: s5.time_s, fallen: s5.fallen });

  // 6. An out-of-range value is clamped and the warning is shown.
  await page.fill('#mass', '50');
  await page.click('[data-load="left"]');
  const warned = await waitState(() => [...document.querySelectorAll('.toast')].some((t) => t.textContent.includes('clamped')));
  check('clamped value warns', warned, { toasts: await page.$$eval('.toast', (t) => t.map((x) => x.textContent)) });
  await page.click('#clear-forces');
  // Standing again in C3 (15 kg on one hand may have felled it) for the probe.
  await page.click('#reset');
  await waitState(() => !window.fame.state.fallen && window.fame.state.time_s < 1.0);

  // 6b. A small envelope probe from the panel: progress, then a point cloud at the hand.
  await page.fill('#probe-directions', '2');
  await page.fill('#probe-max', '40');
  await page.click('#probe');
  const probed = await waitState(() => window.fame.events.some((e) => e.event === 'probe_result'), null, 120000);
  const cloud = await page.evaluate(() => window.fame.view.envelope.children[0]?.geometry.attributes.position.count ?? 0);
  check('envelope probe draws a cloud', probed && cloud === 2, {
    points: cloud,
    progress: await page.evaluate(() => window.fame.events.filter((e) => e.event === 'probe_progress').length),
    note: await page.textContent('#probe-note'),
  });

  await page.screenshot({ path: join(artifacts, 'ui-probe.png') });

  // 6c. The cloud rides with the hand: drag the left hand and the cloud's origin follows it.
  {
    await dragHand(0, -5, -6, 8, 30);
    await page.waitForTimeout(1500);
    const follow = await page.evaluate(() => {
      const cloud = window.fame.view.envelopeClouds[0];
      const p = window.fame.view.lastFrame.hands[0].point_m;
      return { cloud: cloud.position.toArray(), hand: p, gap: Math.hypot(...p.map((v, i) => v - cloud.position.getComponent(i))) };
    });
    const start = await page.evaluate(() => window.fame.probe.hand_points_m[0]);
    const moved = Math.hypot(...start.map((v, i) => v - follow.hand[i]));
    check('probe cloud follows the hand', follow.gap < 1e-3 && moved > 0.02, { ...follow, hand_moved_m: moved });
  }

  // 6d. The balance overlay: COM, support polygon and centre of pressure drawn where the frame
  // says, and moving with the robot after a push.
  {
    await page.selectOption('#reset-preset', 'nominal');
    await page.check('#reset-clear');
    await page.click('#reset');
    await waitState(() => window.fame.state.time_s > 1.0 && !window.fame.state.fallen);
    const overlay = () => page.evaluate(() => {
      const b = window.fame.view.balance;
      const s = window.fame.view.lastFrame.balance;
      return {
        com: b.com.position.toArray(), com_frame: s.com_m, ground: b.comGround.position.toArray(),
        corners: s.support_polygon_m.length, cop: s.cop_m, margin: s.com_margin_m,
        visible: b.com.visible && b.polygon.visible && b.cop.visible,
      };
    });
    const before = await overlay();
    await page.click('#push');
    await page.waitForTimeout(400);
    const after = await overlay();
    const drift = Math.hypot(after.ground[0] - before.ground[0], after.ground[1] - before.ground[1]);
    const drawnAtFrame = Math.hypot(...after.com.map((v, i) => v - after.com_frame[i])) < 1e-6;
    check('COM and support polygon drawn and moving with the robot', before.visible && before.corners >= 4
      && before.margin > 0 && Boolean(before.cop) && drawnAtFrame && drift > 0.005, { before, after, drift });
  }

  // 6e. Legend and read-outs: the scene's legend, the plots' legends with values under the
  // cursor, and a hover read-out of a hand's forces.
  {
    const legend = await page.$$eval('#legend > div', (d) => d.length);
    const plotLegends = await page.$$eval('.u-legend', (l) => l.length);
    const plot = await page.$('#plot-left .u-over');
    await plot.scrollIntoViewIfNeeded(); // the panel scrolls: the plot must be on screen to hover it
    const box = await plot.boundingBox();
    // The legend reads the series under the cursor; new data every frame can clear the read-out
    // until the pointer moves again, so it moves a little until the values show (1 s at most).
    const readOut = () => page.$$eval('#plot-left .u-legend .u-value', (v) => v.map((x) => x.textContent));
    let values = [];
    for (let k = 0; k < 10; k++) {
      await page.mouse.move(box.x + box.width * (0.7 + 0.02 * k), box.y + box.height / 2);
      await page.waitForTimeout(100);
      values = await readOut();
      if (values.filter((v) => v !== '–').length >= 4) break;
    }
    const hand = await page.evaluate(() => window.fame.view.handScreenPosition(1));
    await page.mouse.move(hand.x, hand.y);
    await page.waitForTimeout(200);
    const tip = await page.evaluate(() => ({ hidden: document.getElementById('tooltip').hidden, text: document.getElementById('tooltip').textContent }));
    check('legend and read-outs', legend >= 9 && plotLegends >= 4 && values.filter((v) => v !== '–').length >= 4
      && !tip.hidden && tip.text.includes('true force'), { legend, plotLegends, values, tip });
    await page.mouse.move(5, 5);
  }

  // 6f. Keyboard shortcuts: ? shows the help, Space pauses and resumes, 3 looks from the top.
  {
    await page.mouse.click(600, 300); // focus the page, not a field
    await page.keyboard.press('?');
    const help = await page.evaluate(() => !document.getElementById('help').hidden);
    await page.keyboard.press('Escape');
    await page.keyboard.press(' ');
    const paused = await waitState(() => window.fame.state.paused);
    await page.keyboard.press(' ');
    const resumed = await waitState(() => !window.fame.state.paused);
    await page.keyboard.press('3');
    const top = await page.evaluate(() => window.fame.view.camera.position.z - window.fame.view.controls.target.z);
    await page.keyboard.press('r');
    check('keyboard shortcuts', help && paused && resumed && top > 2.5, { help, paused, resumed, camera_above_target_m: top });
  }

  // 6g. The history: drag the slider 2 s back and the view shows that frame; live again after.
  {
    await page.waitForTimeout(2500);
    await page.evaluate(() => {
      const t = document.getElementById('timeline');
      t.value = -2;
      t.dispatchEvent(new Event('input'));
    });
    const back = await page.evaluate(() => window.fame.state.time_s - window.fame.view.lastFrame.time_s);
    await page.waitForTimeout(300);
    const stillBack = await page.evaluate(() => window.fame.state.time_s - window.fame.view.lastFrame.time_s);
    await page.click('#timeline-live');
    await page.waitForTimeout(200);
    const live = await page.evaluate(() => window.fame.state.time_s - window.fame.view.lastFrame.time_s);
    check('history scrub', back > 1.8 && stillBack > back && live < 0.1, { back, stillBack, live });
  }

  // 6h. A fall is said plainly, the estimate panels are marked, and auto-reset stands it up again
  // with the forces kept.
  {
    const push = async (hand) => {
      const fields = await page.$$(`#force-inputs .row:nth-child(${hand === 'left' ? 1 : 2}) input`);
      await fields[0].fill('150');
      await page.click(`#apply-force-${hand}`);
    };
    await push('left');
    await push('right');
    const fell = await waitState(() => window.fame.state.fallen, null, 15000);
    await page.waitForTimeout(300);
    // After a fall the estimates mean nothing: no estimate arrows in the 3D view, grey latent bars.
    const downView = await page.evaluate(() => ({
      arrows: window.fame.view.hands.filter((h) => h.estimate.visible).length,
      latent: window.fame.latent.latest,
    }));
    check('after a fall no estimate arrows or latent', fell && downView.arrows === 0 && downView.latent === null, downView);
    const badge = await page.textContent('#status-badge');
    const marked = await page.evaluate(() => document.body.classList.contains('fallen')
      && getComputedStyle(document.querySelector('section.estimates .stale-note')).display !== 'none');
    const fellAt = (await state()).time_s;
    await page.check('#auto-reset');
    const restarted = await waitState((t) => !window.fame.state.fallen && window.fame.state.time_s < t
      && window.fame.state.hands.every((h) => h.force_true_n[0] === 150), fellAt, 15000);
    await page.uncheck('#auto-reset');
    check('fall said plainly, auto-reset', fell && restarted && marked
      && /^fell at \d+\.\d s: (torso tilted past 60°|pelvis below|a body other than the feet)/.test(badge), { badge, marked, restarted });
    await page.click('#clear-forces');
    await page.selectOption('#reset-preset', 'nominal');
    await page.click('#reset');
    await waitState(() => !window.fame.state.fallen && window.fame.state.time_s < 1.0);
  }

  // 6i. A page that joins late has full plots within a second of connecting (the server's 30 s
  // backlog), and a page frozen for 10 s (a background tab) resumes on the same connection with no
  // gap in its plots.
  {
    await waitState(() => window.fame.state.time_s > 11 && !window.fame.state.fallen, null, 20000);
    const late = await browser.newPage({ viewport: { width: 1000, height: 700 } });
    late.on('pageerror', (e) => consoleErrors.push(`late page: ${e}`));
    const t0 = Date.now();
    await late.goto(url.split('?')[0]);
    await late.waitForFunction(() => window.fame?.plotSpanS && window.fame.histories > 0, null, { timeout: 10000, polling: 20 });
    const joined = await late.evaluate(() => ({
      ms_after_connecting: window.fame.historyAtMs - window.fame.openedAtMs, span_s: window.fame.plotSpanS(),
    }));
    joined.ms_after_load_started = Date.now() - t0;
    check('a late page starts with full plots', joined.ms_after_connecting < 1000 && joined.span_s >= 9, joined);
    const cdp = await late.context().newCDPSession(late);
    const before = await late.evaluate(() => ({ connections: window.fame.connections, time_s: window.fame.state.time_s }));
    await cdp.send('Page.setWebLifecycleState', { state: 'frozen' });
    await new Promise((resolve) => setTimeout(resolve, 10000));
    await cdp.send('Page.setWebLifecycleState', { state: 'active' });
    await late.waitForTimeout(2000);
    const after = await late.evaluate(() => ({
      connections: window.fame.connections, connected: window.fame.connected, histories: window.fame.histories,
      time_s: window.fame.state.time_s, gap_s: window.fame.plotGapS(), span_s: window.fame.plotSpanS(),
      max_lag_ms: window.fame.maxLagMs, lag_ms: window.fame.lagMs, badge: document.getElementById('conn').textContent,
    }));
    check('a page frozen 10 s resumes without a gap', after.connections === before.connections && after.connected
      && after.time_s - before.time_s > 10 && after.gap_s < 0.5 && after.span_s >= 9, { before, after });
    // The badge is honest: it says what the page measured (how much later than the freshest frame
    // it shows the robot), "live" under half a second, "N s behind" in amber beyond.
    const badge = await late.evaluate(() => {
      window.fame.showLag();
      const el = document.getElementById('conn');
      return { lag_ms: window.fame.lagMs, max_lag_ms: window.fame.maxLagMs, text: el.textContent, amber: el.classList.contains('lagging') };
    });
    const behind = badge.lag_ms >= 500;
    check('the live badge says how far behind', Number.isFinite(badge.lag_ms) && badge.max_lag_ms >= badge.lag_ms
      && behind === badge.amber && (behind ? /^live · \d+\.\d s behind$/.test(badge.text) : badge.text === 'live'), badge);
    await late.close();
  }

  // 7. Record a second of the session to a Rerun file and get the download link.
  await page.click('#record');
  const recording = await waitState(() => Boolean(window.fame.state.recording));
  await page.waitForTimeout(1000);
  await page.click('#record');
  const saved = await waitState(() => window.fame.events.some((e) => e.event === 'recording_saved'));
  const link = await page.$eval('.toast a', (a) => a.href).catch(() => null);
  check('record button saves a .rrd', recording && saved && Boolean(link), { link });

  // 8. Access: this page (opened with the control token) controls; the same page without the
  // token only watches, says so, and its commands are refused.
  const viewer = await browser.newPage();
  const plain = new URL(url);
  plain.searchParams.delete('token');
  await viewer.goto(plain.toString());
  const watching = await viewer.waitForFunction(() => window.fame.state && window.fame.hello && !window.fame.control, null, { timeout: 20000 })
    .then(() => true, () => false);
  await viewer.waitForTimeout(300);
  // Its controls are off, the view's own are not; a command sent anyway is refused with the reason.
  const controls = await viewer.evaluate(() => ({
    off: ['clear-forces', 'pause', 'reset', 'controller', 'probe', 'height'].filter((id) => document.getElementById(id).disabled),
    on: ['timeline', 'show-estimate', 'force-mode', 'debug-csv'].filter((id) => !document.getElementById(id).disabled),
  }));
  const refused = controls.off.length === 6 && controls.on.length === 4 && await viewer.evaluate(async () => {
    const r = await window.fame.send({ type: 'clear_forces' });
    return r.type === 'error' && r.message.includes('read-only');
  });
  check('control needs the token', (await page.textContent('#access')) === 'control' && watching && refused
    && (await viewer.textContent('#access')) === 'view only', { watching, refused, controls });
  await viewer.close();

  check('no page errors', consoleErrors.length === 0, consoleErrors);
  await page.screenshot({ path: join(artifacts, 'ui-final.png') });
} catch (e) {
  check('ran to the end', false, String(e?.stack ?? e));
} finally {
  await browser.close();
  failed = results.some((r) => !r.ok);
  writeFileSync(join(artifacts, 'results.json'), JSON.stringify(results, null, 2));
}
process.exit(failed ? 1 : 0);
