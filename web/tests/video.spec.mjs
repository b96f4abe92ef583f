// Browser test of the viewer's reference video, run by `cargo test --test viewer_browser` in two steps
// (or by hand, the same way):
//   node web/tests/video.spec.mjs make OUT.webm
//     records a short WebM in headless Chromium itself (no ffmpeg): a canvas whose colour encodes the
//     time (red = 32 × seconds, green = 255 − red) and that shows a frame counter, recorded with
//     MediaRecorder from canvas.captureStream(), handed to node as base64 and written to OUT.webm;
//   PRIMO_URL=http://127.0.0.1:PORT/ PRIMO_VIDEO_OFFSET=0.5 node web/tests/video.spec.mjs check
//     against `primo view RUN.bvh --report R.json --video OUT.webm --video-offset 0.5`: the video element
//     loads (readyState, duration), scrubbing the timeline while paused puts video.currentTime at frame
//     time + offset (docs/viewer.md: the video shows frame time t at t + offset) and shows the matching
//     picture (its colour), playing keeps them together, pause pauses the video.
// Chromium is Debian's /usr/bin/chromium, or CHROMIUM; screenshots go to PRIMO_OUT.

import fs from 'node:fs';
import path from 'node:path';
import { Checks, launch, outDir, sleep, waitInPage } from './browser.mjs';

const mode = process.argv[2];
/** Seconds of video recorded by `make` (in real time: MediaRecorder records as the canvas is drawn). */
const VIDEO_SECONDS = Number(process.env.PRIMO_VIDEO_SECONDS ?? 7);
/** Red channel per second of video time (so 7.9 s fit in 0..255). */
const RED_PER_S = 32;

const checks = new Checks();
const check = (name, ok, detail = '') => checks.check(name, ok, detail);
const { context, page, consoleErrors, userDataDir } = await launch('primo-chromium-video-', ['--autoplay-policy=no-user-gesture-required']);

/** Records the WebM in the page; returns {b64, mime, frames} or {error}. */
async function makeVideo(seconds) {
  await page.setContent('<canvas id="c" width="320" height="240"></canvas>');
  return page.evaluate(async ({ seconds, redPerS }) => {
    if (typeof MediaRecorder === 'undefined') return { error: 'no MediaRecorder' };
    const mime = ['video/webm;codecs=vp8', 'video/webm;codecs=vp9', 'video/webm'].find((m) => MediaRecorder.isTypeSupported(m));
    if (!mime) return { error: 'MediaRecorder supports no WebM type' };
    const c = document.getElementById('c');
    const g = c.getContext('2d');
    const stream = c.captureStream(30);
    const rec = new MediaRecorder(stream, { mimeType: mime, videoBitsPerSecond: 1_000_000 });
    const chunks = [];
    rec.ondataavailable = (e) => { if (e.data.size > 0) chunks.push(e.data); };
    let frames = 0;
    let t0 = null;
    const draw = () => {
      // The video's time stamps start with the recording; the colour follows the same clock.
      const t = t0 === null ? 0 : (performance.now() - t0) / 1000;
      const red = Math.min(255, Math.round(t * redPerS));
      g.fillStyle = `rgb(${red}, ${255 - red}, 128)`;
      g.fillRect(0, 0, c.width, c.height);
      g.fillStyle = '#000';
      g.fillRect(0, 0, 150, 34);
      g.fillStyle = '#fff';
      g.font = '24px monospace';
      g.fillText(`${frames} ${t.toFixed(2)}s`, 6, 25);
      frames++;
    };
    draw();
    const stopped = new Promise((resolve) => { rec.onstop = resolve; });
    const started = new Promise((resolve) => { rec.onstart = resolve; });
    rec.start(250);
    await started;
    t0 = performance.now();
    const timer = setInterval(draw, 1000 / 30);
    await new Promise((r) => setTimeout(r, seconds * 1000));
    rec.stop();
    await stopped;
    clearInterval(timer);
    const blob = new Blob(chunks, { type: mime });
    const b64 = await new Promise((resolve, reject) => {
      const fr = new FileReader();
      fr.onload = () => resolve(String(fr.result).split(',')[1]);
      fr.onerror = () => reject(fr.error);
      fr.readAsDataURL(blob);
    });
    return { b64, mime, frames, bytes: blob.size };
  }, { seconds, redPerS: RED_PER_S });
}

/** What the page shows now: timeline and video times, and the video's picture decoded to a time. */
const probe = () => page.evaluate((redPerS) => {
  const v = document.getElementById('video');
  const frame = window.primoViewer?.lastFrame;
  let shown = null;
  if (v.readyState >= 2 && v.videoWidth > 0) {
    const c = document.createElement('canvas');
    c.width = v.videoWidth; c.height = v.videoHeight;
    const g = c.getContext('2d', { willReadFrequently: true });
    g.drawImage(v, 0, 0);
    // The mean colour of a patch in the middle, away from the counter.
    const d = g.getImageData(Math.floor(c.width / 2) - 8, Math.floor(c.height / 2) - 8, 16, 16).data;
    let r = 0;
    for (let i = 0; i < d.length; i += 4) r += d[i];
    shown = r / (d.length / 4) / redPerS;
  }
  return {
    frameTime: frame?.time_s ?? null, index: frame?.index ?? null, currentTime: v.currentTime, paused: v.paused,
    readyState: v.readyState, duration: v.duration, seeking: v.seeking, shown, playing: document.getElementById('play').textContent,
  };
}, RED_PER_S);

