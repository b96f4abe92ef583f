// Browser test of the viewer page, run by `cargo test --test viewer_browser` (which starts
// `primo run --view` and passes the environment below), or by hand:
//   PRIMO_URL=http://127.0.0.1:7420/ PRIMO_RECIPE=/tmp/copy.rhai node web/tests/viewer.spec.mjs
// Headless Chromium (Debian's /usr/bin/chromium, or CHROMIUM) driven by playwright-core: the page
// loads, the skeleton is drawn (pixels of a screenshot, not the DOM), frames stream and the panel's
// frame counter advances; with PRIMO_RECIPE (a copy of the recipe that the session watches) the
// recipe is edited and the panel must show the new generation and level, then a syntax error, then
// the error marked as fixed after a good reload. Screenshots go to PRIMO_OUT (default
// web/test-output).

import fs from 'node:fs';
import path from 'node:path';
import { Checks, launch, outDir, sleep, waitInPage } from './browser.mjs';

const url = process.env.PRIMO_URL ?? 'http://127.0.0.1:7420/';
const recipe = process.env.PRIMO_RECIPE;
const BONE = [0xe9, 0xd8, 0xa6]; // BONE_COLOR of viewer.js (flat, unlit)
const PANEL_WIDTH = 340;

const checks = new Checks();
const check = (name, ok, detail = '') => checks.check(name, ok, detail);
const { context, page, consoleErrors, userDataDir } = await launch('primo-chromium-', []);

/** Counts screenshot pixels of the 3-D area near the bone colour, and distinct colours, in the page. */
async function analyse(png) {
  return page.evaluate(async ({ b64, bone, panel }) => {
    const img = new Image();
    img.src = 'data:image/png;base64,' + b64;
    await img.decode();
    const c = document.createElement('canvas');
    c.width = img.width; c.height = img.height;
    const g = c.getContext('2d');
    g.drawImage(img, 0, 0);
    const w = img.width - panel;
    const d = g.getImageData(0, 0, w, img.height).data;
    let boneish = 0;
    const colours = new Set();
    for (let i = 0; i < d.length; i += 4) {
      const [r, gg, b] = [d[i], d[i + 1], d[i + 2]];
      if (Math.abs(r - bone[0]) < 14 && Math.abs(gg - bone[1]) < 14 && Math.abs(b - bone[2]) < 14) boneish++;
      colours.add((r >> 4) << 8 | (gg >> 4) << 4 | (b >> 4));
    }
    return { boneish, colours: colours.size, width: w, height: img.height };
  }, { b64: png.toString('base64'), bone: BONE, panel: PANEL_WIDTH });
}

const waitFor = (fn, arg, timeout, what) => waitInPage(page, fn, arg, timeout, what, 100);

try {
  // The server may still be starting.
  let loaded = false;
  for (let attempt = 0; attempt < 60 && !loaded; attempt++) {
    try { await page.goto(url, { waitUntil: 'load', timeout: 5000 }); loaded = true; } catch (e) { await sleep(500); }
  }
  check('page loads', loaded, url);
  const streaming = await waitFor(() => window.primoViewer?.framesReceived >= 10 && window.primoViewer?.framesRendered >= 2,
    null, 60000, 'frames');
  check('frames stream and are drawn', streaming,
    `received ${await page.evaluate(() => window.primoViewer?.framesReceived)}`);
  await sleep(300);
  const shot = await page.screenshot({ path: path.join(outDir, 'viewer.png') });
  const a = await analyse(shot);
  check('skeleton drawn (bone-coloured pixels in the 3-D area)', a.boneish >= 150, `${a.boneish} pixels`);
  check('3-D area is not blank', a.colours >= 12, `${a.colours} colour buckets`);
  const webgl = await page.evaluate(() => !!document.getElementById('canvas').getContext('webgl2') ||
    !!document.getElementById('canvas').getContext('webgl'));
  check('WebGL context', webgl);

  const count = async () => Number(await page.textContent('#frame-counter'));
  const c0 = await count();
  await sleep(1500);
  const c1 = await count();
  check('panel frame counter advances', c1 > c0, `${c0} -> ${c1}`);
  const levels = await page.$$eval('#constraints .level', (els) => els.map((e) => e.dataset.level));
  check('panel lists the constraints by level', levels.length >= 3, `levels ${levels.join(',')}`);
  const iters = await page.textContent('#iterations');
  check('panel shows iterations', /^\d+$/.test(iters.trim()), iters);

  if (recipe) {
    const original = fs.readFileSync(recipe, 'utf8');
    const gen0 = Number(await page.textContent('#generation'));
    // 1. A good edit: the balance constraint moves from level 3 to level 6.
    const edited = original.replace('priority: 3, margin', 'priority: 6, margin');
    check('recipe edit applies', edited !== original);
    fs.writeFileSync(recipe, edited);
    const reloaded = await waitFor((g) => Number(document.getElementById('generation').textContent) > g &&
      !!document.querySelector('#constraints .level[data-level="6"]'), gen0, 30000, 'the reload');
    check('panel shows the new generation and level after a reload', reloaded,
      `generation ${gen0} -> ${await page.textContent('#generation')}`);
    await page.screenshot({ path: path.join(outDir, 'viewer_reloaded.png') });
    // 2. A syntax error: the panel shows it, the session goes on with the last good recipe.
    const gen1 = Number(await page.textContent('#generation'));
    fs.writeFileSync(recipe, edited + '\nlet broken = ;\n');
    const errored = await waitFor(() => document.getElementById('recipe-error-box').className === 'error' &&
      document.getElementById('recipe-error').textContent.length > 10, null, 30000, 'the recipe error');
    const errorText = await page.textContent('#recipe-error');
    check('panel shows the recipe error', errored, errorText.split('\n')[0]);
    check('the error names the recipe file', errorText.includes(path.basename(recipe)));
    const c2 = await count();
    await sleep(800);
    check('frames go on after the error', (await count()) > c2);
    await page.screenshot({ path: path.join(outDir, 'viewer_error.png') });
    // 3. Fixed again: a new generation, and the error is shown as older than it.
    fs.writeFileSync(recipe, original);
    const fixed = await waitFor((g) => Number(document.getElementById('generation').textContent) > g &&
      document.getElementById('recipe-error-box').className === 'stale', gen1, 30000, 'the fixing reload');
    check('after a good reload the error is marked as fixed', fixed);
  }
  check('no errors in the page console', consoleErrors.length === 0, consoleErrors.slice(0, 3).join(' | '));
} catch (e) {
  check('test ran to the end', false, String(e));
} finally {
  await context.close();
  fs.rmSync(userDataDir, { recursive: true, force: true });
}
console.log(`viewer browser test: ${checks.passed} passed, ${checks.failed} failed`);
process.exit(checks.failed === 0 ? 0 : 1);
