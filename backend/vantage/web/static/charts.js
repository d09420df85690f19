// One chart configuration for every page (loaded after plotly.js, before the page's scripts): no cloud or share
// buttons (Vantage runs offline), a trimmed modebar kept out of the Tab order (the tables beside the charts
// carry the same numbers for keyboard and screen-reader users), and the static-image export kept; and
// window.vantageLazy, which draws a chart only when it scrolls into view.
(function () {
  window.vantagePlotConfig = {
    displaylogo: false, responsive: true, showSendToCloud: false, showEditInChartStudio: false, showLink: false,
    displayModeBar: "hover",
    modeBarButtonsToRemove: ["select2d", "lasso2d", "zoomIn2d", "zoomOut2d", "autoScale2d", "toggleSpikelines",
      "hoverClosestCartesian", "hoverCompareCartesian", "sendDataToCloud", "editInChartStudio"],
    toImageButtonOptions: { format: "svg", scale: 1 },
  };

  /** Every modebar button under `root` out of the Tab order (plotly draws them as <button>s). */
  function untab(root) {
    root.querySelectorAll(".modebar-btn").forEach((b) => { b.tabIndex = -1; });
  }

  // Charts drawn as they come into view: a page of 19 charts draws the one or two on screen, the rest as the
  // reader scrolls to them or opens their <details>. drawAll() draws every one still waiting (printing).
  const pending = new Map();
  const observer = "IntersectionObserver" in window ? new IntersectionObserver((entries) => {
    entries.forEach((e) => { if (e.isIntersecting) draw(e.target); });
  }, { rootMargin: "300px 0px" }) : null;

  function draw(el) {
    const fn = pending.get(el);
    if (!fn) return;
    pending.delete(el);
    if (observer) observer.unobserve(el);
    fn();
    el.dataset.drawn = "1";
  }

  // A section opened: its charts are drawn at once (the reader opened it to see them), at the width it has now.
  document.addEventListener("toggle", (ev) => {
    const section = ev.target;
    if (section.open) [...pending.keys()].filter((el) => section.contains(el)).forEach(draw);
  }, true);  // toggle does not bubble: listen in the capture phase

  window.vantageLazy = {
    /** Call `fn` (which draws into `el`) once, when `el` comes within 300 px of the viewport. */
    chart(el, fn) {
      pending.set(el, fn);
      if (observer) observer.observe(el); else draw(el);
    },
    /** Draw every chart still waiting, now (before printing: a printed page gets every chart). */
    drawAll() { [...pending.keys()].forEach(draw); },
    /** How many charts are still waiting to be drawn. */
    waiting() { return pending.size; },
  };

  // plotly rebuilds a modebar on every relayout: keep each new button out of the Tab order as it appears
  new MutationObserver((records) => {
    for (const r of records) {
      r.addedNodes.forEach((n) => { if (n.nodeType === 1) untab(n.classList.contains("modebar-btn") ? n.parentNode : n); });
    }
  }).observe(document.documentElement, { childList: true, subtree: true });
})();