const waitFor = (fn, arg, timeout, what) => waitInPage(page, fn, arg, timeout, what, 50);

/** Presses the Play/Pause button if its label reads `label`; returns whether it pressed. In the
 *  page (a DOM click, the same listener as a mouse click): Playwright's mouse click waits for the
 *  page to be still for two animation frames, which on software WebGL can take seconds and would
 *  blur the timings measured here. The label is tested and the button pressed in one turn of the
 *  page's event loop: a label probed from node and a click sent after it can straddle the moment
 *  the timeline reaches its end and stops itself (on a loaded machine that gap is long), and the
 *  click would then start playback again from frame 0. */
const pressIfLabel = (label) => page.evaluate((label) => {
  const b = document.getElementById('play');
  if (b.textContent !== label) return false;
  b.click();
  return true;
}, label);

/** Sets the timeline's slider to frame i as a user would (an input event). */
const scrubTo = (i) => page.evaluate((i) => {
  const s = document.getElementById('scrub');
  s.value = String(i);
  s.dispatchEvent(new Event('input'));
}, i);

try {
  if (mode === 'make') {
    const out = process.argv[3];
    if (!out) throw new Error('usage: video.spec.mjs make OUT.webm');
    const made = await makeVideo(VIDEO_SECONDS);
    if (made.error || !made.b64) {
      check('MediaRecorder made a WebM', false, made.error ?? 'empty recording');
    } else {
      fs.writeFileSync(out, Buffer.from(made.b64, 'base64'));
      check('MediaRecorder made a WebM', fs.statSync(out).size > 1000,
        `${made.mime}, ${made.frames} canvas frames, ${made.bytes} bytes -> ${out}`);
    }
  } else if (mode === 'check') {
    const url = process.env.PRIMO_URL ?? 'http://127.0.0.1:7420/';
    const offset = Number(process.env.PRIMO_VIDEO_OFFSET ?? 0);
    let loaded = false;
    for (let attempt = 0; attempt < 60 && !loaded; attempt++) {
      try { await page.goto(url, { waitUntil: 'load', timeout: 5000 }); loaded = true; } catch (e) { await sleep(500); }
    }
    check('page loads', loaded, url);
    const ready = await waitFor(() => {
      const v = document.getElementById('video');
      return window.primoViewer?.ready && window.primoViewer.framesReceived > 0 && v.readyState >= 2;
    }, null, 30000, 'the frames and the video');
    let p = await probe();
    check('video element loads', ready, `readyState ${p.readyState}`);
    check('video has a duration', p.duration > 0, `duration ${p.duration}`);
    // The run's report carries each constraint's goal and effector points: the lines are drawn in
    // playback as live.
    const withPoints = await page.evaluate(() => window.primoViewer.lastFrame.constraints
      .filter((c) => Array.isArray(c.goal_m) && Array.isArray(c.effector_m)).length);
    check('finished-run frames carry constraint goal and effector points', withPoints >= 3, `${withPoints} constraints`);
    check('video box shown', await page.evaluate(() => !document.getElementById('video-box').hidden));
    const frameCount = await page.evaluate(() => Number(document.getElementById('scrub').max) + 1);
    const rate = await page.evaluate(() => window.primoViewer.scene.rate_hz);
    // Paused, on the first frame: the video waits at the offset.
    await waitFor((o) => Math.abs(document.getElementById('video').currentTime - o) < 0.02, offset, 5000, 'the first sync');
    p = await probe();
    check('paused at frame 0 the video is at the offset', Math.abs(p.currentTime - (p.frameTime + offset)) < 0.02,
      `frame ${p.frameTime} s, video ${p.currentTime} s`);

    // Scrubbing while paused: a paused picture must be the frame's, so the page seeks exactly (a
    // seek lands on the requested time; 20 ms is slack for a seek still in flight at the probe).
    let skew = null;
    const targets = [Math.floor(frameCount * 0.6), Math.floor(frameCount * 0.2), Math.floor(frameCount * 0.2) + 7, 3];
    for (const i of targets) {
      await scrubTo(i);
      await waitFor(() => !document.getElementById('video').seeking, null, 5000, 'the seek');
      await sleep(150);
      p = await probe();
      const want = p.frameTime + offset;
      check(`scrub to frame ${i}: video.currentTime = frame time + offset`, p.index === i && Math.abs(p.currentTime - want) < 0.02,
        `frame ${p.frameTime?.toFixed(3)} s, video ${p.currentTime.toFixed(3)} s, want ${want.toFixed(3)} s`);
      // The picture: its colour encodes the canvas clock, which starts a little before or after the
      // recorder's first time stamp (a constant skew, taken from the first scrub: it depends on how
      // late MediaRecorder starts, measured from 0.1 s on an idle machine to 0.63 s under load, so it
      // is only bounded by 1.5 s; the offset itself is checked on currentTime above);
      // beyond it, ±3 colour levels of lossy VP8 (0.075 s), a video frame (33 ms) and the canvas
      // timer's jitter on a loaded machine: 0.12 s.
      if (p.shown !== null && skew === null) skew = p.shown - want;
      check(`scrub to frame ${i}: the picture shown is that time`,
        p.shown !== null && Math.abs(skew) < 1.5 && Math.abs(p.shown - want - skew) < 0.12,
        `picture says ${p.shown?.toFixed(3)} s, skew ${skew?.toFixed(3)} s`);
      check(`scrub to frame ${i}: video stays paused`, p.paused);
    }
    await page.screenshot({ path: path.join(outDir, 'viewer_video_scrubbed.png') });

    // Playing: the timeline runs on the page's clock, the video on its own (slower when the decoder
    // falls behind on a loaded machine); the page seeks only when they drift more than 0.25 s apart
    // (docs/viewer.md), and while that seek runs (0.06 to 0.17 s measured here) the video stands at its
    // target as the timeline moves on; plus a frame of the timeline (1 / rate) and the probe. Under
    // load (a build on the other core) a seek took up to 0.45 s, so the bound allows 0.45 s for it:
    // 0.74 s in all. A sign-flipped offset (1 s off) still fails here; a missing one (0.5 s) is
    // caught by the paused checks, which hold to 20 ms.
    const tolPlaying = 0.25 + 0.45 + 1 / (rate || 100) + 0.03;
    await scrubTo(Math.floor(frameCount * 0.1));
    const pressedPlay = await pressIfLabel('Play');
    const playing = await waitFor(() => !document.getElementById('video').paused, null, 5000, 'the video to play');
    check('play starts the video', pressedPlay && playing, `pressed Play ${pressedPlay}`);
    let worst = 0;
    let advanced = 0;
    let last = null;
    for (let k = 0; k < 12; k++) {
      await sleep(120);
      p = await probe();
      if (p.playing !== 'Pause') break;
      worst = Math.max(worst, Math.abs(p.currentTime - (p.frameTime + offset)));
      if (last !== null && p.currentTime > last) advanced++;
      last = p.currentTime;
    }
    check('while playing, video.currentTime follows frame time + offset', worst <= tolPlaying,
      `worst ${worst.toFixed(3)} s, tolerance ${tolPlaying.toFixed(3)} s`);
    check('while playing, the video advances', advanced >= 5, `${advanced} of 11 probes later than the one before`);
    await page.screenshot({ path: path.join(outDir, 'viewer_video_playing.png') });
    // Pause, unless the timeline already reached its end and stopped by itself (on a slow machine
    // the probes and the screenshot above can outlast the run): clicking then would start it again.
    await pressIfLabel('Pause');
    const pausedOk = await waitFor(() => document.getElementById('video').paused, null, 3000, 'the video to pause');
    const t1 = (await probe()).currentTime;
    await sleep(500);
    p = await probe();
    check('pause pauses the video', pausedOk && p.paused && Math.abs(p.currentTime - t1) < 1e-6,
      `video ${t1.toFixed(3)} -> ${p.currentTime.toFixed(3)} s`);
    check('paused, the video is at the frame', Math.abs(p.currentTime - (p.frameTime + offset)) < 0.02,
      `frame ${p.frameTime?.toFixed(3)} s, video ${p.currentTime.toFixed(3)} s`);
    // Speed: the video's playback rate follows the timeline's.
    await scrubTo(Math.floor(frameCount * 0.1));
    await page.selectOption('#speed', '2');
    const started = await pressIfLabel('Play');
    await sleep(300);
    p = await probe();
    const videoRate = await page.evaluate(() => document.getElementById('video').playbackRate);
    check('2× speed plays the video at 2×', started && videoRate === 2 && !p.paused,
      `playbackRate ${videoRate}, paused ${p.paused}, pressed Play ${started}`);
    await pressIfLabel('Pause');
    check('no errors in the page console', consoleErrors.length === 0, consoleErrors.slice(0, 3).join(' | '));
  } else {
    throw new Error(`usage: video.spec.mjs make OUT.webm | check (not ${mode})`);
  }
} catch (e) {
  check('test ran to the end', false, String(e));
} finally {
  await context.close();
  fs.rmSync(userDataDir, { recursive: true, force: true });
}
console.log(`viewer video test (${mode}): ${checks.passed} passed, ${checks.failed} failed`);
process.exit(checks.failed === 0 ? 0 : 1);
