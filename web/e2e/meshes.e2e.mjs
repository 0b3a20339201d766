// Unitree's meshes in headless Chromium, one of them made to fail: its download is reset every
// time (as a flaky network does), the page retries it three times, then draws an orange stand-in
// and says so; every other mesh is drawn. Run by tests/ui_e2e.rs against `fame serve --meshes`;
// standalone: FAME_URL=http://127.0.0.1:8080 node web/e2e/meshes.e2e.mjs

import { launchChromium } from './browser.mjs';

const url = process.env.FAME_URL ?? 'http://127.0.0.1:8080';
const broken = process.env.FAME_BROKEN_MESH ?? 'right_shoulder_yaw_link.STL';
const browser = await launchChromium();
let ok = false;
try {
  const page = await browser.newPage({ viewport: { width: 900, height: 700 } });
  let attempts = 0;
  await page.route(`**/meshes/${broken}`, (route) => {
    attempts += 1;
    return route.abort('connectionreset');
  });
  await page.goto(url);
  await page.waitForFunction(() => window.fame?.view && window.fame.view.meshFailures.length > 0, null, { timeout: 60000 });
  const result = await page.evaluate(() => {
    const v = window.fame.view;
    const meshes = window.fame.hello.bodies.flatMap((b) => b.visuals).filter((x) => x.shape === 'mesh').length;
    return { failures: v.meshFailures, loaded: v.meshesLoaded, meshes, toasts: [...document.querySelectorAll('.toast')].map((t) => t.textContent) };
  });
  await page.waitForFunction((n) => window.fame.view.meshesLoaded >= n - 1, result.meshes, { timeout: 60000 });
  result.loaded = await page.evaluate(() => window.fame.view.meshesLoaded);
  result.attempts = attempts;
  ok = result.failures.length === 1 && result.failures[0] === 'right_shoulder_yaw_link' && attempts === 4
    && result.loaded === result.meshes - 1 && result.toasts.some((t) => t.includes('right_shoulder_yaw_link') && t.includes('stands in'));
  console.log(`${ok ? 'ok  ' : 'FAIL'} a mesh that will not load is retried, then stood in for and named: ${JSON.stringify(result)}`);
} catch (e) {
  console.log(`FAIL ran to the end: ${e?.stack ?? e}`);
} finally {
  await browser.close();
}
process.exit(ok ? 0 : 1);
