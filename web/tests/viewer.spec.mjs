// Browser test of the viewer page, run by `cargo test --test viewer_browser` (which starts
// `primo run --view` and passes the environment below), or by hand:
//   PRIMO_URL=http://127.0.0.1:7420/ PRIMO_RECIPE=/tmp/copy.rhai node web/tests/viewer.spec.mjs
// Headless Chromium (Debian's /usr/bin/chromium, or CHROMIUM) driven by playwright-core: the page
// loads, the body is drawn as volumes (pixels of a screenshot, not the DOM: body-coloured pixels, and
// a solid block of them where the trunk projects, wider than any stick), frames stream and the panel's
// frame counter advances; with PRIMO_RECIPE (a copy of the recipe that the session watches) the
// recipe is edited and the panel must show the new generation and level, then a syntax error, then
// the error marked as fixed after a good reload. Screenshots go to PRIMO_OUT (default
// web/test-output).

import fs from 'node:fs';
import path from 'node:path';
import { Checks, launch, outDir, sleep, waitInPage } from './browser.mjs';

const url = process.env.PRIMO_URL ?? 'http://127.0.0.1:7420/';
const recipe = process.env.PRIMO_RECIPE;
const PANEL_WIDTH = 340;
/** The trunk block is square, 2 * half + 1 pixels on a side, at least this wide: a stick figure's
 *  bones (6 to 7 pixels wide at the default framing) cannot fill it. */
const MIN_BLOCK_HALF_PX = 5;

const checks = new Checks();
const check = (name, ok, detail = '') => checks.check(name, ok, detail);
const { context, page, consoleErrors, userDataDir } = await launch('primo-chromium-', []);

/**
 * Reads the screenshot in the page: pixels of the body colour in the 3-D area, distinct colours, and
 * for each block (a centre and a half side, pixels) the share of its pixels of the body colour. The
 * body is lit, so its pixels are shades of its colour: a pixel counts when its hue is within 14
 * degrees of the body colour's, with a clay-like saturation and not in shadow (the levels' orange
 * and vermillion are far more saturated, the background and grid grey-blue).
 */
async function analyse(png, blocks) {
  return page.evaluate(async ({ b64, panel, blocks }) => {
    const img = new Image();
    img.src = 'data:image/png;base64,' + b64;
    await img.decode();
    const c = document.createElement('canvas');
    c.width = img.width; c.height = img.height;
    const g = c.getContext('2d');
    g.drawImage(img, 0, 0);
    const w = img.width - panel;
    const d = g.getImageData(0, 0, w, img.height).data;
    const hsv = (r, gg, b) => {
      const max = Math.max(r, gg, b); const min = Math.min(r, gg, b); const delta = max - min;
      let h = 0;
      if (delta > 0) {
        if (max === r) h = 60 * (((gg - b) / delta) % 6);
        else if (max === gg) h = 60 * ((b - r) / delta + 2);
        else h = 60 * ((r - gg) / delta + 4);
      }
      return [(h + 360) % 360, max === 0 ? 0 : delta / max, max / 255];
    };
    const c0 = window.primoViewer.bodyColor;
    const [bodyHue] = hsv(c0 >> 16 & 255, c0 >> 8 & 255, c0 & 255);
    const isBody = (i) => {
      const [h, s, v] = hsv(d[i], d[i + 1], d[i + 2]);
      const dh = Math.min(Math.abs(h - bodyHue), 360 - Math.abs(h - bodyHue));
      return dh < 14 && s > 0.12 && s < 0.62 && v > 0.3;
    };
    let bodyPixels = 0;
    const colours = new Set();
    for (let i = 0; i < d.length; i += 4) {
      if (isBody(i)) bodyPixels++;
      colours.add((d[i] >> 4) << 8 | (d[i + 1] >> 4) << 4 | (d[i + 2] >> 4));
    }
    const shares = blocks.map(({ centre, half }) => {
      let inBlock = 0; let pixels = 0;
      const [cx, cy] = [Math.round(centre[0]), Math.round(centre[1])];
      for (let y = cy - half; y <= cy + half; y++) {
        for (let x = cx - half; x <= cx + half; x++) {
          if (x < 0 || y < 0 || x >= w || y >= img.height) continue;
          pixels++;
          if (isBody(4 * (y * w + x))) inBlock++;
        }
      }
      return { share: pixels ? inBlock / pixels : 0, pixels };
    });
    return { bodyPixels, colours: colours.size, shares };
  }, { b64: png.toString('base64'), panel: PANEL_WIDTH, blocks });
}

