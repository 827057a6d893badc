// A scripted operator: drives the real headset page in headless Chromium, with Meta's
// IWER emulating a Quest 3 (head, two controllers, buttons, thumbsticks), exactly as
// a person in a headset would. Commands arrive as JSON lines on stdin; each gets one
// JSON line on stdout: {"id", "ok", ...result} or {"id", "ok": false, "error"}.
import { createInterface } from 'node:readline';
import { mkdtempSync, rmSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join, dirname } from 'node:path';
import { fileURLToPath } from 'node:url';
import { createRequire } from 'node:module';
import { chromium } from 'playwright-core';

const require = createRequire(import.meta.url);
const here = dirname(fileURLToPath(import.meta.url));
const IWER_PATH = require.resolve('iwer/build/iwer.min.js', { paths: [join(here, '..')] });
const LAYERS_PATH = require.resolve('webxr-layers-polyfill/build/webxr-layers-polyfill.min.js', { paths: [join(here, '..')] });
const CHROMIUM = process.env.CHROMIUM_PATH || '/usr/bin/chromium';
const FLAGS = [
  '--no-sandbox', '--disable-gpu', '--enable-unsafe-swiftshader', '--use-angle=swiftshader',
  '--no-first-run', '--disable-background-networking', '--disable-component-update', '--disable-sync',
  '--allow-loopback-in-peer-connection', '--disable-features=WebRtcHideLocalIpsWithMdns',
  '--autoplay-policy=no-user-gesture-required', '--disable-background-timer-throttling',
  '--disable-renderer-backgrounding', '--disable-backgrounding-occluded-windows',
];

let context = null;
let page = null;
let profile = null;
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

// Runs in the page before any of its scripts: the emulated Quest 3. IWER draws a frame on
// each of the window's animation frames (60 Hz here); `displayHz` below that gives the
// headset a slower display, for a machine that renders WebGL on its CPU beside the robot
// stack: the frames skipped are ones the page never sees (it runs on the ones it gets,
// as on a headset at that rate), and the time they would have taken goes to the rest.
function installHeadset(displayHz) {
  if (displayHz) {
    const raf = window.requestAnimationFrame.bind(window);
    const caf = window.cancelAnimationFrame.bind(window);
    const period = 1000 / displayHz;
    const waiting = new Map(); // our handle -> the window's, while a frame is skipped
    let nextHandle = 1;
    let slot = -1;
    let slotTime = -1;
    // Every callback of one window frame gets the same time: the first in a new slot
    // opens it, and the rest of that frame run too.
    const shown = (t) => {
      const s = Math.floor(t / period);
      if (s !== slot) { slot = s; slotTime = t; }
      return t === slotTime;
    };
    window.requestAnimationFrame = (cb) => {
      const handle = nextHandle++;
      const frame = (t) => {
        if (!shown(t)) { waiting.set(handle, raf(frame)); return; }
        waiting.delete(handle);
        cb(t);
      };
      waiting.set(handle, raf(frame));
      return handle;
    };
    window.cancelAnimationFrame = (handle) => {
      const h = waiting.get(handle);
      if (h !== undefined) { caf(h); waiting.delete(handle); }
    };
  }
  const device = new IWER.XRDevice(IWER.metaQuest3, { stereoEnabled: true });
  device.installRuntime({ forceInstall: true });
  device.position.set(0, 1.6, 0);
  window.__headset = device;
}

