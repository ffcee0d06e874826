// The dashboard's acceptance walk-through in a real headless Chromium, run by
// tests/browser.rs against a live `demine demo` (or by hand against the mock):
// log in, watch a robot move and a target appear, open it, decide Avoid, check
// the audit, then check that a viewer can change nothing. Saves screenshots.
//
// Environment: DEMINE_URL (http://127.0.0.1:PORT), DEMINE_OPERATOR_PASSWORD,
// DEMINE_SHOT_DIR (screenshots), CHROMIUM (default /usr/bin/chromium),
// DEMINE_TARGET_TIMEOUT_S (how long to wait for a reconstructed target).
// Protocol with the caller: lines "STEP ...", "RESTART" (the caller restarts
// the base station and answers "RESTARTED" on stdin), last line "PASS"/"FAIL".
import fs from 'node:fs';
import path from 'node:path';
import readline from 'node:readline';
import { chromium } from 'playwright-core';

const BASE = process.env.DEMINE_URL || 'http://127.0.0.1:8099';
const OP_PASS = process.env.DEMINE_OPERATOR_PASSWORD || 'pw';
const SHOTS = process.env.DEMINE_SHOT_DIR || path.resolve('docs/img');
const EXE = process.env.CHROMIUM || '/usr/bin/chromium';
const TARGET_TIMEOUT_MS = Number(process.env.DEMINE_TARGET_TIMEOUT_S || 300) * 1000;
const RESTART = process.env.DEMINE_RESTART === '1';
const STEP_MS = 20000;

const step = (msg) => console.log(`STEP ${msg}`);
const fail = (msg) => {
  throw new Error(msg);
};

const stdinLines = readline.createInterface({ input: process.stdin });
const nextLine = () => new Promise((resolve) => stdinLines.once('line', resolve));
async function withTimeout(p, ms, what) {
  let timer;
  const t = new Promise((_, rej) => (timer = setTimeout(() => rej(new Error(`timed out after ${ms / 1000} s: ${what}`)), ms)));
  try {
    return await Promise.race([p, t]);
  } finally {
    clearTimeout(timer);
  }
}

// Console errors and uncaught exceptions of one page; `allow` lists the
// messages a step provokes on purpose.
function watch(page, name, errors, allow) {
  page.on('console', (m) => {
    if (m.type() !== 'error') return;
    const where = m.location() && m.location().url ? ` (${m.location().url})` : '';
    const text = `${m.text()}${where}`;
    if (allow.some((a) => a(text))) return;
    errors.push(`[${name}] console error: ${text}`);
  });
  page.on('pageerror', (e) => errors.push(`[${name}] uncaught: ${e.message}`));
}

async function login(page, user, pass) {
  await page.goto(BASE + '/', { timeout: STEP_MS, waitUntil: 'load' });
  // The dashboard must load in under 2 s on the demo.
  const loadMs = await page.evaluate(() => {
    const nav = performance.getEntriesByType('navigation')[0];
    return nav ? nav.loadEventEnd - nav.startTime : 0;
  });
  console.log(`LOAD_MS ${loadMs.toFixed(0)}`);
  if (!(loadMs > 0 && loadMs < 2000)) throw new Error(`dashboard took ${loadMs} ms to load (limit 2000 ms)`);
  await page.locator('#login').waitFor({ state: 'visible', timeout: STEP_MS });
  await page.fill('#login-user', user);
  await page.fill('#login-pass', pass);
  await page.click('#login-submit', { timeout: STEP_MS });
  await page.locator('#login').waitFor({ state: 'hidden', timeout: STEP_MS });
  const who = await page.textContent('#whoami');
  if (!who.includes(user)) fail(`after login the header says ${JSON.stringify(who)}, not ${user}`);
}

async function shot(page, name) {
  fs.mkdirSync(SHOTS, { recursive: true });
  await page.screenshot({ path: path.join(SHOTS, `dashboard-${name}.png`), timeout: STEP_MS });
}

