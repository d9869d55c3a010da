// End-to-end test of the "Audit a planner" page (`?page=audit`) against a
// running `cadet serve --models fixtures --data <temp dir>` (CADET_URL,
// started by scripts/test-web.sh): playwright-core drives Debian's
// Chromium. A real audit of the 8 planted-head fixture frames streams in
// (progress, frame rows, bird's-eye view, summary, figures), a malformed
// frame is refused in words, a past run reopens from the history, and a
// 401 brings up the token field. Screenshots go to CADET_ARTIFACTS.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readdirSync } from 'node:fs';
import { dirname, join, resolve } from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';
import { ARTIFACTS, BASE_ARGS, URL, unnamedControls } from './common.mjs';

const ROOT = resolve(dirname(fileURLToPath(import.meta.url)), '..', '..');
const PLANTED = join(ROOT, 'fixtures', 'frames', 'planted');
const FRAMES = readdirSync(PLANTED).filter((f) => f.endsWith('.safetensors')).sort().map((f) => join(PLANTED, f));
const TRUNCATED = join(ROOT, 'fixtures', 'malformed', 'truncated.safetensors');

async function open(browser, query = '?page=audit') {
  const page = await browser.newPage({ viewport: { width: 1440, height: 1400 } });
  const errors = [];
  page.on('pageerror', (e) => { errors.push(e.message); console.log(`pageerror: ${e.message.slice(0, 500)}`); });
  page.on('console', (m) => { if (m.type() === 'error') console.log(`console error: ${m.text().slice(0, 500)}`); });
  await page.goto(URL + query);
  return { page, errors };
}

const rows = (page) => page.$$eval('#frame-table tbody tr', (r) => r.length);