const commands = {
  // microphone: a WAV file the page's getUserMedia hears (Chromium's fake capture device).
  // display_hz: the emulated headset's display rate (default: the window's, 60 Hz).
  // layers: the headset has WebXR layers (XRMediaBinding), polyfilled.
  async open({ url, xr = true, width = 1280, height = 720, page_only = false, microphone = null,
               display_hz = null, layers = false }) {
    profile = mkdtempSync(join(tmpdir(), 'teleop-chromium-'));
    const args = microphone
      ? [...FLAGS, '--use-fake-device-for-media-stream', '--use-fake-ui-for-media-stream',
         `--use-file-for-fake-audio-capture=${microphone}`]
      : FLAGS;
    context = await chromium.launchPersistentContext(profile, {
      executablePath: CHROMIUM, headless: true, args, viewport: { width, height },
      permissions: microphone ? ['microphone'] : [],
    });
    page = context.pages()[0] || (await context.newPage());
    page.on('console', (m) => { if (m.type() === 'error') process.stderr.write(`[page] ${m.text()}\n`); });
    page.on('pageerror', (e) => process.stderr.write(`[page error] ${e.message}\n`));
    // A page or browser that goes away says so in the log, with when.
    page.on('crash', () => process.stderr.write(`[page crashed] ${new Date().toISOString()}\n`));
    context.on('close', () => process.stderr.write(`[browser closed] ${new Date().toISOString()}\n`));
    if (xr) {
      await page.addInitScript({ path: IWER_PATH });
      await page.addInitScript(installHeadset, display_hz);
      if (layers) {
        // WebXR layers as the Quest's browser has them, from Meta's polyfill over the emulated
        // runtime (installed last, so its XRWebGLBinding, with projection layers, is the one seen).
        await page.addInitScript({ path: LAYERS_PATH });
        await page.addInitScript(() => { window.__layers = new WebXRLayersPolyfill(); });
      }
    }
    await page.goto(url);
    if (!page_only) await page.waitForFunction(() => window.teleop !== undefined, null, { timeout: 20000 });
    return {};
  },

  async wait_video({ frames = 10, timeout = 30000 }) {
    await page.waitForFunction((n) => window.teleop.link.stats.markersRead >= n, frames, { timeout });
    return await commands.state();
  },

  async enter_vr({ timeout = 20000 }) {
    await page.waitForSelector('#enter-vr:not([hidden])', { timeout });
    await page.click('#enter-vr');
    await page.waitForFunction(() => window.teleop.inXR && window.teleop.xrFrames > 5, null, { timeout });
    return await commands.state();
  },

  // Set a controller's pose and inputs at once; position in metres (local-floor).
  async controller({ hand = 'right', position, quaternion, buttons = {}, axes }) {
    await page.evaluate(({ hand, position, quaternion, buttons, axes }) => {
      const c = window.__headset.controllers[hand];
      if (position) c.position.set(...position);
      if (quaternion) c.quaternion.set(...quaternion);
      for (const [k, v] of Object.entries(buttons)) c.updateButtonValue(k, v);
      if (axes) c.updateAxes('thumbstick', axes[0], axes[1]);
    }, { hand, position, quaternion, buttons, axes });
    return {};
  },

  // Move a controller in a straight line over `seconds`, in small steps.
  async move({ hand = 'right', to, seconds = 1.0, rate = 60 }) {
    const from = await page.evaluate((h) => {
      const p = window.__headset.controllers[h].position; return [p.x, p.y, p.z];
    }, hand);
    const steps = Math.max(1, Math.round(seconds * rate));
    const t0 = Date.now();
    for (let i = 1; i <= steps; i++) {
      const a = i / steps;
      const p = from.map((v, k) => v + (to[k] - v) * a);
      await page.evaluate(({ hand, p }) => window.__headset.controllers[hand].position.set(...p), { hand, p });
      const wait = t0 + (i * 1000) / rate - Date.now();
      if (wait > 0) await sleep(wait);
    }
    return { from, to };
  },

  async head({ position, quaternion }) {
    await page.evaluate(({ position, quaternion }) => {
      if (position) window.__headset.position.set(...position);
      if (quaternion) window.__headset.quaternion.set(...quaternion);
    }, { position, quaternion });
    return {};
  },

  async key({ key, action = 'press', ms = 0 }) {
    if (action === 'down') await page.keyboard.down(key);
    else if (action === 'up') await page.keyboard.up(key);
    else if (ms > 0) { await page.keyboard.down(key); await sleep(ms); await page.keyboard.up(key); }
    else await page.keyboard.press(key);
    return {};
  },

  async click({ selector }) { await page.click(selector); return {}; },

  // A mouse click at a point of the page (CSS pixels), as on the console's map; with
  // `confirm` (true or false) the dialog it opens is accepted or dismissed.
  async mouse_click({ x, y, confirm = null }) {
    if (confirm === null) { await page.mouse.click(x, y); return {}; }
    const asked = new Promise((resolve) => page.once('dialog', async (d) => {
      if (confirm) await d.accept(); else await d.dismiss();
      resolve(d.message());
    }));
    await page.mouse.click(x, y);
    return { asked: await asked };
  },

  // Until an expression is true in the page, evaluated from here (a page whose CSP
  // forbids eval cannot evaluate a string itself).
  async wait_for({ expr, ms = 30000 }) {
    const deadline = Date.now() + ms;
    for (;;) {
      const value = await page.evaluate(expr);
      if (value) return { value };
      if (Date.now() > deadline) throw new Error(`not true within ${ms} ms: ${expr}`);
      await sleep(100);
    }
  },

  // Load the page again in the same browser (its storage kept), as a person would.
  async reload({ timeout = 20000 }) {
    await page.reload();
    await page.waitForFunction(() => window.teleop !== undefined, null, { timeout });
    return {};
  },

  // Click a button that asks to confirm, and confirm, as a person deliberately would.
  async click_and_confirm({ selector }) {
    const asked = new Promise((resolve) => page.once('dialog', async (d) => { await d.accept(); resolve(d.message()); }));
    await page.click(selector);
    return { asked: await asked };
  },

  // Click a button that asks to confirm, and decline: nothing must happen.
  async click_and_decline({ selector }) {
    const asked = new Promise((resolve) => page.once('dialog', async (d) => { await d.dismiss(); resolve(d.message()); }));
    await page.click(selector);
    return { asked: await asked };
  },

  async sleep({ ms }) { await sleep(ms); return {}; },

  async screenshot({ path, selector }) {
    if (selector) await page.locator(selector).screenshot({ path });
    else await page.screenshot({ path });
    return { path };
  },

  async state() {
    return await page.evaluate(() => {
      const t = window.teleop;
      return { link: t.link.state, stats: t.link.stats, rtt: t.link.rtt, clockOffset: t.link.clockOffset,
               inXR: t.inXR, xrFrames: t.xrFrames,
               video: t.videoStats(), telemetry: t.telemetry, hud: t.hud.state,
               events: t.events.slice(-50) };
    });
  },

  async eval({ expr }) { return { value: await page.evaluate(expr) }; },

  async drop_link({ hold_ms = 0 }) { await page.evaluate((ms) => window.teleop.link.drop(ms), hold_ms); return {}; },

  async restore_link() { await page.evaluate(() => window.teleop.link.comeBack()); return {}; },

  async close() {
    if (page) {
      try { await page.evaluate(() => window.teleop && window.teleop.link.close()); await sleep(200); } catch (e) { /* gone */ }
    }
    if (context) await context.close();
    if (profile) rmSync(profile, { recursive: true, force: true });
    context = null; page = null;
    return {};
  },
};

const rl = createInterface({ input: process.stdin });
let queue = Promise.resolve();
rl.on('line', (line) => {
  queue = queue.then(async () => {
    let msg;
    try { msg = JSON.parse(line); } catch (e) {
      process.stdout.write(JSON.stringify({ ok: false, error: 'not JSON' }) + '\n'); return;
    }
    const { id, cmd, ...args } = msg;
    try {
      if (!commands[cmd]) throw new Error(`unknown command ${cmd}`);
      const result = await commands[cmd](args);
      process.stdout.write(JSON.stringify({ id, ok: true, ...result }) + '\n');
    } catch (e) {
      process.stdout.write(JSON.stringify({ id, ok: false, error: String(e && e.message || e) }) + '\n');
    }
  });
});
rl.on('close', () => { queue.then(() => commands.close()).then(() => process.exit(0)); });
