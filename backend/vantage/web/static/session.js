// Session dashboard charts (plotly.js served by Vantage itself) and view exclusion.
(function () {
  const report = JSON.parse(document.getElementById("report-data").textContent);
  const sessionId = report.session.id;
  const layoutBase = { margin: { l: 60, r: 20, t: 30, b: 50 }, font: { size: 12 }, legend: { orientation: "h" } };
  const config = { displaylogo: false, responsive: true };

  function dyChart() {
    const el = document.getElementById("dy-chart");
    if (!el) return;
    const locs = report.locations.filter((l) => l.dY_mean_mm !== null);
    if (!locs.length) { el.textContent = "No location analysed yet."; return; }
    const traces = [{
      x: locs.map((l) => l.d_cm), y: locs.map((l) => l.dY_mean_mm), text: locs.map((l) => l.label),
      mode: "markers+text", textposition: "top center", type: "scatter", name: "measured ΔY (mean)",
      marker: { size: 10, color: "#1f6feb" },
    }];
    const p = report.prediction;
    const ref = report.locations.find((l) => l.is_reference) || locs[0];
    const ds = locs.map((l) => l.d_cm - ref.d_cm);
    let lo = Math.min(0, ...ds), hi = Math.max(...ds);
    if (p.d0_mm !== undefined && p.d0_mm !== null) { lo = Math.min(lo, p.d0_mm / 10); hi = Math.max(hi, p.d0_mm / 10); }
    const pad = 0.08 * (hi - lo || 1); lo -= pad; hi += pad;
    const xs = [...Array(41).keys()].map((i) => lo + (hi - lo) * i / 40);
    if (p.two_point) {
      const f = p.two_point.f_mm_per_cm, a = p.two_point.dY_ref_mm;
      traces.push({ x: xs.map((x) => x + ref.d_cm), y: xs.map((x) => a + f * x), mode: "lines", name: `two-point (${p.two_point.reference}, ${p.two_point.with})`, line: { dash: "dash", color: "#888" } });
    }
    if (p.lstsq) {
      const f = p.lstsq.f_mm_per_cm, a = p.lstsq.intercept_mm;
      traces.push({ x: xs.map((x) => x + ref.d_cm), y: xs.map((x) => a + f * x), mode: "lines", name: "least squares", line: { color: "#d9480f" } });
      const band = p.lstsq.rows;
      if (band.length && band[0].pi_low_mm !== null) {
        const sorted = [...band].sort((u, v) => u.d_cm - v.d_cm);
        traces.push({ x: sorted.map((r) => r.d_cm + ref.d_cm).concat([...sorted].reverse().map((r) => r.d_cm + ref.d_cm)),
          y: sorted.map((r) => r.pi_high_mm).concat([...sorted].reverse().map((r) => r.pi_low_mm)),
          fill: "toself", fillcolor: "rgba(217,72,15,0.12)", line: { width: 0 }, name: "95 % prediction interval", hoverinfo: "skip" });
      }
    }
    const geo = report.prediction_geometric;
    if (geo && geo.fit) {  // the geometric ΔY model beside the line (services/geometric.py)
      traces.push({ x: geo.fit.curve.map((c) => c.d_mm / 10), y: geo.fit.curve.map((c) => c.dY_mm), mode: "lines",
        name: `geometric model${geo.chosen === "geometric" ? " (chosen by residuals)" : ""}`,
        line: { color: "#2e7d32", dash: "dot" } });
    }
    if (p.d0_mm !== undefined && p.d0_mm !== null) {
      const d0 = p.d0_mm / 10 + ref.d_cm;
      const t = { x: [d0], y: [0], mode: "markers", name: "predicted optimum d0", marker: { symbol: "star", size: 16, color: "#2e7d32" } };
      if (p.lstsq && p.lstsq.d0_interval_mm) {
        const [a, b] = p.lstsq.d0_interval_mm.map((v) => v / 10 + ref.d_cm);
        t.error_x = { type: "data", symmetric: false, array: [b - d0], arrayminus: [d0 - a], color: "#2e7d32" };
      }
      traces.push(t);
    }
    Plotly.newPlot(el, traces, { ...layoutBase, xaxis: { title: "d along the rail (cm)", zeroline: false },
      yaxis: { title: "ΔY, mean over views (mm)" }, shapes: [{ type: "line", xref: "paper", x0: 0, x1: 1, y0: 0, y1: 0, line: { color: "#aaa", width: 1 } }] }, config);
  }

  function averagingChart() {
    const el = document.getElementById("averaging-chart");
    if (!el) return;
    const traces = [];
    for (const loc of report.locations.filter((l) => l.averaging.length)) {
      const withTracker = loc.averaging.some((t) => t.overall_mm !== null);
      traces.push({ x: loc.averaging.map((t) => t.n_frames),
        y: loc.averaging.map((t) => (withTracker ? t.overall_mm : t.pose_scatter_mm)),
        mode: "lines+markers", name: `${loc.label}: ${withTracker ? "overall error (mm)" : "pose scatter (mm)"}` });
    }
    Plotly.newPlot(el, traces, { ...layoutBase, xaxis: { title: "frames averaged N", type: "log", tickvals: [1, 2, 4, 8, 16, 32] },
      yaxis: { title: "mm" } }, config);
  }

  function setExcluded(label, stops) {
    return fetch(`/api/v1/sessions/${sessionId}/locations/${encodeURIComponent(label)}/excluded`, {
      method: "PUT", headers: { "Content-Type": "application/json", "X-Requested-With": "vantage" },
      body: JSON.stringify({ stops }), credentials: "same-origin",
    }).then(async (r) => {
      if (!r.ok) { const b = await r.json().catch(() => ({})); throw new Error(b.detail || `HTTP ${r.status}`); }
      // Come back to this location's panel, open, after the reload (only the first one starts open).
      history.replaceState(null, "", `#location-${encodeURIComponent(label)}`);
      window.location.reload();
    }).catch((e) => alert(`Could not re-solve ${label}: ${e.message}`));
  }

  function viewCharts() {
    for (const loc of report.locations) {
      const el = document.getElementById(`views-${loc.label}`);
      if (!el) continue;
      const views = loc.views.filter((v) => v.detected && v.rms_px !== null || v.excluded);
      views.sort((a, b) => (b.rms_px || 0) - (a.rms_px || 0));
      // An excluded view has no error in the solve without it: draw it as a full-height grey bar (a zero-height
      // bar could not be clicked to include the view again) and say so on hover.
      const ghost = Math.max(0.5, ...views.map((v) => v.rms_px || 0));
      Plotly.newPlot(el, [{ type: "bar", x: views.map((v) => v.stop),
        y: views.map((v) => (v.excluded ? ghost : v.rms_px)),
        customdata: views.map((v) => (v.excluded ? "excluded, not in the solve; click to include it" : `${v.rms_px.toFixed(3)} px`)),
        marker: { color: views.map((v) => (v.excluded ? "#bbb" : "#1f6feb")) },
        hovertemplate: "stop %{x}: %{customdata}<extra></extra>" }],
      { ...layoutBase, xaxis: { title: "stop (view)", type: "category" }, yaxis: { title: "RMS reprojection error (px)" },
        shapes: [{ type: "line", xref: "paper", x0: 0, x1: 1, y0: 0.5, y1: 0.5, line: { color: "#c62828", dash: "dot" } }] }, config);
      el.on("plotly_click", (ev) => {
        const stop = ev.points[0].x;
        const excluded = new Set(loc.views.filter((v) => v.excluded).map((v) => v.stop));
        if (excluded.has(stop)) excluded.delete(stop); else excluded.add(stop);
        setExcluded(loc.label, [...excluded]);
      });
    }
  }

  function coverageCharts() {
    for (const loc of report.locations) {
      const el = document.getElementById(`coverage-${loc.label}`);
      const counts = loc.calibration && loc.calibration.verdict && loc.calibration.verdict.coverage_counts;
      if (!el || !counts) continue;
      Plotly.newPlot(el, [{ type: "heatmap", z: counts, colorscale: "Blues", hovertemplate: "row %{y}, col %{x}: %{z} corners<extra></extra>" }],
        { ...layoutBase, yaxis: { autorange: "reversed", title: "image rows (top = 0)" }, xaxis: { title: "image columns" } }, config);
    }
  }

  function openFromHash() {
    const m = /^#location-(.+)$/.exec(window.location.hash);
    const el = m && document.getElementById(`location-${decodeURIComponent(m[1])}`);
    if (!el) return;
    el.open = true;
    el.scrollIntoView();
  }

  window.vantageCharts = { dyChart, averagingChart, viewCharts, coverageCharts, setExcluded };
  openFromHash();
  dyChart(); averagingChart(); viewCharts(); coverageCharts();
  document.body.dataset.chartsReady = "1";
})();