async function main() {
  const errors = [];
  const allowedNow = []; // filled around deliberate failures
  const browser = await chromium.launch({
    executablePath: EXE,
    headless: true,
    timeout: 60000,
    // Playwright adds --headless and a fresh temporary --user-data-dir itself.
    args: ['--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run', '--disable-background-networking', '--disable-component-update', '--disable-sync'],
  });
  try {
    // ---------------------------------------------------------- operator --
    const opCtx = await browser.newContext({ viewport: { width: 1366, height: 768 } });
    const op = await opCtx.newPage();
    watch(op, 'operator', errors, allowedNow);
    step('log in as operator');
    await login(op, 'operator', OP_PASS);
    await shot(op, 'map');

    step('a robot moves');
    await op.click('#tab-robots');
    const row = op.locator('.robot-row[data-robot-id]').first();
    await row.waitFor({ state: 'visible', timeout: 60000 });
    const robotId = await row.getAttribute('data-robot-id');
    const posOf = () => op.locator(`.robot-row[data-robot-id="${robotId}"] .robot-pos`).textContent();
    const p0 = await posOf();
    await op.waitForFunction(
      ([id, before]) => {
        const e = document.querySelector(`.robot-row[data-robot-id="${id}"] .robot-pos`);
        return e && e.textContent !== before && e.textContent !== '—';
      },
      [robotId, p0],
      { timeout: 60000 },
    );
    const p1 = await posOf();
    step(`robot ${robotId} moved from ${p0} to ${p1}`);
    await shot(op, 'robots');

    step('map zoom buttons');
    const s0 = Number(await op.getAttribute('#map', 'data-scale'));
    await op.click('#zoom-in');
    await op.waitForFunction((s) => Number(document.getElementById('map').dataset.scale) > s, s0, { timeout: STEP_MS });
    await op.click('#zoom-fit');

    step('a target appears and is reconstructed');
    await op.click('#tab-targets');
    await op.locator('.target-row[data-target-id]').first().waitFor({ state: 'visible', timeout: TARGET_TIMEOUT_MS });
    const recon = op.locator('.target-row[data-state="reconstructed"]').first();
    await recon.waitFor({ state: 'visible', timeout: TARGET_TIMEOUT_MS });
    const targetId = await recon.getAttribute('data-target-id');
    step(`open target ${targetId}`);
    await recon.click();
    await op.locator('#panel-target').waitFor({ state: 'visible', timeout: STEP_MS });
    await op.waitForFunction(() => {
      const img = document.getElementById('target-image');
      return img && !img.hidden && img.complete && img.naturalWidth > 0;
    }, null, { timeout: 30000 });
    const natural = await op.evaluate(() => document.getElementById('target-image').naturalWidth);
    step(`reconstruction image loaded, ${natural} px wide`);
    const cls = await op.textContent('#target-shape');
    if (!/class/.test(cls)) fail('the shape report shows no class');
    await shot(op, 'target');

    step('decide avoid');
    if (await op.isDisabled('#decide-avoid')) fail('Avoid is disabled for an operator');
    await op.fill('#decision-note', 'browser test: keep out');
    await op.click('#decide-avoid');
    await op.waitForFunction(() => document.getElementById('target-state').textContent === 'decided', null, { timeout: STEP_MS });
    await op.waitForFunction((id) => {
      const r = document.querySelector(`.target-row[data-target-id="${id}"]`);
      return r && r.dataset.state === 'decided' && r.dataset.decision === 'avoid';
    }, targetId, { timeout: STEP_MS });
    await op.waitForFunction((id) => document.getElementById('map').dataset.keepout.split(' ').includes(id), targetId, { timeout: STEP_MS });
    const said = await op.textContent('#target-decision');
    if (!/AVOID by operator/.test(said)) fail(`decision line says ${JSON.stringify(said)}`);
    await shot(op, 'decided');

    step('the decision is in the audit list');
    await op.click('#tab-audit');
    await op.waitForFunction((id) => [...document.querySelectorAll('#audit-list li[data-action="decision"]')].some((li) => li.textContent.includes(`target ${id}: avoid`) && li.textContent.includes('operator')), targetId, { timeout: STEP_MS });
    await shot(op, 'audit');

    step('the mission report opens with the coverage and the robot');
    await op.click('#report-box summary');
    await op.waitForFunction(() => {
      const text = document.getElementById('report').textContent;
      return text.includes('covered (5 cm cells)') && /\d %/.test(text) && text.includes('husky-1');
    }, null, { timeout: STEP_MS });

    // ------------------------------------------------------------ viewer --
    step('log in as viewer in a fresh context');
    const viewCtx = await browser.newContext({ viewport: { width: 1366, height: 768 } });
    const view = await viewCtx.newPage();
    const viewerAllowed = [];
    watch(view, 'viewer', errors, viewerAllowed);
    await login(view, 'viewer', 'viewer');
    await view.click('#tab-targets');
    const vrow = view.locator(`.target-row[data-target-id="${targetId}"]`);
    await vrow.waitFor({ state: 'visible', timeout: STEP_MS });
    await vrow.click();
    await view.waitForFunction(() => document.getElementById('target-state').textContent === 'decided', null, { timeout: STEP_MS });
    for (const id of ['#decide-avoid', '#decide-ignore']) {
      if (!(await view.isDisabled(id))) fail(`${id} is enabled for a viewer`);
      const tip = (await view.getAttribute(id, 'title')) || '';
      if (!/operator/i.test(tip)) fail(`${id} has no tooltip saying why it is disabled (title ${JSON.stringify(tip)})`);
    }
    await view.click('#tab-robots');
    await view.locator('.robot-row[data-robot-id] button[data-action="pause"]').first().waitFor({ state: 'visible', timeout: STEP_MS });
    const enabled = await view.$$eval('.robot-row button, #send-mission, #draw-field', (bs) => bs.filter((b) => !b.disabled).map((b) => b.textContent));
    if (enabled.length) fail(`viewer has enabled controls: ${enabled.join(', ')}`);
    await shot(view, 'viewer');

    step('a viewer POSTing a decision gets 403');
    viewerAllowed.push((t) => /status of 403/.test(t) && t.includes('/decision'));
    const status = await view.evaluate(async (id) => {
      const r = await fetch(`/api/targets/${id}/decision`, { method: 'POST', headers: { 'Content-Type': 'application/json' }, body: JSON.stringify({ decision: 'ignore', note: 'viewer try' }) });
      return r.status;
    }, targetId);
    if (status !== 403) fail(`viewer decision POST answered ${status}, not 403`);
    viewerAllowed.pop();

    step('tablet layout');
    await view.setViewportSize({ width: 820, height: 1180 });
    await view.click('#tab-targets');
    await view.waitForTimeout(300);
    await shot(view, 'tablet');
    await viewCtx.close();

    // ---------------------------------------------- base-station restart --
    if (RESTART) {
      step('base station restart: banner, then live again');
      const during = (t) => /ERR_CONNECTION_REFUSED|ERR_CONNECTION_RESET|ERR_EMPTY_RESPONSE|ERR_INCOMPLETE_CHUNKED|status of 401/.test(t);
      allowedNow.push(during);
      console.log('RESTART');
      await op.locator('#banner').waitFor({ state: 'visible', timeout: 30000 });
      const answer = await withTimeout(nextLine(), 120000, 'the caller restarting the base station');
      if (answer.trim() !== 'RESTARTED') fail(`caller answered ${JSON.stringify(answer)}`);
      await op.locator('#banner').waitFor({ state: 'hidden', timeout: 60000 });
      await op.waitForFunction(() => document.getElementById('conn').dataset.state === 'live', null, { timeout: STEP_MS });
      step('reconnected by itself');
      await shot(op, 'reconnected');
    }
    await opCtx.close();
  } finally {
    await browser.close().catch(() => {});
  }
  if (errors.length) fail(`console errors:\n  ${errors.join('\n  ')}`);
}

withTimeout(main(), TARGET_TIMEOUT_MS + 8 * 60000, 'the whole browser walk-through')
  .then(() => {
    console.log('PASS');
    process.exit(0);
  })
  .catch((e) => {
    console.log(`FAIL ${e && e.stack ? e.stack : e}`);
    process.exit(1);
  });
