// Upload with a progress bar, then follow the analysis job until it is done, then open the session.
// One line per stage (the upload, then each stage the job reports, its counter such as "21/48 images" shown
// in place), with the time it took (the job's own record of its stages, so a stage shorter than a poll keeps its
// line). The analysis bar is weighted by each stage's share of the time of past
// analyses measured in this browser (localStorage), when there are any, and shows an estimate of the time left.
(function () {
  const form = document.getElementById("upload-form");
  const box = document.getElementById("progress-box");
  const phase = document.getElementById("phase");
  const sep = document.getElementById("step-sep");
  const step = document.getElementById("step");
  const up = document.getElementById("upload-progress");
  const upStatus = document.getElementById("upload-status");
  const job = document.getElementById("job-progress");
  const jobStatus = document.getElementById("job-status");
  const times = document.getElementById("step-times");
  const err = document.getElementById("upload-error");
  const hint = document.getElementById("upload-hint");
  const MiB = 2 ** 20;
  let current = null; // {name, started, item} of the step being timed
  let jobStarted = null;
  let ticker = null;

  const SHARES_KEY = "vantage-stage-shares";  // {stage: mean share of an analysis' time, n: analyses measured}
  const stages = new Map();  // stage name → {name, counter, started, spent, item}
  let serverNames = [];  // the job's stages as last read from it, in order
  let shown = 0;  // the analysis bar never goes back

  const seconds = (ms) => `${(ms / 1000).toFixed(1)} s`;

  /** A job step as (stage, counter, fraction done within the stage): "detecting the board: 21/48 images" →
   * ("detecting the board", "21/48 images", 0.4375). */
  function parseStep(text) {
    const m = /^(.*?)[:\s(]*(\d+)\s*\/\s*(\d+)(.*)$/.exec(text || "");
    if (!m || !m[1]) return { stage: text, counter: "", frac: null };
    const done = Number(m[2]), total = Number(m[3]);
    return { stage: m[1].trim(), counter: `${done}/${total}${m[4].replace(/\)$/, "")}`.trim(),
      frac: total > 0 ? Math.min(1, done / total) : null };
  }

  function render(entry, now) {
    const spent = entry.spent + (entry === current ? now - entry.started : 0);
    entry.item.textContent = `${entry.name}${entry.counter ? ` (${entry.counter})` : ""}: ${seconds(spent)}`;
  }

  // Close the stage being timed (if any) and time `name`: a stage seen before is continued on its own line.
  function startStep(name, counter) {
    const now = performance.now();
    if (current) { current.spent += now - current.started; render(current, now); }
    if (name === null) { current = null; return; }
    let entry = stages.get(name);
    if (!entry) {
      const item = document.createElement("li");
      times.appendChild(item);
      entry = { name, counter: "", spent: 0, started: now, item };
      stages.set(name, entry);
    }
    entry.started = now;
    entry.counter = counter || "";
    current = entry;
    render(current, now);
  }

  /** The job's own record of its stages (name, seconds spent, latest step; in the order first entered): a line
   * for each, even a stage that began and ended between two polls. The stage of the job's current `step` is
   * timed on from here until the next poll, unless `done`. A record that no longer starts with the stages read
   * before, or whose time in a stage went back, is a new run of the job (a retry after a lost worker): the old
   * run's lines go. */
  function syncStages(list, step, done) {
    const now = performance.now();
    const names = list.map((s) => s.stage);
    const restarted = serverNames.some((name, i) => names[i] !== name)
      || list.some((s) => serverNames.includes(s.stage) && s.seconds * 1000 < stages.get(s.stage).spent - 1);
    if (restarted) {
      for (const name of serverNames) {
        const entry = stages.get(name);
        if (entry) { entry.item.remove(); stages.delete(name); }
      }
      if (current && serverNames.includes(current.name)) current = null;
    }
    if (current && !names.includes(current.name)) {  // the page's own line (the wait): it ended as the job began
      const wait = current;
      const jobSpent = list.reduce((a, s) => a + s.seconds * 1000, 0);
      current = null;
      wait.spent += Math.max(0, now - wait.started - jobSpent);
      render(wait, now);
    }
    for (const s of list) {
      let entry = stages.get(s.stage);
      if (!entry) {
        const item = document.createElement("li");
        times.appendChild(item);
        entry = { name: s.stage, counter: "", spent: 0, started: now, item };
        stages.set(s.stage, entry);
      }
      entry.spent = s.seconds * 1000;
      entry.started = now;
      entry.counter = parseStep(s.step || "").counter;
    }
    const active = parseStep(step).stage;
    current = done ? null : stages.get(names.includes(active) ? active : names[names.length - 1]);
    serverNames = names;
    for (const s of list) render(stages.get(s.stage), now);
  }

  function pastShares() {
    try { return JSON.parse(localStorage.getItem(SHARES_KEY) || "null"); } catch (e) { return null; }
  }

  /** After a finished analysis: fold each stage's share of its time into the running mean of past ones. */
  function rememberShares() {
    const analysed = [...stages.values()].filter((e) => e.name !== "Upload" && !e.name.startsWith("Waiting"));
    const total = analysed.reduce((a, e) => a + e.spent, 0);
    if (!(total > 0)) return;
    const old = pastShares() || { n: 0, shares: {} };
    const n = Math.min(old.n, 9);  // the last ten analyses or so
    const shares = { ...old.shares };
    for (const e of analysed) shares[e.name] = ((shares[e.name] || 0) * n + e.spent / total) / (n + 1);
    for (const k of Object.keys(shares)) if (!analysed.some((e) => e.name === k)) shares[k] *= n / (n + 1);
    try { localStorage.setItem(SHARES_KEY, JSON.stringify({ n: n + 1, shares })); } catch (e) { /* private mode */ }
  }

  /** The analysis' fraction done: weighted by the past stage shares when every stage seen so far has one,
   * otherwise the job's own progress. Never less than what was shown before. */
  function weighted(serverProgress, step) {
    const past = pastShares();
    let p = serverProgress;
    const seen = [...stages.values()].filter((e) => e.name !== "Upload" && !e.name.startsWith("Waiting"));
    if (past && past.shares && seen.length && seen.every((e) => e.name in past.shares)) {
      const finished = seen.filter((e) => e !== current).reduce((a, e) => a + past.shares[e.name], 0);
      const within = step.frac === null ? 0.5 : step.frac;
      p = Math.min(0.99, finished + (current && current.name in past.shares ? past.shares[current.name] * within : 0));
    }
    shown = Math.max(shown, p);
    return shown;
  }

  function tick() {
    const now = performance.now();
    if (current) render(current, now);
    if (jobStarted !== null) {
      const elapsed = now - jobStarted;
      let text = `${Math.round(job.value * 100)} % · ${seconds(elapsed)}`;
      if (job.value >= 0.03 && job.value < 1) text += ` · about ${seconds(elapsed * (1 - job.value) / job.value)} left`;
      jobStatus.textContent = text;
    }
  }

  function finish() {
    startStep(null);
    clearInterval(ticker);
    ticker = null;
  }

  function fail(message) {
    finish();
    err.textContent = message;
    phase.textContent = "Failed";
    sep.hidden = true;
    step.textContent = "";
    // A whole session given where an extension is expected: point at the upload page.
    hint.hidden = !/use Upload/.test(message) || window.location.pathname === "/upload";
    form.querySelector("button").disabled = false;
  }

  function poll(jobUrl, sessionUrl) {
    fetch(jobUrl).then((r) => {
      if (r.status === 404) throw new Error("gone");
      return r.json();
    }).then((j) => {
      const parsed = parseStep(j.step);
      if (j.stages && j.stages.length) syncStages(j.stages, j.step, j.status === "done");
      else if (j.step && (!current || current.name !== parsed.stage)) startStep(parsed.stage, parsed.counter);
      else if (current) current.counter = parsed.counter;
      job.value = j.status === "done" ? 1 : weighted(j.progress, parsed);
      step.textContent = `${j.step} (${Math.round(job.value * 100)} %)`;
      tick();
      if (j.status === "done") {
        finish();
        rememberShares();
        phase.textContent = "Done";
        window.location.assign(sessionUrl);
      } else if (j.status === "failed") {
        fail(j.error || "the analysis failed");
      } else {
        setTimeout(() => poll(jobUrl, sessionUrl), 400);
      }
    }).catch((e) => {
      if (e.message === "gone") fail("the job no longer exists (was the server's database reset?)");
      else setTimeout(() => poll(jobUrl, sessionUrl), 1000);
    });
  }

  form.addEventListener("submit", (event) => {
    event.preventDefault();
    const file = document.getElementById("archive").files[0];
    if (!file) return;
    err.textContent = "";
    hint.hidden = true;
    times.replaceChildren();
    stages.clear();
    serverNames = [];
    shown = 0;
    box.hidden = false;
    form.querySelector("button").disabled = true;
    phase.textContent = "Uploading";
    sep.hidden = false;
    step.textContent = `${file.name}, ${(file.size / MiB).toFixed(1)} MiB`;
    up.value = 0;
    job.value = 0;
    upStatus.textContent = "";
    jobStatus.textContent = "";
    jobStarted = null;
    const uploadStarted = performance.now();
    startStep("Upload");
    ticker = setInterval(tick, 250);
    const data = new FormData();
    data.append("archive", file);
    const xhr = new XMLHttpRequest();
    xhr.open("POST", form.action);
    // With VANTAGE_TOKEN set, a cookie-authenticated change must carry this header (CSRF protection).
    xhr.setRequestHeader("X-Requested-With", "vantage");
    xhr.upload.onprogress = (e) => {
      if (e.lengthComputable && e.total > 0) {
        up.value = e.loaded / e.total;
        upStatus.textContent = `${(e.loaded / MiB).toFixed(1)} of ${(e.total / MiB).toFixed(1)} MiB · `
          + seconds(performance.now() - uploadStarted);
      }
    };
    xhr.onload = () => {
      let body = {};
      try { body = JSON.parse(xhr.responseText); } catch (e) { /* not JSON */ }
      if (xhr.status === 202) {
        up.value = 1;
        upStatus.textContent = `${(file.size / MiB).toFixed(1)} MiB in ${seconds(performance.now() - uploadStarted)}`;
        phase.textContent = "Analysing";
        step.textContent = "queued";
        jobStarted = performance.now();
        startStep("Waiting for the analysis to start");
        poll(body.job_url, body.session_url);
      } else {
        upStatus.textContent = `refused by the server (HTTP ${xhr.status})`;
        fail(body.detail || `upload failed (HTTP ${xhr.status})`);
      }
    };
    xhr.onerror = () => {
      upStatus.textContent = up.value > 0 ? `interrupted at ${Math.round(up.value * 100)} %` : "not sent";
      fail("the upload was interrupted (is the server running?)");
    };
    xhr.send(data);
  });
})();
