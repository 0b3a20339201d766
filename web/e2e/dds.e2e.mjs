// The UI on the real-robot path in a real headless Chromium: `fame serve --robot dds` driving
// `fame virtual-h12` (tests/dds.rs starts both inside a network namespace of its own). It checks
// the "Real robot" panel and its safety sequence, that the simulator's controls are disabled and
// the truth panels say there is none, that Start hands the robot to the controller and it stands,
// and that E-stop puts it to damping.
//   FAME_URL=http://127.0.0.1:8090/?token=... node web/e2e/dds.e2e.mjs

import { chromium } from 'playwright-core';
import { mkdirSync } from 'node:fs';
import { join } from 'node:path';

const url = process.env.FAME_URL;
const artifacts = process.env.FAME_ARTIFACTS ?? 'e2e-artifacts';
mkdirSync(artifacts, { recursive: true });
const check = (name, ok, detail) => {
  console.log(`${ok ? 'ok  ' : 'FAIL'} ${name}: ${JSON.stringify(detail)}`);
  if (!ok) process.exitCode = 1;
};

const browser = await chromium.launch({
  executablePath: process.env.CHROMIUM ?? '/usr/bin/chromium',
  headless: true,
  args: ['--no-sandbox', '--disable-gpu', '--use-gl=angle', '--use-angle=swiftshader', '--enable-unsafe-swiftshader',
    '--disable-background-networking', '--disable-component-update', '--disable-sync', '--no-first-run', '--disable-quic'],
});
try {
  const page = await browser.newPage({ viewport: { width: 1400, height: 900 } });
  const errors = [];
  page.on('pageerror', (e) => errors.push(String(e)));
  await page.goto(url);
  const until = async (predicate, timeout = 10000) => {
    try {
      await page.waitForFunction(predicate, null, { timeout, polling: 50 });
      return true;
    } catch {
      return false;
    }
  };
  await until(() => window.fame?.state && window.fame.frames > 5, 20000);
  const state = () => page.evaluate(() => window.fame.state);

  // 1. The panel shows and reaches hold; the simulator's controls are off; no truth.
  const panelShown = await until(() => !document.getElementById('safety-panel').hidden);
  const held = await until(() => document.getElementById('safety-state').title === 'hold' && document.getElementById('safety-state').textContent.startsWith('holding'), 15000);
  const s = await state();
  const disabled = await page.evaluate(() => [
    ...['pause', 'reset', 'push', 'oracle'].map((id) => document.getElementById(id).disabled),
    [...document.querySelectorAll('#hand-forces-panel button')].every((b) => b.disabled),
  ]);
  const noTruth = await page.evaluate(() => document.getElementById('force-errors').textContent);
  check('real robot panel reaches hold', panelShown && held, { robot: s.robot, safety: s.safety?.state });
  check('simulator controls disabled', disabled.every(Boolean), disabled);
  check('no ground truth shown', !s.ground_truth && s.hands[0].force_true_n === null && noTruth.includes('no ground truth'), noTruth);
  const startEnabled = await page.evaluate(() => !document.getElementById('safety-start').disabled);

  // 2. Start: running, and the virtual robot stands under the controller for 3 s.
  await page.click('#safety-start');
  const running = await until(() => window.fame.state.safety?.state === 'running', 10000);
  await page.waitForTimeout(3000);
  const after = await state();
  check('start runs the controller', startEnabled && running, { safety: after.safety?.state, controller: after.controller });
  check('the virtual robot stands', after.base_height_m > 0.9 && after.torso_tilt_deg < 10 && !after.fallen, {
    height: after.base_height_m, tilt: after.torso_tilt_deg,
  });
  await page.screenshot({ path: join(artifacts, 'dds.png') });

  // 3. E-stop: damping, latched, and re-arm offered.
  // A loaded machine (two cores, Chromium rendering in software beside the robot) can hold the
  // page's frames back for seconds: the wait is generous, and what the page saw is printed
  // (connection, frames, the server's reply to the e-stop) so a failure says where it stopped.
  const framesBefore = await page.evaluate(() => window.fame.frames);
  await page.click('#safety-damp');
  const clicked = Date.now();
  const damped = await until(() => window.fame.state.safety?.state === 'damping', 10000);
  const shownAfterMs = Date.now() - clicked;
  const rearm = await page.evaluate(() => !document.getElementById('safety-rearm').disabled);
  const seen = await page.evaluate((before) => ({
    safety: window.fame.state.safety?.state,
    reason: window.fame.state.safety?.detail ?? '',
    connected: window.fame.connected,
    frames_since: window.fame.frames - before,
    last_reply: window.fame.replies.at(-1) ?? null,
  }), framesBefore);
  check('e-stop damps', damped && rearm && seen.reason.includes('e-stop'), { ...seen, shown_after_ms: shownAfterMs });
  check('no page errors', errors.length === 0, errors);
} finally {
  await browser.close();
}
