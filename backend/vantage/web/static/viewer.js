/* The 3D panel's status line (_viewer.html): over the Rerun iframe until the viewer has received the whole
   recording, so the page says what it is waiting for instead of the viewer's "No data available". The iframe
   is same-origin: its Resource Timing entries tell when its WebAssembly and the .rrd have arrived (an entry is
   added when a response has been read to its end). */
(function () {
  "use strict";
  const POLL_MS = 250;

  function watch(figure) {
    const frame = figure.querySelector("iframe");
    const status = figure.querySelector(".rerun-loading");
    const text = figure.querySelector(".rerun-loading-text");
    const recording = new URL(figure.dataset.recording, location.href);
    if (!frame || !status || !text) return;
    let timer = null;

    function arrived(win, test) {
      return win.performance.getEntriesByType("resource").some((e) => test(new URL(e.name)));
    }

    function poll() {
      let win = null;
      try { win = frame.contentWindow; } catch (_) { win = null; }
      if (!win || !win.performance) return;
      if (arrived(win, (u) => u.pathname === recording.pathname)) {
        status.hidden = true;
        clearInterval(timer);
        timer = null;
      } else if (arrived(win, (u) => u.pathname.endsWith("/re_viewer_bg.wasm"))) {
        text.textContent = "Building the session's 3D recording… (a large session takes several seconds)";
      }
    }

    function start() {
      if (!frame.getAttribute("src")) return;  // a lazy panel not opened yet
      status.hidden = false;
      if (timer === null) timer = setInterval(poll, POLL_MS);
      poll();
    }

    frame.addEventListener("load", start);
    start();
  }

  document.querySelectorAll("figure.rerun-viewer[data-recording]").forEach(watch);
})();