/** The thickest bones of the drawn frame (the trunk; those within 10 % of the thickest, of nonzero
 *  length: a root's bone of length zero is a ball): each one's middle on screen and radius in pixels. */
async function trunkOnScreen() {
  return page.evaluate(() => {
    const v = window.primoViewer;
    const f = v.drawnFrame;
    const joints = v.scene.joints;
    const at = (i) => [0, 1, 2].map((k) => f.joints_m[3 * i + k]);
    const bones = joints.map((j, i) => i).filter((i) => joints[i].parent !== null &&
      Math.hypot(...at(i).map((x, k) => x - at(joints[i].parent)[k])) > 1e-3);
    const thickest = Math.max(...bones.map((i) => joints[i].radius_m));
    return bones.filter((i) => joints[i].radius_m >= 0.9 * thickest).map((i) => {
      const [a, b] = [at(joints[i].parent), at(i)];
      const mid = a.map((x, k) => (x + b[k]) / 2);
      const centre = v.project(mid);
      // The radius on screen: the longest projection of one radius across the bone, over the world
      // axes made perpendicular to it (one of them lies nearly in the screen's plane).
      const axis = b.map((x, k) => x - a[k]);
      const n2 = axis[0] ** 2 + axis[1] ** 2 + axis[2] ** 2;
      let px = 0;
      for (const e of [[1, 0, 0], [0, 1, 0], [0, 0, 1]]) {
        const dot = e[0] * axis[0] + e[1] * axis[1] + e[2] * axis[2];
        const p = e.map((x, k) => x - dot / n2 * axis[k]);
        const len = Math.hypot(...p);
        if (!(len > 1e-6)) continue;
        const q = v.project(mid.map((x, k) => x + joints[i].radius_m * p[k] / len));
        px = Math.max(px, Math.hypot(q[0] - centre[0], q[1] - centre[1]));
      }
      return { name: joints[i].name, radius_m: joints[i].radius_m, centre, radius_px: px };
    });
  });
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
  const trunk = await trunkOnScreen();
  // Each block's side is 0.8 of its bone's radius on screen, well inside it. The clarinet and the
  // markers drawn over the body may hide part of one block, so the best of the trunk's blocks counts.
  const blocks = trunk.map((t) => ({ centre: t.centre, half: Math.max(MIN_BLOCK_HALF_PX, Math.floor(0.4 * t.radius_px)) }));
  const a = await analyse(shot, blocks);
  check('body drawn (body-coloured pixels in the 3-D area)', a.bodyPixels >= 15000, `${a.bodyPixels} pixels`);
  const best = a.shares.reduce((k, s, i) => (s.share > a.shares[k].share ? i : k), 0);
  check('the trunk is drawn as a volume (a solid block of body colour where it projects)',
    trunk.length > 0 && trunk[best].radius_px >= 2 * MIN_BLOCK_HALF_PX && a.shares[best].share >= 0.9,
    trunk.map((t, i) => `${t.name}: radius ${t.radius_m} m = ${t.radius_px.toFixed(1)} px at ` +
      `(${t.centre.map((x) => x.toFixed(0)).join(', ')}), ${(100 * a.shares[i].share).toFixed(0)} % of ` +
      `${a.shares[i].pixels} pixels body-coloured`).join('; '));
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
