// End-to-end tests of the workbench against a running `cadet serve`
// (CADET_URL, started by scripts/test-web.sh): playwright-core drives
// Debian's Chromium, once with WebGPU (--enable-unsafe-webgpu, SwiftShader's
// adapter) and once without it, where the scene view must fall back to
// WebGL2. Screenshots, downloads and the measured timings (measured.json)
// go to CADET_ARTIFACTS; CADET_NATIVE names the native audit timing
// (`cargo run --release -p cadet-workbench --example audit_speed -- --json`)
// to set the wasm numbers against.
import { test, after } from 'node:test';
import assert from 'node:assert/strict';
import { existsSync, readFileSync, writeFileSync } from 'node:fs';
import { join } from 'node:path';
import { chromium } from 'playwright-core';
import { ARTIFACTS, BASE_ARGS, URL, controlsOutsideSidebar, unnamedControls } from './common.mjs';

const measured = {};

const PCR_F1 = '#table-controlled tbody tr:last-child td:nth-child(4)';
const FLAGGED = '#table-quality tr[data-criterion=pcr] td[data-col=flagged]';
const PNG_MAGIC = Buffer.from([0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a]);
// Every control of the settings form, by its visible label.
const LABELS = {
  seed: 'seed', seeds: 'seeds', scenes: 'scenes per seed', planner: 'planner', noise: 'perception noise σ (m)',
  env: 'show environment', theta: 'θ flag threshold', rho_lo: 'ρ_lo implausible below', rho_hi: 'ρ_hi protected from',
  lambda: 'λ stability weight', criterion: 'flagging criterion', removal: 'TCM removal operator',
};

async function open(browser, query = '') {
  const page = await browser.newPage({ viewport: { width: 1400, height: 1800 }, acceptDownloads: true });
  const errors = [];
  // Warnings the page or its bench worker print (Playwright reports a worker's console on the page).
  const warnings = [];
  page.on('pageerror', (e) => { errors.push(e.message); console.log(`pageerror: ${e.message.slice(0, 500)}`); });
  page.on('console', (m) => {
    if (m.type() === 'error') console.log(`console error: ${m.text().slice(0, 500)}`);
    if (m.type() === 'warning') warnings.push(m.text());
  });
  await page.goto(URL + query);
  await page.waitForSelector('#ready', { timeout: 60000 });
  await benchDone(page);
  return { page, errors, warnings };
}

/** Waits until the bench tables are the report for the page's current settings (`--theta T` when given). */
async function benchDone(page, theta) {
  await page.waitForFunction((t) => {
    const s = document.querySelector('#bench-status')?.textContent ?? '';
    return s.includes(' ms ') && !document.querySelector('#bench-status.busy') && (t === undefined || s.includes(`--theta ${t} `));
  }, theta, { timeout: 120000 });
}

/**
 * Sets a slider the way a user's drag does and times it: `updated` is input
 * → page up to date (every reactive update has run: the microtask queue is
 * drained, as the app's own footer measures), `painted` is input → the next
 * frame the browser produced (style, layout and headless software paint of
 * the whole page included). `footer` and `core` are what the page itself
 * measured for that step: the same span, and the core's rescore within it.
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
    const painted = performance.now() - t0;
    await new Promise((resolve) => setTimeout(resolve, 0));
    const f = document.getElementById('t-rethreshold').dataset;
    return { updated, painted, footer: Number(f.ms), core: Number(f.coreMs) };
  }, [id, value]);
}

function stats(xs) {
  const s = [...xs].sort((a, b) => a - b);
  const at = (q) => s[Math.min(s.length - 1, Math.ceil(q * s.length) - 1)];
  const round = (v) => Math.round(v * 100) / 100;
  return { n: s.length, median: round(s[Math.floor(s.length / 2)]), p90: round(at(0.9)), max: round(s[s.length - 1]) };
}

/** Waits for `selector`'s text to be `text`. */
async function hasText(page, selector, text) {
  await page.waitForFunction(([sel, t]) => document.querySelector(sel)?.textContent === t, [selector, text], { timeout: 5000 });
}

