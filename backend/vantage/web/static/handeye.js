// Hand-eye section of the session page: per-stop robot-based error bars (fit and left out), per location.
(function () {
  const data = document.getElementById("report-data");
  if (!data || typeof Plotly === "undefined") return;
  const report = JSON.parse(data.textContent);
  for (const loc of report.locations) {
    const h = loc.handeye;
    const el = document.getElementById(`handeye-chart-${loc.label}`);
    if (!h || h.message || !el) continue;
    const stops = h.per_stop.map((s) => s.stop);
    const traces = [
      { x: stops, y: h.per_stop.map((s) => s.norm_mm), type: "bar", name: "‖e‖ (fit)", marker: { color: "#1f6feb" } },
      { x: stops, y: h.per_stop.map((s) => s.loo_mm), type: "bar", name: "‖e‖ left out", marker: { color: "#d9480f" } },
    ];
    const draw = () => Plotly.newPlot(el, traces, {
      margin: { l: 60, r: 20, t: 30, b: 50 }, font: { size: 12 }, legend: { orientation: "h" }, barmode: "group",
      xaxis: { title: { text: "stop" }, type: "category" },
      yaxis: { title: { text: "board-centre error, base frame (mm)" } },
    }, window.vantagePlotConfig);
    if (window.vantageLazy) window.vantageLazy.chart(el, draw); else draw();  // drawn when scrolled to
  }
})();
