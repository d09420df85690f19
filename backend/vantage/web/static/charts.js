// One chart configuration for every page (loaded after plotly.js, before the page's scripts): no cloud or share
// buttons (Vantage runs offline), a trimmed modebar kept out of the Tab order (the tables beside the charts
// carry the same numbers for keyboard and screen-reader users), and the static-image export kept.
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

  // plotly rebuilds a modebar on every relayout: keep each new button out of the Tab order as it appears
  new MutationObserver((records) => {
    for (const r of records) {
      r.addedNodes.forEach((n) => { if (n.nodeType === 1) untab(n.classList.contains("modebar-btn") ? n.parentNode : n); });
    }
  }).observe(document.documentElement, { childList: true, subtree: true });
})();
