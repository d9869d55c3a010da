// End-to-end tests of the workbench against a running `cadet serve`
// (CADET_URL, started by scripts/test-web.sh): playwright-core drives
// Debian's Chromium, once with WebGPU (--enable-unsafe-webgpu, SwiftShader's
// adapter) and once without it, where the scene view must fall back to
// WebGL2. Screenshots and measured timings go to CADET_ARTIFACTS.
import { test, after } from 'node:test';
import assert from 'node:assert/strict';
import { mkdirSync, readFileSync, writeFileSync } from 'node:fs';
import { join } from 'node:path';
import { chromium } from 'playwright-core';

const URL = process.env.CADET_URL ?? 'http://127.0.0.1:8080/';
const ARTIFACTS = process.env.CADET_ARTIFACTS ?? 'artifacts';
mkdirSync(ARTIFACTS, { recursive: true });
const BASE_ARGS = ['--no-sandbox', '--headless', '--disable-background-networking', '--disable-component-update', '--disable-sync', '--no-first-run'];
const measured = {};

const PCR_F1 = '#table-controlled tbody tr:last-child td:nth-child(4)';
const FLAGGED = '#table-quality tr[data-criterion=pcr] td[data-col=flagged]';

async function open(browser, query = '') {
  const page = await browser.newPage({ viewport: { width: 1400, height: 1800 } });
  const errors = [];
  page.on('pageerror', (e) => { errors.push(e.message); console.log(`pageerror: ${e.message.slice(0, 500)}`); });
  page.on('console', (m) => { if (m.type() === 'error') console.log(`console error: ${m.text().slice(0, 500)}`); });
  await page.goto(URL + query);
  await page.waitForSelector('#ready', { timeout: 60000 });
  await page.waitForFunction(() => document.querySelector('#bench-status')?.textContent.includes(' ms '), null, { timeout: 120000 });
  return { page, errors };
}

/**
 * Sets a slider the way a user's drag does and times it: `updated` is input
 * → page up to date (every reactive update has run: the microtask queue is
 * drained, as the app's own footer measures), `painted` is input → the next
 * frame the browser produced (style, layout and headless software paint of
 * the whole page included).
 */
async function slide(page, id, value) {
  return page.evaluate(async ([id, value]) => {
    const input = document.getElementById(id);
    const frame = new Promise((resolve) => requestAnimationFrame(() => setTimeout(resolve, 0)));
    const t0 = performance.now();
    input.value = String(value);
    input.dispatchEvent(new Event('input', { bubbles: true }));
    for (let k = 0; k < 100; k++) await null;
    const updated = performance.now() - t0;
    await frame;
    return { updated, painted: performance.now() - t0 };
  }, [id, value]);
}

const median = (xs) => [...xs].sort((a, b) => a - b)[Math.floor(xs.length / 2)];