test('audit a planner: upload, stream, summary, bird’s-eye view, errors, history', async () => {
  assert.equal(FRAMES.length, 8, 'the planted fixture frames');
  const browser = await chromium.launch({ executablePath: '/usr/bin/chromium', args: BASE_ARGS });
  try {
    const { page, errors } = await open(browser);
    // The page switch, and the server's models in the select.
    assert.equal(await page.getAttribute('nav.pages a[aria-current=page]', 'href'), '?page=audit');
    await page.waitForSelector('#audit-model option[value=planted_head]', { state: 'attached', timeout: 30000 });
    await page.selectOption('#audit-model', 'planted_head');
    assert.match(await page.textContent('#audit-model-detail'), /cumulative waypoints.*agent_features \[1, N, 16\]/);

    // Frames through the file input; parameters by keyboard-typed values.
    await page.setInputFiles('#frame-files', FRAMES);
    await page.waitForFunction(() => document.querySelector('#file-summary')?.textContent.startsWith('8 frame file(s)'));
    assert.equal(await page.$$eval('#file-list li', (l) => l.length), 8);
    await page.fill('#audit-theta', '0.45');
    await page.press('#audit-theta', 'Tab');
    await page.selectOption('#audit-removal', 'mask');

    // Start: the run streams in.
    await page.click('#start-audit');
    await page.waitForSelector('#run-title code', { timeout: 30000 });
    await page.waitForFunction(() => document.querySelectorAll('#frame-table tbody tr').length === 8, null, { timeout: 60000 });
    await page.waitForSelector('#summary', { timeout: 60000 });
    assert.equal(await page.textContent('#run-status'), 'done');
    assert.equal(await page.getAttribute('#progress-ablation', 'value'), '8');
    assert.equal(await page.getAttribute('#progress-masking', 'value'), '8');
    assert.match(await page.textContent('#run .sub'), /planted_head · 8 frame file\(s\) · θ 0\.45/);
    assert.deepEqual(await page.$$eval('#frame-table tbody tr:first-child td', (t) => t.map((c) => c.textContent.trim())).then((c) => c.slice(0, 4)),
      ['1', 'planted-000', 'sunny', '6']);
    // Plan correction: the largest base-to-TCM distance, in metres.
    const corrections = await page.$$eval('#frame-table tbody td[data-value]', (t) => t.map((c) => Number(c.dataset.value)));
    assert.equal(corrections.length, 8);
    assert.ok(corrections.some((c) => c > 1) && corrections.every((c) => c >= 0), `plan corrections ${corrections}`);

    // The summary's numbers.
    const ratio = await page.textContent('#summary-influence tbody tr:nth-child(3) td:last-child');
    assert.match(ratio, /^\d+\.\d\d$/, `influence ratio "${ratio}"`);
    assert.ok(Number(ratio) > 1, 'causal agents move the plan more than spurious ones');
    const l2 = Number(await page.getAttribute('#summary-stp3 tbody tr:first-child td:nth-child(2)', 'data-value'));
    assert.ok(l2 > 0, `base L2 at 1 s (${l2})`);
    for (const id of ['masking', 'uniad', 'internal', 'cost']) assert.ok(await page.$(`#summary-${id} tbody tr`), `summary table ${id}`);
    // The server's figures, fetched and shown.
    await page.waitForFunction(() => [...document.querySelectorAll('#figures img')].filter((i) => i.complete && i.naturalWidth > 0).length >= 3, null, { timeout: 30000 });
    assert.ok((await page.getAttribute('#figures img', 'alt')).length > 10, 'figures have alt text');

    // A frame row selects its frame; the bird's-eye view draws it.
    await page.click('#frame-table tbody tr:nth-child(3) button.link');
    await page.waitForFunction(() => document.querySelector('#bev-frame')?.textContent.startsWith('planted-002'));
    const drawn = await page.$$eval('#bev svg .agent', (a) => a.length);
    assert.ok(drawn >= 3, `agents drawn (${drawn})`);
    assert.ok(await page.$('#bev svg .plan-base polyline.plan-line'), 'the base plan');
    assert.ok(await page.$('#bev svg .plan-tcm polyline.plan-line'), 'the TCM plan');
    assert.equal(await page.$$eval('#bev svg .mark-flag', (m) => m.length), await page.textContent('#frame-table tbody tr:nth-child(3) td:nth-child(5)').then(Number));
    assert.equal(await page.$$eval('#agent-table tbody tr', (r) => r.length), 5);
    await page.focus('#bev-next'); // keyboard: the next frame by its button
    await page.keyboard.press('Enter');
    await page.waitForFunction(() => document.querySelector('#bev-frame')?.textContent.startsWith('planted-003'));
    await page.click('#agent-table tbody tr:first-child button.link');
    await page.waitForSelector('#bev svg .mark-selected');
    await page.screenshot({ path: join(ARTIFACTS, 'audit-page.png'), fullPage: true });
    await page.locator('.bev').screenshot({ path: join(ARTIFACTS, 'audit-bev.png') });
    await page.locator('#summary').screenshot({ path: join(ARTIFACTS, 'audit-summary.png') });
    await page.locator('.side').screenshot({ path: join(ARTIFACTS, 'audit-side.png') });

    // Every control is named.
    const a11y = await unnamedControls(page);
    assert.ok(a11y.count > 20, `controls in the accessibility tree (${a11y.count})`);
    assert.deepEqual(a11y.unnamed, [], 'every control has an accessible name');

    // A malformed frame: refused, in words.
    await page.click('#clear-files');
    await page.setInputFiles('#frame-files', [TRUNCATED]);
    await page.waitForFunction(() => document.querySelector('#file-summary')?.textContent.startsWith('1 frame file(s)'));
    await page.click('#start-audit');
    await page.waitForFunction(() => (document.querySelector('#audit-error')?.textContent ?? '').includes('truncated.safetensors'), null, { timeout: 30000 });
    const refused = await page.textContent('#audit-error');
    assert.match(refused, /^The server refused the audit: frame file `truncated\.safetensors`: not a valid safetensors file/);
    await page.locator('.new-audit').screenshot({ path: join(ARTIFACTS, 'audit-error.png') });

    // The history: the run is listed; reopening it streams it again from the start.
    await page.waitForSelector('#history .run-entry.current');
    const id = await page.textContent('#run-title code');
    assert.equal(await page.getAttribute('#history .run-entry:first-child', 'data-id'), id);
    await page.goto(`${URL}?page=audit`);
    await page.waitForSelector('#history .run-entry');
    assert.ok(!(await page.$('#frame-table')), 'no run open on a fresh page');
    await page.click(`#history .run-entry[data-id="${id}"] .run-open`);
    await page.waitForFunction(() => document.querySelectorAll('#frame-table tbody tr').length === 8, null, { timeout: 30000 });
    await page.waitForSelector('#summary');
    assert.equal(await page.textContent('#summary-influence tbody tr:nth-child(3) td:last-child'), ratio, 'the same run, the same numbers');
    await page.waitForFunction((id) => new URLSearchParams(location.search).get('run') === id, id);
    assert.deepEqual(errors, [], 'no page errors');
  } finally {
    await browser.close();
  }
});

test('audit a planner: a 401 shows the token field, and the token is sent', async () => {
  const browser = await chromium.launch({ executablePath: '/usr/bin/chromium', args: BASE_ARGS });
  try {
    const page = await browser.newPage({ viewport: { width: 1440, height: 900 } });
    const sent = [];
    // A server with --token, as the browser sees it: 401 until the right bearer token comes.
    await page.route('**/api/**', async (route) => {
      const auth = route.request().headers().authorization ?? '';
      sent.push(auth);
      if (auth !== 'Bearer s3cret') {
        await route.fulfill({ status: 401, contentType: 'application/json',
          body: JSON.stringify({ error: { code: 'unauthorized', message: 'send `Authorization: Bearer <token>` (the server\'s --token)' } }) });
      } else {
        await route.continue();
      }
    });
    await page.goto(`${URL}?page=audit`);
    await page.waitForSelector('#api-token');
    assert.match(await page.textContent('#models-status'), /Could not list the models: send `Authorization: Bearer <token>`/);
    assert.equal(await page.getByLabel(/needs a token/).getAttribute('id'), 'api-token');
    await page.fill('#api-token', 's3cret');
    await page.press('#api-token', 'Enter');
    await page.waitForSelector('#audit-model option[value=planted_head]', { state: 'attached', timeout: 30000 });
    assert.ok(sent.includes('Bearer s3cret'), 'the token goes with the requests');
    assert.equal(await page.evaluate(() => sessionStorage.getItem('cadet-token')), 's3cret', 'kept for this tab');
    await page.screenshot({ path: join(ARTIFACTS, 'audit-token.png') });
  } finally {
    await browser.close();
  }
});
