// Upload with a progress bar, then follow the analysis job until it is done, then open the session.
(function () {
  const form = document.getElementById("upload-form");
  const box = document.getElementById("progress-box");
  const phase = document.getElementById("phase");
  const step = document.getElementById("step");
  const up = document.getElementById("upload-progress");
  const job = document.getElementById("job-progress");
  const err = document.getElementById("upload-error");

  function fail(message) {
    err.textContent = message;
    phase.textContent = "Failed";
    form.querySelector("button").disabled = false;
  }

  function poll(jobUrl, sessionUrl) {
    fetch(jobUrl).then((r) => {
      if (r.status === 404) throw new Error("gone");
      return r.json();
    }).then((j) => {
      job.value = j.progress;
      step.textContent = `${j.step} (${Math.round(j.progress * 100)} %)`;
      if (j.status === "done") {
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
    box.hidden = false;
    form.querySelector("button").disabled = true;
    phase.textContent = "Uploading";
    const data = new FormData();
    data.append("archive", file);
    const xhr = new XMLHttpRequest();
    xhr.open("POST", form.action);
    // With VANTAGE_TOKEN set, a cookie-authenticated change must carry this header (CSRF protection).
    xhr.setRequestHeader("X-Requested-With", "vantage");
    xhr.upload.onprogress = (e) => {
      if (e.lengthComputable) {
        up.value = e.loaded / e.total;
        step.textContent = `${(e.loaded / 2 ** 20).toFixed(1)} of ${(e.total / 2 ** 20).toFixed(1)} MiB`;
      }
    };
    xhr.onload = () => {
      let body = {};
      try { body = JSON.parse(xhr.responseText); } catch (e) { /* not JSON */ }
      if (xhr.status === 202) {
        up.value = 1;
        phase.textContent = "Analysing";
        poll(body.job_url, body.session_url);
      } else {
        fail(body.detail || `upload failed (HTTP ${xhr.status})`);
      }
    };
    xhr.onerror = () => fail("the upload was interrupted");
    xhr.send(data);
  });
})();
