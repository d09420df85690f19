// Session page: the image-filter study chart (criterion ± σ per candidate filter and location).
(function () {
  const el = document.getElementById("filter-chart");
  if (!el || typeof Plotly === "undefined") return;
  const report = JSON.parse(document.getElementById("report-data").textContent);
  const locs = report.locations.filter((l) => l.filters && l.filters.rows.length);
  if (!locs.length) return;
  const withRef = locs.some((l) => l.filters.reference);
  const traces = locs.map((loc) => {
    const rows = loc.filters.rows.filter((r) => r.criterion_value !== null);
    return {
      type: "scatter", mode: "markers", name: `${loc.label} (★ = recommended)`,
      x: rows.map((r) => r.filter), y: rows.map((r) => r.criterion_value),
      error_y: { type: "data", array: rows.map((r) => r.criterion_sigma || 0), visible: true },
      marker: { size: rows.map((r) => (r.is_best ? 16 : 9)), symbol: rows.map((r) => (r.is_best ? "star" : "circle")) },
      customdata: rows.map((r) => [r.criterion_sigma || 0, r.cost_ms, r.cost_ratio]),
      hovertemplate: `${loc.label} %{x}<br>${withRef ? "overall error" : "pose scatter"} %{y:.4f} ± %{customdata[0]:.4f} mm` +
        "<br>cost %{customdata[1]:.1f} ms per 1280×960 frame (%{customdata[2]:.2f} × decode)<extra></extra>",
    };
  });
  const draw = () => Plotly.newPlot(el, traces, {
    margin: { l: 70, r: 20, t: 30, b: 110 }, font: { size: 12 }, legend: { orientation: "h" },
    xaxis: { title: { text: "candidate filter" }, type: "category" },
    yaxis: { title: { text: withRef ? "overall detection error (mm), ± 1 σ bootstrap" : "pose scatter (mm), ± 1 σ bootstrap" } },
  }, window.vantagePlotConfig);
  if (window.vantageLazy) window.vantageLazy.chart(el, draw); else draw();  // drawn when scrolled to
})();