/** Clicks (or presses a key on) `selector` and returns the download's name and bytes (saved to the artefacts). */
async function download(page, tag, act) {
  const [file] = await Promise.all([page.waitForEvent('download', { timeout: 15000 }), act()]);
  const name = file.suggestedFilename();
  const path = join(ARTIFACTS, `${tag}-${name}`);
  await file.saveAs(path);
  return { name, bytes: readFileSync(path) };
}

for (const mode of ['WebGPU', 'WebGL2']) {
  test(`${mode}: theta by mouse and keyboard moves the flags and the tables; inspector, exports and the scene canvas work`, async () => {
    const args = mode === 'WebGPU' ? [...BASE_ARGS, '--enable-unsafe-webgpu'] : BASE_ARGS;
    const browser = await chromium.launch({ executablePath: '/usr/bin/chromium', args });
    const m = (measured[mode.toLowerCase()] = {});
    try {
      const { page, errors, warnings } = await open(browser);
      const tag = mode.toLowerCase();

      // The scene canvas: this mode's backend drew non-background pixels.
      const selftest = `selftest${mode === 'WebGPU' ? 'Webgpu' : 'Webgl2'}`;
      await page.waitForFunction((k) => /^(\d+|failed)$/.test(document.querySelector('#scene-canvas')?.dataset[k] ?? ''), selftest, { timeout: 30000 });
      // Its first frame, rendered offscreen through the same pipelines and read back from the GPU.
      m.selftest_pixels = Number(await page.$eval('#scene-canvas', (c, k) => c.dataset[k], selftest));
      assert.ok(m.selftest_pixels > 10000, `${mode} drew non-background pixels (${m.selftest_pixels})`);
      // Headless SwiftShader WebGPU loses its device at the first presented
      // canvas frame; the view then goes on in WebGL2 on a fresh canvas.
      const settled = () => {
        const c = document.querySelector('#scene-canvas');
        return /^(WebGPU|WebGL2( \(after a WebGPU device loss\))?)$/.test(c?.dataset.backend ?? '') && Number(c.dataset.frames) > 0;
      };
      await page.waitForFunction(settled, null, { timeout: 30000 });
      await page.waitForTimeout(500); // a device lost at the first frame says so within milliseconds
      await page.waitForFunction(settled, null, { timeout: 30000 });
      m.backend = await page.$eval('#scene-canvas', (c) => c.dataset.backend);
      if (mode === 'WebGL2') assert.equal(m.backend, 'WebGL2');
      else assert.match(m.backend, /^(WebGPU|WebGL2 \(after a WebGPU device loss\))$/);
      // The plane's points layer has its dots, also after a GPU process restart (which clears 2D canvases: the page redraws them).
      await page.waitForFunction(() => {
        const c = document.querySelectorAll('#plane-canvas canvas')[1];
        const d = c?.getContext('2d').getImageData(0, 0, c.width, c.height).data ?? [];
        let n = 0;
        for (let i = 3; i < d.length; i += 4) n += d[i] > 0 ? 1 : 0;
        return n > 2000;
      }, null, { timeout: 10000 });
      const painted = await page.evaluate(() => window.cadetScenePainted());
      m.painted = painted;
      if (m.backend.startsWith('WebGL2')) assert.ok(painted.canvas > 1000, `the canvas shows them (${JSON.stringify(painted)})`);
      assert.ok(painted.offscreen > 10000, `the current frame draws (${JSON.stringify(painted)})`);
      await page.screenshot({ path: join(ARTIFACTS, `${tag}-page.png`), fullPage: true });
      for (const [name, sel] of [['scene', '.scene-view'], ['plane', '.plane'], ['inspector', '.inspector'], ['controls', '.side']]) {
        await page.locator(sel).screenshot({ path: join(ARTIFACTS, `${tag}-${name}.png`) });
      }

      // Every control is labelled: by its label text, and in the accessibility tree.
      for (const [id, label] of Object.entries(LABELS)) {
        assert.equal(await page.getByLabel(label, { exact: true }).getAttribute('id'), id, `"${label}" labels #${id}`);
      }
      const a11y = await unnamedControls(page);
      m.accessible_controls = a11y.count;
      assert.ok(a11y.count >= Object.keys(LABELS).length + 7, `controls in the accessibility tree (${a11y.count})`);
      assert.deepEqual(a11y.unnamed, [], 'every control has an accessible name');
      assert.deepEqual(await controlsOutsideSidebar(page), [], 'every control lies inside the sidebar');
      // Each table row is named by its first cell: a row header a screen reader reads with every cell.
      const rowHeads = await page.$$eval('figure.table tbody tr', (rs) => rs.map((r) => `${r.firstElementChild?.tagName}:${r.firstElementChild?.getAttribute('scope')}`));
      assert.ok(rowHeads.length > 20, `the bench tables have rows (${rowHeads.length})`);
      assert.deepEqual([...new Set(rowHeads)], ['TH:row'], 'every bench table row starts with a row header');

      // Theta by mouse: flags re-threshold at once, the bench tables follow.
      const flaggedBefore = Number(await page.textContent(FLAGGED));
      const f1Before = await page.textContent(PCR_F1);
      const steps = [0.45, 0.4, 0.35, 0.3, 0.32, 0.34, 0.36, 0.38, 0.31, 0.33, 0.35, 0.37, 0.39, 0.41, 0.43, 0.44, 0.42, 0.4, 0.38, 0.36, 0.34, 0.33, 0.32, 0.3];
      const times = [];
      for (const v of steps) times.push(await slide(page, 'theta', v));
      m.rethreshold = {
        moves: times.length,
        updated_ms: stats(times.map((t) => t.updated)),
        painted_ms: stats(times.map((t) => t.painted)),
        page_footer_ms: stats(times.map((t) => t.footer)),
        core_rescore_ms: stats(times.map((t) => t.core)),
      };
      m.footer_rethreshold = await page.textContent('#t-rethreshold');
      assert.equal(await page.textContent('#theta-value'), '0.30');
      const flaggedAfter = Number(await page.textContent(FLAGGED));
      assert.ok(flaggedAfter > flaggedBefore, `lower theta flags more (${flaggedBefore} → ${flaggedAfter})`);
      await benchDone(page, 0.3);
      // A screen reader hears that the tables changed, not the command line on every step.
      assert.equal(await page.textContent('#bench-announce'), 'Tables updated.');
      assert.equal(await page.$('#bench-status[aria-live]'), null);
      // The page fits its window at every width, down to a phone's or a 200% zoom's
      // (one column below 1100 px): no table widens it (the constants table once made
      // it 3,669 px wide; the layout had a 1,180 px minimum).
      for (const width of [640, 1024, 1280, 1920, 1400]) {
        await page.setViewportSize({ width, height: 1800 });
        const pageWidth = await page.evaluate(() => document.documentElement.scrollWidth);
        assert.ok(pageWidth <= width, `the page is ${pageWidth} px wide in a ${width} px window`);
      }
      assert.notEqual(await page.textContent(PCR_F1), f1Before, 'the bench tables follow theta');
      await page.waitForFunction(() => /[?&]theta=0\.3(&|$)/.test(location.search), null, { timeout: 5000 }); // the setting is in the URL

      // Theta by keyboard: Tab to the slider, arrows move it one step (0.01).
      await page.evaluate(() => document.activeElement?.blur());
      let tabs = 0;
      while ((await page.evaluate(() => document.activeElement?.id)) !== 'theta') {
        assert.ok(++tabs <= 20, 'Tab reaches the theta slider');
        await page.keyboard.press('Tab');
      }
      m.keyboard_tabs_to_theta = tabs;
      for (let k = 0; k < 5; k++) await page.keyboard.press('ArrowLeft');
      await hasText(page, '#theta-value', '0.25');
      await page.waitForFunction(([sel, n]) => Number(document.querySelector(sel)?.textContent) > n, [FLAGGED, flaggedAfter], { timeout: 5000 });
      await page.keyboard.press('ArrowRight');
      await hasText(page, '#theta-value', '0.26');
      await benchDone(page, 0.26);
      await page.waitForFunction(() => /[?&]theta=0\.26(&|$)/.test(location.search), null, { timeout: 5000 });
      const f1Keys = await page.textContent(PCR_F1);
      // A select by keyboard: another criterion, and back.
      await page.focus('#criterion');
      await page.keyboard.press('ArrowDown');
      await page.waitForFunction(() => document.querySelector('#table-quality tr.selected')?.dataset.criterion === 'influence-only', null, { timeout: 5000 });
      await page.keyboard.press('ArrowUp');
      await page.waitForFunction(() => document.querySelector('#table-quality tr.selected')?.dataset.criterion === 'pcr', null, { timeout: 5000 });

      // Select a scene from the list and an agent, by keyboard (Enter, Space): the inspector explains it.
      const sceneHeader = await page.textContent('#inspector-scene');
      await page.focus('#scene-table tbody tr:not(.selected) button.link');
      await page.keyboard.press('Enter');
      await page.waitForFunction((old) => document.querySelector('#inspector-scene')?.textContent !== old, sceneHeader);
      await page.focus('.agents li:first-child button');
      await page.keyboard.press('Space');
      await page.waitForSelector('#verdict');
      const verdict = await page.textContent('#verdict');
      assert.match(verdict, /^Agent 0: (flagged|protected|left alone) by /);
      assert.ok((await page.$$('#agent-detail dd[data-term]')).length >= 11, 'every term is listed');
      assert.ok((await page.textContent('#why')).includes('Ground truth'));
      if (m.backend.startsWith('WebGL2')) assert.ok((await page.evaluate(() => window.cadetScenePainted())).canvas > 1000, 'the selected scene drew');

      // The list pages through the whole set, 60 scenes a page; the open
      // scene is one button away, and another sort starts at page 1.
      assert.equal(await page.textContent('#scene-count'), 'scenes 1–60 of 400');
      const firstOfPage1 = await page.textContent('#scene-table tbody tr:first-child');
      await page.focus('#scenes-next');
      await page.keyboard.press('Enter');
      await hasText(page, '#scene-count', 'scenes 61–120 of 400');
      assert.notEqual(await page.textContent('#scene-table tbody tr:first-child'), firstOfPage1, 'page 2 shows other scenes');
      assert.equal(await page.$$eval('#scene-table tbody tr:not([hidden])', (r) => r.length), 60);
      assert.equal(await page.$('#scene-table tbody tr.selected'), null, 'the open scene is on page 1');
      await page.focus('#scenes-open');
      await page.keyboard.press('Enter');
      await page.waitForSelector('#scene-table tbody tr.selected button[aria-current=true]');
      await page.waitForFunction(() => document.activeElement?.closest('tr')?.classList.contains('selected'), null, { timeout: 5000 });
      // Another order shows the page that holds the open scene (the pager had moved away from it).
      await page.click('#scenes-next');
      await page.click('.sorts button.sort[data-sort=scene]');
      await page.waitForSelector('#scene-table tbody tr.selected');
      // At the last page the keyboard moves to the other pager button, not to the page.
      await page.focus('#scenes-next');
      while (await page.isEnabled('#scenes-next')) {
        await page.keyboard.press('Enter');
        await page.waitForTimeout(50);
        if ((await page.evaluate(() => document.activeElement?.id)) !== 'scenes-next') break;
      }
      await hasText(page, '#scene-count', 'scenes 361–400 of 400');
      await page.waitForFunction(() => document.activeElement?.id === 'scenes-prev', null, { timeout: 5000 });
      await page.click('.sorts button.sort[data-sort=correction]');
      // Clicking that agent's point on the plane opens it again from another scene.
      const term = async (name) => Number((await page.textContent(`#agent-detail dd[data-term="${name}"] .v`)).trim());
      const [rho, infl] = [await term('ρ'), await term('normalised influence I')];
      await page.click('#scene-table tbody tr:nth-child(4) button.link'); // another scene, no agent selected
      await page.waitForSelector('#verdict', { state: 'detached' });
      const box = await page.locator('#plane-canvas').boundingBox();
      // The plane's mapping (pages/workbench/plane.rs): 520 × 400 px, margins 54/26/14/42 (left/top/right/bottom), axes padded by 0.025.
      const x = 54 + ((rho + 0.025) / 1.05) * (520 - 54 - 14);
      const y = 26 + ((1.025 - infl) / 1.05) * (400 - 26 - 42);
      await page.mouse.click(box.x + x, box.y + y);
      await page.waitForSelector('#verdict');
      assert.ok(Math.abs((await term('ρ')) - rho) < 0.02 && Math.abs((await term('normalised influence I')) - infl) < 0.03, 'the click picked the point under it');
      await page.locator('.scene-view').screenshot({ path: join(ARTIFACTS, `${tag}-scene-selected.png`) });
      // The keyboard opens a point too: focus the plane, Home (the leftmost point, named under the plane), Enter.
      await page.click('#scene-table tbody tr:nth-child(4) button.link');
      await page.waitForSelector('#verdict', { state: 'detached' });
      await page.focus('#plane-canvas');
      await page.keyboard.press('Home');
      await page.keyboard.press('ArrowRight');
      await page.waitForFunction(() => /agent \d+ · ρ = /.test(document.querySelector('#plane-hover')?.textContent ?? ''), null, { timeout: 5000 });
      const named = await page.textContent('#plane-hover');
      await page.keyboard.press('Enter');
      await page.waitForSelector('#verdict');
      const namedRho = Number(named.match(/ρ = ([0-9.]+)/)[1]);
      assert.ok(Math.abs((await term('ρ')) - namedRho) < 0.006, `Enter opened the point the cursor named (${named})`);

      // Exports: the tables as CSV and JSON (the report on the page, named
      // after its settings), the scene view as PNG; the CSV by keyboard.
      const stem = 'cadet-bench_seed0_seeds1_scenes400_theta0.26_rho0.2-0.6_lambda1_null_sigma-none_reach-closing_min1m';
      await page.focus('#export-csv');
      const csv = await download(page, tag, () => page.keyboard.press('Enter'));
      assert.equal(csv.name, `${stem}.csv`);
      const lines = csv.bytes.toString().split('\n');
      // Each table's CSV as `cadet bench --out` writes it, its name in a first column.
      assert.equal(lines[0], 'table,category,role,count,count_sd,mean_rho,mean_rho_sd,mean_i,mean_i_sd');
      assert.ok(lines.includes('table,method,p,p_sd,r,r_sd,f1,f1_sd,f1_sigma_0.5,f1_sigma_0.5_sd,f1_sigma_1.0,f1_sigma_1.0_sd,f1_sigma_1.5,f1_sigma_1.5_sd'), 'the controlled table has its header');
      assert.ok(lines.includes('table,module,csi_rho,csi_rho_sd,csi_gt,csi_gt_sd,csi_ins,csi_ins_sd,masked_pct,masked_pct_sd'), 'the probe table has its header');
      assert.ok(lines.some((l) => l.startsWith('matrix,causal-heavy,pcr,')));
      const pcrRow = lines.find((l) => l.startsWith('controlled,pcr,'))?.split(',');
      assert.equal(Number(pcrRow?.[6]).toFixed(3), f1Keys, 'the CSV holds the F1 the table shows');
      const json = await download(page, tag, () => page.click('#export-json'));
      assert.equal(json.name, `${stem}.json`);
      const report = JSON.parse(json.bytes.toString());
      assert.equal(report.config.theta, 0.26);
      assert.deepEqual(Object.keys(report).slice(0, 4), ['config', 'composition', 'controlled', 'probe']);
      assert.equal(report.controlled.methods.find((x) => x.name === 'pcr').clean.f1.toFixed(3), f1Keys);
      const png = await download(page, tag, () => page.click('#export-png'));
      assert.match(png.name, /^cadet-scene_default_noise0_seed0_scene\d+_agent\d+_pcr_theta0\.26_null\.png$/);
      assert.ok(png.bytes.subarray(0, 8).equals(PNG_MAGIC), 'a PNG file');
      assert.ok(png.bytes.length > 20000, `a real picture (${png.bytes.length} bytes)`);
      m.downloads = { csv: csv.name, json: json.name, png: png.name, png_bytes: png.bytes.length };

      // A full regenerate-and-audit (new seed) of 400 scenes, 8 times.
      const wall = [];
      const compute = [];
      for (let seed = 1; seed <= 8; seed++) {
        await page.fill('#seed', String(seed));
        await page.press('#seed', 'Enter');
        await page.waitForFunction((s) => document.getElementById('ready') && location.search.includes(`seed=${s}&`), seed, { timeout: 30000 });
        const g = await page.$eval('#t-generate', (e) => ({ ...e.dataset }));
        assert.equal(g.scenes, '400');
        wall.push(Number(g.ms));
        compute.push(Number(g.computeMs));
      }
      m.regenerate_400 = { wall_ms: stats(wall), compute_ms: stats(compute), footer: await page.textContent('#t-generate') };
      m.wasm_bytes = JSON.parse(await page.$eval('#t-wasm', (e) => e.dataset.bytes));
      m.footer_wasm = await page.textContent('#t-wasm');
      assert.ok(Object.keys(m.wasm_bytes).some((f) => f.startsWith('bench-worker')) && Object.keys(m.wasm_bytes).length === 2, JSON.stringify(m.wasm_bytes));
      for (const [file, bytes] of Object.entries(m.wasm_bytes)) {
        const served = await page.evaluate(async (f) => (await (await fetch(f)).arrayBuffer()).byteLength, file);
        assert.equal(served, bytes, `${file}: the footer shows the served size`);
        assert.ok(bytes <= 3e6, `${file} is at most 3 MB (${bytes})`);
      }
      await page.screenshot({ path: join(ARTIFACTS, `${tag}-after.png`), fullPage: true });
      assert.ok(m.regenerate_400.wall_ms.median <= 250, `regenerate-and-audit of 400 scenes in ≤ 250 ms (${JSON.stringify(m.regenerate_400.wall_ms)})`);
      const upd = m.rethreshold.updated_ms;
      assert.ok(upd.median <= 16, `re-threshold → plane and tables updated in ≤ 16 ms (${JSON.stringify(upd)})`);
      assert.deepEqual(errors, []);
      // wasm-bindgen warns once per module started with its deprecated init form (a bare URL).
      assert.deepEqual(warnings.filter((w) => w.includes('deprecated')), [], 'no deprecation warning from the page or its worker');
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
    // A value between the slider's steps is the run's: shown whole, not rounded to the step.
    const between = await open(browser, '?theta=0.537&scenes=60');
    assert.equal(await between.page.textContent('#theta-value'), '0.537');
    assert.equal(await shared.page.$eval('#criterion', (s) => s.value), 'influence-only');
    assert.match(await shared.page.textContent('#verdict'), /^Agent 0: .* by influence-only/);
    // A filter that hides the open scene leaves it open, and the inspector says so.
    const sceneEnv = (await shared.page.textContent('#inspector-scene')).match(/ · (sunny|rain|night) · /)[1];
    const other = sceneEnv === 'night' ? 'rain' : 'night';
    await shared.page.selectOption('#env', other);
    await shared.page.waitForFunction((o) => document.querySelector('#inspector-scene')?.textContent.includes(`(not in the scene list, which shows ${o} only)`), other);
    await shared.page.selectOption('#env', sceneEnv);
    await shared.page.waitForFunction(() => !document.querySelector('#inspector-scene')?.textContent.includes('not in the scene list'));
    const { page } = await open(browser, '?theta=abc&scenes=60');
    assert.match(await page.textContent('#notices'), /theta="abc" ignored/);
    // The notices' live region was in the page before them; the progress in the bar is not live.
    assert.equal(await page.getAttribute('#notices-region', 'role'), 'status');
    assert.equal(await page.$('#progress[aria-live]'), null);
    // Dismissed, the keyboard goes on to the page, not to nowhere.
    await page.focus('#notices button');
    await page.keyboard.press('Enter');
    await page.waitForFunction(() => !document.querySelector('#notices') && document.activeElement?.id === 'main', null, { timeout: 5000 });
    assert.equal(await page.textContent('#theta-value'), '0.50');
  } finally {
    await browser.close();
  }
});

after(() => {
  const native = process.env.CADET_NATIVE;
  if (native && existsSync(native)) {
    measured.native = JSON.parse(readFileSync(native, 'utf8'));
    measured.wasm_vs_native = {};
    for (const mode of ['webgpu', 'webgl2']) {
      const m = measured[mode];
      if (!m?.regenerate_400 || !m?.rethreshold) continue;
      measured.wasm_vs_native[mode] = {
        generate_audit_400: Math.round((m.regenerate_400.compute_ms.median / measured.native.generate_audit_ms_median) * 100) / 100,
        rescore: Math.round((m.rethreshold.core_rescore_ms.median / measured.native.rescore_ms_median) * 100) / 100,
      };
    }
  }
  writeFileSync(join(ARTIFACTS, 'measured.json'), JSON.stringify(measured, null, 2));
  console.log('measured:', JSON.stringify(measured));
});
