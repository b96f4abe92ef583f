// Shared by the browser tests (viewer.spec.mjs, video.spec.mjs): headless Chromium driven by
// playwright-core, with the flags this machine needs (no GPU, no background networking on a closed
// network), and a pass/fail counter printed as the tests go.

import { chromium } from 'playwright-core';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';

/** Debian's Chromium, or the one named by CHROMIUM. */
export const executablePath = process.env.CHROMIUM ?? '/usr/bin/chromium';

/** Where screenshots go: PRIMO_OUT, else web/test-output. */
export const outDir = process.env.PRIMO_OUT ?? path.join(path.dirname(new URL(import.meta.url).pathname), '..', 'test-output');

export const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

/** Waits until `fn(arg)` is truthy in the page, polling every `polling` ms; false (and a line saying
 *  what it waited for) after `timeout` ms. */
export async function waitInPage(page, fn, arg, timeout, what, polling) {
  try {
    await page.waitForFunction(fn, arg, { timeout, polling });
    return true;
  } catch (e) {
    console.log(`timed out waiting for ${what}`);
    return false;
  }
}

/** Counts checks; each prints one line, `ok: ...` or `FAILED: ...`. */
export class Checks {
  constructor() { this.passed = 0; this.failed = 0; }
  check(name, ok, detail = '') {
    const line = `${name}${detail ? ' (' + detail + ')' : ''}`;
    if (ok) { this.passed++; console.log(`ok: ${line}`); } else { this.failed++; console.log(`FAILED: ${line}`); }
    return ok;
  }
}

/**
 * Starts Chromium headless with a fresh profile; returns the context, its page and the console errors
 * the page reports. WebGL runs on SwiftShader (ANGLE, software rendering).
 */
export async function launch(profilePrefix, extraArgs = []) {
  fs.mkdirSync(outDir, { recursive: true });
  const userDataDir = fs.mkdtempSync(path.join(os.tmpdir(), profilePrefix));
  const context = await chromium.launchPersistentContext(userDataDir, {
    executablePath,
    headless: true,
    viewport: { width: 1280, height: 720 },
    args: [
      '--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
      '--disable-background-networking', '--disable-component-update', '--disable-sync',
      '--use-angle=swiftshader', '--enable-unsafe-swiftshader',
      ...extraArgs,
    ],
  });
  const page = context.pages()[0] ?? await context.newPage();
  const consoleErrors = [];
  page.on('console', (m) => { if (m.type() === 'error') consoleErrors.push(m.text()); });
  page.on('pageerror', (e) => consoleErrors.push(String(e)));
  return { context, page, consoleErrors, userDataDir };
}
