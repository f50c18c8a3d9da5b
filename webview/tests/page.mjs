// Opens the view page in Debian's Chromium through Playwright and reports, as one JSON line,
// what a viewer would see: console errors, the non-background pixels of every head's canvas,
// and the morph weights the page set, with the frame the stream sent for the same index.
//   node page.mjs URL live|take [FRAME] [SCREENSHOT.png]
import { chromium } from 'playwright-core';

const [url, mode, frameArg, screenshot] = process.argv.slice(2);
const browser = await chromium.launch({
  executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
  args: ['--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--ignore-gpu-blocklist', '--no-sandbox'],
});
const errors = [];
const streamed = new Map();
try {
  const page = await browser.newPage({ viewport: { width: 1400, height: 900 } });
  page.on('console', (m) => { if (m.type() === 'error') errors.push(`console: ${m.text()}`); });
  page.on('pageerror', (e) => errors.push(`page: ${e}`));
  page.on('websocket', (ws) => ws.on('framereceived', (f) => {
    try {
      const frame = JSON.parse(f.payload);
      streamed.set(frame.index, frame);
    } catch (e) {
      errors.push(`a frame is not JSON: ${e}`);
    }
  }));
  await page.goto(url);
  const state = () => page.evaluate(() => JSON.stringify({ ready: window.faceView?.ready, rendered: window.faceView?.rendered, frame: window.faceView?.frame, errors: window.faceView?.errors }));
  await page.waitForFunction(() => window.faceView && window.faceView.ready && window.faceView.rendered > 10 && window.faceView.frame >= 0, null, { timeout: 60000 })
    .catch(async (e) => { throw new Error(`${e.message}; the page: ${await state()}; logged: ${errors}`); });
  if (mode === 'live') {
    await page.waitForFunction(() => window.faceView.frame >= 30, null, { timeout: 60000 });
  } else {
    await page.evaluate((f) => window.faceView.seek(f), Number(frameArg));
  }
  const shown = await page.evaluate(() => {
    const v = window.faceView;
    const pixels = v.heads.map((h) => {
      const c = document.createElement('canvas');
      c.width = h.canvas.width;
      c.height = h.canvas.height;
      const g = c.getContext('2d');
      g.drawImage(h.canvas, 0, 0);
      const d = g.getImageData(0, 0, c.width, c.height).data;
      let lit = 0;
      for (let i = 0; i < d.length; i += 4) {
        if (Math.abs(d[i] - 0x20) + Math.abs(d[i + 1] - 0x24) + Math.abs(d[i + 2] - 0x2a) > 24) lit++;
      }
      return lit / (c.width * c.height);
    });
    return {
      frame: v.frame,
      labels: v.heads.map((h) => h.label),
      influences: v.heads.map((h) => Array.from(h.mesh.morphTargetInfluences)),
      pixels,
      pageErrors: v.errors,
    };
  });
  if (screenshot) await page.screenshot({ path: screenshot });
  // The page applied this frame when its message arrived; give the protocol's own copy of the
  // message time to come in.
  await new Promise((r) => setTimeout(r, 300));
  const frame = streamed.get(shown.frame);
  console.log(JSON.stringify({ ...shown, errors: errors.concat(shown.pageErrors), streamed: frame ? frame.weights : null, streamedFrames: streamed.size }));
} finally {
  await browser.close();
}
