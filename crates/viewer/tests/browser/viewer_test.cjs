#!/usr/bin/env node
// End-to-end browser test of the viewer page (docs/viewer.md), driven by playwright-core and a
// system Chromium (software WebGL through SwiftShader).
//
//   node viewer_test.cjs <URL> <QUERY> [--shot <png>]
//
// Env: CLIPGRASP_PLAYWRIGHT (path of playwright-core, default 'playwright-core'),
//      CLIPGRASP_CHROMIUM (browser binary, default /usr/bin/chromium),
//      CLIPGRASP_BROWSER_TIMEOUT_MS (per wait, default 60000).
// Prints one JSON summary line on stdout; exits 0 on success, 1 with a one-line reason on stderr.
'use strict';

const args = process.argv.slice(2);
const positional = [];
let shot = null;
for (let i = 0; i < args.length; i++) {
  if (args[i] === '--shot') shot = args[++i];
  else positional.push(args[i]);
}
const [URL_, QUERY] = positional;
if (!URL_ || !QUERY) {
  process.stderr.write('usage: node viewer_test.cjs <URL> <QUERY> [--shot <png>]\n');
  process.exit(2);
}
const WAIT = Number(process.env.CLIPGRASP_BROWSER_TIMEOUT_MS) || 60000;
const summary = { ok: false, url: URL_, query: QUERY, steps_ms: {} };
const consoleErrors = [], consoleWarnings = [], pageErrors = [], badResponses = [], failedRequests = [];
let browser = null;

function finish(code, reason) {
  summary.console_errors = consoleErrors;
  summary.console_warnings = consoleWarnings.length;
  summary.page_errors = pageErrors;
  summary.bad_responses = badResponses;
  summary.failed_requests = failedRequests;
  if (reason) summary.reason = reason;
  process.stdout.write(JSON.stringify(summary) + '\n');
  if (reason) process.stderr.write(`viewer_test: ${reason}\n`);
  const close = browser ? browser.close().catch(() => {}) : Promise.resolve();
  const hard = setTimeout(() => process.exit(code), 10000);
  close.then(() => { clearTimeout(hard); process.exit(code); });
}
class Fail extends Error {}
const fail = (msg) => { throw new Fail(msg); };
// a wall-clock guard for the whole test: never hang CI
const guard = setTimeout(() => finish(1, `timed out after ${Math.round(12 * WAIT / 1000)} s in total`), 12 * WAIT);

