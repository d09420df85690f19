// Upload with a progress bar, then follow the analysis job until it is done, then open the session.
// Each step (the upload, then each step the job reports) is listed with the time it took.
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

  const seconds = (ms) => `${(ms / 1000).toFixed(1)} s`;

  function render(entry, now) {
    entry.item.textContent = `${entry.name}: ${seconds(now - entry.started)}`;
  }

  // Close the step being timed (if any) and start timing `name`.
  function startStep(name) {
    const now = performance.now();
    if (current) render(current, now);
    if (name === null) { current = null; return; }
    const item = document.createElement("li");
    times.appendChild(item);
    current = { name, started: now, item };
    render(current, now);
  }

  function tick() {
    const now = performance.now();
    if (current) render(current, now);
    if (jobStarted !== null) jobStatus.textContent = `${Math.round(job.value * 100)} % · ${seconds(now - jobStarted)}`;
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
      job.value = j.progress;
      if (j.step && (!current || current.name !== j.step)) startStep(j.step);
      step.textContent = `${j.step} (${Math.round(j.progress * 100)} %)`;
      tick();
      if (j.status === "done") {
        finish();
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