for (const mode of ['WebGPU', 'WebGL2']) {
  test(`${mode}: theta moves the flags and the tables; the inspector and the scene canvas work`, async () => {
    const args = mode === 'WebGPU' ? [...BASE_ARGS, '--enable-unsafe-webgpu'] : BASE_ARGS;
    const browser = await chromium.launch({ executablePath: '/usr/bin/chromium', args });
    try {
      const { page, errors } = await open(browser);
      const tag = mode.toLowerCase();

      // The scene canvas: drawn by the expected backend, with non-background pixels.
      await page.waitForFunction(() => Number(document.querySelector('#scene-canvas')?.dataset.frames) > 0, null, { timeout: 30000 });
      const backend = await page.$eval('#scene-canvas', (c) => c.dataset.backend);
      measured[`${tag}_backend`] = backend;
      // Headless SwiftShader WebGPU loses its device after the first presented frame: "WebGPU (device lost)".
      assert.match(backend, new RegExp(`^${mode}`), 'scene view backend');
      // The first frame, rendered offscreen through the same pipelines and read back from the GPU.
      const selftest = Number(await page.$eval('#scene-canvas', (c) => c.dataset.selftest));
      measured[`${tag}_selftest_pixels`] = selftest;
      assert.ok(selftest > 10000, `the scene drew non-background pixels (${selftest})`);
      if (mode === 'WebGL2') {
        // The canvas itself. (Headless Chromium's SwiftShader WebGPU loses its
        // device once a canvas frame is presented: nothing to read back there.)
        const painted = await page.evaluate(() => window.cadetScenePainted());
        measured[`${tag}_painted`] = painted;
        assert.ok(painted.canvas > 1000 && painted.offscreen > 10000, `the canvas shows them (${JSON.stringify(painted)})`);
      }
      await page.screenshot({ path: join(ARTIFACTS, `${tag}-page.png`), fullPage: true });
      await page.locator('.scene-view').screenshot({ path: join(ARTIFACTS, `${tag}-scene.png`) });

      // Theta: flags re-threshold at once, the bench tables follow.
      const flaggedBefore = await page.textContent(FLAGGED);
      const f1Before = await page.textContent(PCR_F1);
      const times = [];
      for (const v of [0.45, 0.4, 0.35, 0.3, 0.32, 0.34, 0.36, 0.38, 0.31, 0.33, 0.35, 0.37, 0.39, 0.41, 0.34, 0.3]) times.push(await slide(page, 'theta', v));
      measured[`${tag}_rethreshold_updated_ms_median`] = median(times.map((t) => t.updated));
      measured[`${tag}_rethreshold_updated_ms_max`] = Math.max(...times.map((t) => t.updated));
      measured[`${tag}_rethreshold_painted_ms_median`] = median(times.map((t) => t.painted));
      measured[`${tag}_footer_rethreshold`] = await page.textContent('#t-rethreshold');
      assert.equal(await page.textContent('#theta-value'), '0.30');
      const flaggedAfter = await page.textContent(FLAGGED);
      assert.ok(Number(flaggedAfter) > Number(flaggedBefore), `lower theta flags more (${flaggedBefore} → ${flaggedAfter})`);
      await page.waitForFunction(([sel, old]) => {
        const s = document.querySelector('#bench-status')?.textContent ?? '';
        return s.includes('--theta 0.3 ') && s.includes(' ms ') && document.querySelector(sel)?.textContent !== old;
      }, [PCR_F1, f1Before], { timeout: 120000 });
      await page.waitForFunction(() => /[?&]theta=0\.3(&|$)/.test(location.search), null, { timeout: 5000 }); // the setting is in the URL
      measured[`${tag}_bench_status`] = await page.textContent('#bench-status');

      // Select a scene from the list, then an agent: the inspector explains it.
      await page.click('#scene-table tbody tr:nth-child(2) button.link');
      await page.click('.agents li:first-child button');
      await page.waitForSelector('#verdict');
      const verdict = await page.textContent('#verdict');
      assert.match(verdict, /^Agent 0: (flagged|protected|left alone) by /);
      assert.ok((await page.$$('#agent-detail dd[data-term]')).length >= 11, 'every term is listed');
      assert.ok((await page.textContent('#why')).includes('Ground truth'));
      if (mode === 'WebGL2') assert.ok((await page.evaluate(() => window.cadetScenePainted())).canvas > 1000, 'the selected scene drew');

      // Clicking that agent's point on the plane opens it again from another scene.
      const term = async (name) => Number((await page.textContent(`#agent-detail dd[data-term="${name}"] .v`)).trim());
      const [rho, infl] = [await term('ρ'), await term('normalised influence I')];
      await page.click('#scene-table tbody tr:nth-child(4) button.link'); // another scene, no agent selected
      await page.waitForSelector('#verdict', { state: 'detached' });
      const box = await page.locator('#plane-canvas').boundingBox();
      // The plane's mapping (views/plane.rs): 520 × 400 px, margins 54/14/14/42, axes padded by 0.025.
      const x = 54 + ((rho + 0.025) / 1.05) * (520 - 54 - 14);
      const y = 14 + ((1.025 - infl) / 1.05) * (400 - 14 - 42);
      await page.mouse.click(box.x + x, box.y + y);
      await page.waitForSelector('#verdict');
      assert.ok(Math.abs((await term('ρ')) - rho) < 0.02 && Math.abs((await term('normalised influence I')) - infl) < 0.03, 'the click picked the point under it');

      // Exports: the tables as CSV and JSON, the scene view as PNG.
      const download = async (selector) => {
        const [file] = await Promise.all([page.waitForEvent('download'), page.click(selector)]);
        const path = join(ARTIFACTS, `${tag}-${file.suggestedFilename()}`);
        await file.saveAs(path);
        return readFileSync(path);
      };
      const csv = (await download('#export-csv')).toString();
      assert.ok(csv.startsWith('table,method,precision'), csv.slice(0, 80));
      assert.ok(csv.includes('\nmatrix,causal-heavy,pcr,'));
      const json = JSON.parse((await download('#export-json')).toString());
      assert.equal(json.config.theta, 0.3);
      assert.deepEqual(Object.keys(json).slice(0, 4), ['config', 'composition', 'controlled', 'probe']);
      if (mode === 'WebGL2') {
        const png = await download('#export-png');
        assert.equal(png.subarray(1, 4).toString(), 'PNG');
        assert.ok(png.length > 20000, `a real picture (${png.length} bytes)`);
      } else {
        // Headless SwiftShader WebGPU has lost its device by now: the page says so instead.
        await page.click('#export-png');
        await page.waitForSelector('#notices');
        assert.match(await page.textContent('#notices'), /no scene PNG/);
      }

      // A full regenerate-and-audit (new seed) of 400 scenes.
      await page.fill('#seed', '1');
      await page.press('#seed', 'Enter');
      await page.waitForFunction(() => document.querySelector('#t-generate')?.textContent.includes('400 scenes') && document.getElementById('ready') && location.search.includes('seed=1&'), null, { timeout: 30000 });
      const gen = await page.textContent('#t-generate');
      measured[`${tag}_regenerate`] = gen;
      const wall = Number(/: ([\d.]+) ms/.exec(gen)?.[1]);
      assert.ok(wall <= 250, `regenerate-and-audit of 400 scenes in ≤ 250 ms (${gen})`);
      // More regenerations for the wasm audit speed (compute only, no yields): median over seeds 2..8.
      const compute = [];
      for (let seed = 2; seed <= 8; seed++) {
        await page.fill('#seed', String(seed));
        await page.press('#seed', 'Enter');
        await page.waitForFunction((s) => document.getElementById('ready') && location.search.includes(`seed=${s}&`), seed, { timeout: 30000 });
        compute.push(Number(/\(([\d.]+) ms of compute\)/.exec(await page.textContent('#t-generate'))?.[1]));
      }
      measured[`${tag}_audit_compute_ms_median`] = median(compute);
      measured[`${tag}_wasm`] = await page.textContent('#t-wasm');
      await page.screenshot({ path: join(ARTIFACTS, `${tag}-after.png`), fullPage: true });
      const upd = measured[`${tag}_rethreshold_updated_ms_median`];
      assert.ok(upd <= 16, `re-threshold → plane and tables updated in ≤ 16 ms (median ${upd})`);
      assert.deepEqual(errors, []);
    } finally {
      await browser.close();
    }
  });
}

test('settings load from the URL; a bad value falls back to the default with a notice', async () => {
  const browser = await chromium.launch({ executablePath: '/usr/bin/chromium', args: BASE_ARGS });
  try {
    const shared = await open(browser, '?theta=0.35&scenes=60&criterion=influence-only&scene=3&agent=0');
    assert.equal(await shared.page.textContent('#theta-value'), '0.35');
    assert.equal(await shared.page.$eval('#criterion', (s) => s.value), 'influence-only');
    assert.match(await shared.page.textContent('#verdict'), /^Agent 0: .* by influence-only/);
    const { page } = await open(browser, '?theta=abc&scenes=60');
    assert.match(await page.textContent('#notices'), /theta="abc" ignored/);
    assert.equal(await page.textContent('#theta-value'), '0.50');
  } finally {
    await browser.close();
  }
});

after(() => {
  writeFileSync(join(ARTIFACTS, 'measured.json'), JSON.stringify(measured, null, 2));
  console.log('measured:', JSON.stringify(measured));
});