async function main() {
  let playwright;
  try {
    playwright = require(process.env.CLIPGRASP_PLAYWRIGHT || 'playwright-core');
  } catch (e) {
    fail(`cannot load playwright-core (${process.env.CLIPGRASP_PLAYWRIGHT || 'playwright-core'}): ${e.message.split('\n')[0]}; source .ci/browser-setup.sh`);
  }
  const t0 = Date.now();
  let tStep = t0;
  const step = (name) => { const now = Date.now(); summary.steps_ms[name] = now - tStep; tStep = now; };

  browser = await playwright.chromium.launch({
    executablePath: process.env.CLIPGRASP_CHROMIUM || '/usr/bin/chromium',
    headless: true,
    args: ['--no-sandbox', '--enable-unsafe-swiftshader', '--use-angle=swiftshader', '--ignore-gpu-blocklist',
           '--disable-dev-shm-usage', '--no-first-run', '--no-default-browser-check', '--disable-extensions'],
  });
  summary.browser = browser.version();
  const context = await browser.newContext({ viewport: { width: 1100, height: 760 }, deviceScaleFactor: 1 });
  const page = await context.newPage();
  page.setDefaultTimeout(WAIT);

  // expected failures (the grasp may answer 422 "no pick ..."); Chromium logs each >= 400
  // response as a console error "Failed to load resource: ... status of N"
  const allowed = new Set();
  page.on('console', (m) => {
    const text = m.text();
    if (m.type() === 'error') {
      const st = /Failed to load resource: the server responded with a status of (\d+)/.exec(text);
      if (st && allowed.has(Number(st[1]))) return;
      consoleErrors.push(text.slice(0, 300));
    } else if (m.type() === 'warning') {
      consoleWarnings.push(text.slice(0, 300));
    }
  });
  page.on('pageerror', (e) => pageErrors.push(String(e && e.message || e).slice(0, 300)));
  page.on('requestfailed', (r) => failedRequests.push(`${r.method()} ${r.url()}: ${r.failure() && r.failure().errorText}`));
  page.on('response', (r) => {
    if (r.status() >= 400) {
      const path = new URL(r.url()).pathname;
      badResponses.push({ path, status: r.status(), allowed: allowed.has(r.status()) && path === '/api/grasp' });
    }
  });
  const state = () => page.evaluate(() => {
    const s = window.viewer && window.viewer.state;
    if (!s) return null;
    const { scene, ...rest } = s;
    return rest;
  });
  const waitFor = async (what, fn, arg) => {
    try {
      await page.waitForFunction(fn, arg, { timeout: WAIT, polling: 100 });
    } catch (e) {
      const s = await state().catch(() => null);
      const status = await page.textContent('#status').catch(() => '?');
      fail(`waiting for ${what}: ${e.message.split('\n')[0]}; status "${status}"; state ${JSON.stringify(s)}`);
    }
  };
  // pixels of a canvas, copied into a fresh 2D canvas (avoids readback warnings), kept in the page
  const snap = (id, name) => page.evaluate(([id, name]) => {
    const src = document.getElementById(id);
    const c = document.createElement('canvas');
    c.width = src.width; c.height = src.height;
    const x = c.getContext('2d', { willReadFrequently: true });
    x.drawImage(src, 0, 0);
    const d = x.getImageData(0, 0, c.width, c.height).data;
    (window.__snaps = window.__snaps || {})[name] = { w: c.width, h: c.height, d };
    let opaque = 0, nonBlack = 0;
    for (let i = 0; i < d.length; i += 4) {
      if (d[i + 3] > 0) opaque++;
      if (d[i] + d[i + 1] + d[i + 2] > 30) nonBlack++;
    }
    return { w: c.width, h: c.height, opaque, nonBlack };
  }, [id, name]);
  const diff = (a, b) => page.evaluate(([a, b]) => {
    const A = window.__snaps[a], B = window.__snaps[b];
    if (A.w !== B.w || A.h !== B.h) return 1;
    let n = 0;
    for (let i = 0; i < A.d.length; i += 4) {
      if (Math.max(Math.abs(A.d[i] - B.d[i]), Math.abs(A.d[i + 1] - B.d[i + 1]), Math.abs(A.d[i + 2] - B.d[i + 2])) > 8) n++;
    }
    return n / (A.w * A.h);
  }, [a, b]);

  // 1. load; the scene and the first full frame
  const resp = await page.goto(URL_, { waitUntil: 'load', timeout: WAIT });
  if (!resp || !resp.ok()) fail(`GET ${URL_}: ${resp ? resp.status() : 'no response'}`);
  await waitFor('the page to be ready', () => window.viewer && window.viewer.state.ready && document.body.dataset.ready === '1');
  step('ready');
  const plain = await snap('image', 'plain');
  if (plain.nonBlack === 0) fail('the first frame is all black');
  const s0 = await state();
  summary.image_size = [plain.w, plain.h];
  const features = await page.evaluate(() => window.viewer.state.scene.features);
  if (!features) fail('the run has no feature field: the query cannot be tested');

  // 2. the query: points, box, overlay
  await page.fill('#query', QUERY);
  await page.press('#query', 'Enter');
  await waitFor('the query overlay', (f0) => {
    const s = window.viewer.state;
    return !s.busy && s.lastOverlay && s.lastKind === 'full' && s.fullFrames > f0 && s.pointsDrawn > 0 && s.boxDrawn;
  }, s0.fullFrames);
  step('query');
  const s1 = await state();
  summary.points = s1.pointsDrawn;
  summary.status_after_query = await page.textContent('#status');
  await snap('image', 'overlay');
  summary.overlay_changed = await diff('plain', 'overlay');
  if (!(summary.overlay_changed > 0)) fail('the image rendered with the query equals the plain one');
  const glPix = await snap('gl', 'gl');
  summary.gl_pixels = glPix.opaque;
  if (glPix.opaque === 0) fail('the WebGL overlay canvas is fully transparent after the query');
  summary.colorbar = [await page.textContent('#cbmin'), await page.textContent('#cbmax')];
  if (summary.colorbar.some((t) => !Number.isFinite(Number(t)))) fail(`colour bar labels not numbers: ${summary.colorbar}`);

  // 3. orbit: drag ~150 px, then a new full frame that differs
  const box = await page.locator('#gl').boundingBox();
  const cx = box.x + box.width / 2, cy = box.y + box.height / 2;
  const before = await state();
  await page.mouse.move(cx, cy);
  await page.mouse.down();
  for (let i = 1; i <= 10; i++) {
    await page.mouse.move(cx + 15 * i, cy + 3 * i);
    await page.waitForTimeout(40);
  }
  await page.mouse.up();
  await waitFor('a full frame after the drag', (f0) => {
    const s = window.viewer.state;
    return s.fullFrames > f0 && s.lastKind === 'full' && s.lastOverlay;
  }, before.fullFrames);
  // the last full frame may still be followed by a newer pose's: let it settle
  await page.waitForTimeout(300);
  await waitFor('the render after the drag to settle', () => window.viewer.state.lastKind === 'full');
  step('orbit');
  const s2 = await state();
  summary.frames_during_drag = s2.frames - before.frames;
  summary.renders_during_drag = s2.renders - before.renders;
  summary.dropped = s2.dropped;
  await snap('image', 'orbit');
  summary.orbit_changed = await diff('overlay', 'orbit');
  if (!(summary.orbit_changed > 0)) fail('the view did not change after a 150 px drag');
  const glOrbit = await snap('gl', 'gl_orbit');
  summary.gl_orbit_changed = await diff('gl', 'gl_orbit');
  if (glOrbit.opaque === 0) fail('the WebGL overlay vanished after the drag');

  // 4. the grasp: gripper drawn, or a clear error in #status
  allowed.add(422);
  const e0 = s2.errors;
  await page.click('#grasp');
  await waitFor('the grasp answer', (e0) => {
    const s = window.viewer.state;
    return !s.busy && (s.gripperDrawn || s.errors > e0);
  }, e0);
  step('grasp');
  const s3 = await state();
  summary.grasp_status = (await page.textContent('#status')).trim();
  if (s3.gripperDrawn) {
    summary.grasp = 'drawn';
  } else {
    summary.grasp = 'error';
    if (!/no (feasible )?pick|grasp/i.test(summary.grasp_status)) fail(`the grasp failed without a clear message: "${summary.grasp_status}"`);
    const bad = badResponses.filter((r) => r.path === '/api/grasp' && r.status !== 422);
    if (bad.length) fail(`the grasp answered ${bad[0].status}, not 422`);
  }
  allowed.delete(422);
  if (shot) {
    await page.screenshot({ path: shot, fullPage: true });
    summary.shot = shot;
  }

  // 5. history: an entry; clicking it re-renders with the query
  const hist = await page.$$eval('#history li', (lis) => lis.map((li) => li.textContent));
  summary.history = hist;
  if (hist.length < 1) fail('no history entry after the query');
  if (!hist.some((t) => t.includes(QUERY))) fail(`no history entry names "${QUERY}": ${JSON.stringify(hist)}`);
  const s4 = await state();
  await page.click('#history li >> nth=0');
  await waitFor('the history entry to re-render', (f0) => {
    const s = window.viewer.state;
    return s.fullFrames > f0 && s.lastOverlay && s.pointsDrawn > 0;
  }, s4.fullFrames);
  step('history');
  if ((await page.inputValue('#query')) !== QUERY) fail('clicking the history entry did not restore its query');

  // 6. a training view resets the camera
  const views = await page.$$eval('#view option', (o) => o.length);
  summary.views = views;
  if (views > 1) {
    const s5 = await state();
    await page.selectOption('#view', '1');
    await waitFor('a full frame of training view 1', (f0) => window.viewer.state.fullFrames > f0 && window.viewer.state.lastKind === 'full', s5.fullFrames);
    step('view');
  }

  // 7. no console errors, page errors, failed requests
  const s6 = await state();
  summary.frames = s6.frames;
  summary.full_frames = s6.fullFrames;
  summary.renders = s6.renders;
  summary.total_ms = Date.now() - t0;
  if (pageErrors.length) fail(`page error: ${pageErrors[0]}`);
  if (consoleErrors.length) fail(`console error: ${consoleErrors[0]}`);
  if (failedRequests.length) fail(`request failed: ${failedRequests[0]}`);
  const unexpected = badResponses.filter((r) => !r.allowed);
  if (unexpected.length) fail(`${unexpected[0].path} answered ${unexpected[0].status}`);
  summary.ok = true;
}

main().then(() => { clearTimeout(guard); finish(0); }, (e) => {
  clearTimeout(guard);
  finish(1, e instanceof Fail ? e.message : `unexpected: ${(e && e.stack || String(e)).split('\n').slice(0, 2).join(' ')}`);
});
