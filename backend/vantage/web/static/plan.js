// The planner page: fetch a plan (cell file or session), draw the error map and the ΔY curve, fill the tables.
(function () {
  const el = document.getElementById("plan-config");
  const cfg = { apiUrl: el.dataset.apiUrl, sessionId: el.dataset.sessionId ? Number(el.dataset.sessionId) : null };
  const config = window.vantagePlotConfig;
  const layoutBase = { height: 480, margin: { t: 40, r: 70, b: 60, l: 70 }, legend: { orientation: "h", y: -0.2 } };
  const $ = (id) => document.getElementById(id);
  const fmt = (v, n = 3) => (v === null || v === undefined || Number.isNaN(v) ? "—" : Number(v).toFixed(n));
  const axis = (text, extra = {}) => ({ title: { text }, ...extra });
  // d (along the rail) in the page's unit (d_unit.js); positions and errors stay in mm.
  const D = window.vantageDUnit || { unit: "cm", per: 10, digits: 1 };
  const dOf = (mm) => mm / D.per;
  const dText = (mm) => dOf(mm).toFixed(D.digits);

  function showError(message) {
    const el = $("plan-error");
    el.textContent = message;
    el.hidden = !message;
    // An error replaces the result: a plan of the previous cell must not read as this cell's.
    if (message) $("plan-result").hidden = true;
  }

  function railChart(plan) {
    const c = plan.candidates.filter((x) => x.d_mm !== null).sort((a, b) => a.d_mm - b.d_mm);
    const ok = c.filter((x) => x.usable);
    const bad = c.filter((x) => !x.usable);
    const traces = [
      { x: ok.map((x) => dOf(x.d_mm)), y: ok.map((x) => x.predicted_overall_p90_mm), mode: "lines", line: { width: 0 },
        showlegend: false, hoverinfo: "skip" },
      { x: ok.map((x) => dOf(x.d_mm)), y: ok.map((x) => x.predicted_overall_p10_mm), mode: "lines", line: { width: 0 },
        fill: "tonexty", fillcolor: "rgba(31,111,235,0.15)", name: "10–90 % of one measurement" },
      { x: ok.map((x) => dOf(x.d_mm)), y: ok.map((x) => x.predicted_overall_mm), mode: "lines+markers",
        name: "predicted overall error (mm)", line: { color: "#1f6feb" } },
      { x: c.map((x) => dOf(x.d_mm)), y: c.map((x) => x.predicted_delta_y_mean_mm), mode: "lines", yaxis: "y2",
        name: "predicted ΔY, mean over stops (mm)", line: { color: "#e36209", dash: "dot" } },
    ];
    if (bad.length) {
      traces.push({ x: bad.map((x) => dOf(x.d_mm)), y: bad.map(() => 0), mode: "markers", name: "unusable (see table)",
        marker: { symbol: "x", color: "#c62828", size: 9 }, text: bad.map((x) => x.reasons.join("; ")),
        hovertemplate: `d = %{x:.${D.digits}f} ${D.unit}: %{text}<extra></extra>` });
    }
    if (plan.best && plan.best.d_mm !== null) {
      traces.push({ x: [dOf(plan.best.d_mm)], y: [plan.best.predicted_overall_mm], mode: "markers", name: "best candidate",
        marker: { symbol: "star", size: 16, color: "#2e7d32" } });
    }
    const own = plan.own_locations && plan.own_locations.rows.filter((r) => r.measured_overall_mm !== null);
    if (own && own.length) {
      // each location's own prediction at its measured pose with the 10–90 % band computed there: the band
      // the sentence under the table counts (the rail's band is at the candidates' poses, not these)
      const rated = own.filter((r) => r.predicted_overall_mm !== null);
      traces.push({ x: rated.map((r) => dOf(r.d_mm)), y: rated.map((r) => r.predicted_overall_mm), mode: "markers",
        name: "predicted at the location's pose, 10–90 % (mm)", marker: { symbol: "diamond-open", color: "#1f6feb", size: 9 },
        error_y: { type: "data", symmetric: false, color: "#1f6feb",
          array: rated.map((r) => r.predicted_overall_p90_mm - r.predicted_overall_mm),
          arrayminus: rated.map((r) => r.predicted_overall_mm - r.predicted_overall_p10_mm) } });
      traces.push({ x: own.map((r) => dOf(r.d_mm)), y: own.map((r) => r.measured_overall_mm), mode: "markers+text",
        text: own.map((r) => r.label), textposition: "top center", name: "measured overall error (mm)",
        marker: { color: "#6f42c1", size: 10 } });
    }
    const shapes = plan.delta_y_zero_d_mm === null ? [] : [{ type: "line", x0: dOf(plan.delta_y_zero_d_mm), x1: dOf(plan.delta_y_zero_d_mm),
      yref: "paper", y0: 0, y1: 1, line: { color: "#e36209", dash: "dash" } }];
    Plotly.newPlot($("plan-map"), traces, { ...layoutBase, title: { text: "Predicted detection error along the rail" },
      xaxis: axis(`d along the rail (${D.unit})`), yaxis: axis("overall detection error (mm)", { rangemode: "tozero" }),
      yaxis2: axis("ΔY, mean over stops (mm)", { overlaying: "y", side: "right", zeroline: true }), shapes }, config);
  }

  function gridChart(plan) {
    // Heat maps over the two axes that vary, in the slice of the third that holds the best candidate:
    // the predicted overall error (blank where unusable) and the predicted ΔY.
    const pos = plan.candidates.map((x) => x.position_mm);
    const names = ["x", "y", "z"];
    const values = [0, 1, 2].map((i) => [...new Set(pos.map((p) => p[i]))].sort((a, b) => a - b));
    let varying = [0, 1, 2].filter((i) => values[i].length > 1);
    if (varying.length < 2) varying = [0, 1, 2].filter((i) => !varying.includes(i)).slice(0, 2 - varying.length).concat(varying).sort();
    const fixed = [0, 1, 2].find((i) => !varying.slice(0, 2).includes(i));
    const [a, b] = varying.slice(0, 2);
    const ref = plan.best ? plan.best.position_mm : pos[0];
    const slice = plan.candidates.filter((x) => x.position_mm[fixed] === ref[fixed]);
    const at = (va, vb) => slice.find((x) => x.position_mm[a] === va && x.position_mm[b] === vb);
    const grid = (f) => values[b].map((vb) => values[a].map((va) => { const c = at(va, vb); return c ? f(c) : null; }));
    const best = plan.best ? [{ x: [plan.best.position_mm[a]], y: [plan.best.position_mm[b]], mode: "markers",
      name: "best candidate", marker: { symbol: "star", size: 16, color: "#ffffff", line: { color: "#000", width: 1 } } }] : [];
    const axes = { xaxis: axis(`${names[a]} of the optical centre (mm)`), yaxis: axis(`${names[b]} of the optical centre (mm)`) };
    const where = `${names[fixed]} = ${ref[fixed]} mm`;
    Plotly.newPlot($("plan-map"), [{ type: "heatmap", x: values[a], y: values[b], colorscale: "Viridis",
      z: grid((c) => (c.usable ? c.predicted_overall_mm : null)), text: grid((c) => (c.usable ? "" : c.reasons[0])),
      colorbar: { title: { text: "overall error (mm)" } },
      hovertemplate: `${names[a]} %{x} mm, ${names[b]} %{y} mm: %{z:.3f} mm %{text}<extra></extra>` }, ...best],
    { ...layoutBase, title: { text: `Predicted detection error (blank: unusable) at ${where}` }, ...axes }, config);
    $("plan-dy").hidden = false;
    Plotly.newPlot($("plan-dy"), [{ type: "heatmap", x: values[a], y: values[b], colorscale: "RdBu", zmid: 0,
      z: grid((c) => c.predicted_delta_y_mean_mm), colorbar: { title: { text: "ΔY, mean over stops (mm)" } },
      hovertemplate: `${names[a]} %{x} mm, ${names[b]} %{y} mm: ΔY %{z:.2f} mm<extra></extra>` }, ...best],
    { ...layoutBase, title: { text: `Predicted ΔY at ${where}` }, ...axes }, config);
  }

  function fillTables(plan) {
    const body = $("plan-candidates").querySelector("tbody");
    body.innerHTML = "";
    for (const c of plan.candidates) {
      const tr = document.createElement("tr");
      if (plan.best && c.position_mm.join() === plan.best.position_mm.join()) tr.className = "best";
      const cells = [c.position_mm.map((v) => v.toFixed(0)).join(", "), c.d_mm === null ? "—" : dText(c.d_mm),
        c.usable ? "yes" : "no", c.visible_stops, fmt(c.predicted_delta_y_mean_mm, 2), fmt(c.predicted_ex_mm), fmt(c.predicted_ey_mm),
        fmt(c.predicted_ez_mm), fmt(c.predicted_overall_mm),
        c.usable ? `${fmt(c.predicted_overall_p10_mm)}–${fmt(c.predicted_overall_p90_mm)}` : "—", c.reasons.join("; ")];
      for (const v of cells) { const td = document.createElement("td"); td.textContent = v; tr.appendChild(td); }
      body.appendChild(tr);
    }
    $("plan-assumptions").textContent = JSON.stringify(plan.assumptions, null, 2);
    const own = plan.own_locations;
    if (!own) return;
    $("plan-own").hidden = false;
    $("plan-own-rho").textContent = own.spearman === null
      ? `Rank correlation needs 3 or more locations with a measured error (${own.n} here).`
      : `Spearman rank correlation of predicted vs measured overall error over the session's ${own.n} locations: ρ = ${own.spearman.toFixed(2)}. ${own.note}.`;
    const ob = $("plan-own-table").querySelector("tbody");
    ob.innerHTML = "";
    for (const r of own.rows) {
      const tr = document.createElement("tr");
      for (const v of [r.label, dText(r.d_mm), fmt(r.predicted_overall_mm), `${fmt(r.predicted_overall_p10_mm)}–${fmt(r.predicted_overall_p90_mm)}`,
        fmt(r.measured_overall_mm), fmt(r.predicted_delta_y_mean_mm, 2), fmt(r.measured_delta_y_mean_mm, 2)]) {
        const td = document.createElement("td"); td.textContent = v; tr.appendChild(td);
      }
      ob.appendChild(tr);
    }
  }

  function show(plan) {
    showError("");
    $("plan-result").hidden = false;
    $("plan-best").textContent = plan.best ? `Best candidate: ${plan.best.d_mm !== null ? `d = ${dText(plan.best.d_mm)} ${D.unit}, ` : ""}`
      + `optical centre at (${plan.best.position_mm.map((v) => v.toFixed(0)).join(", ")}) mm — ${plan.best.reason}.` : "No usable candidate.";
    const a = plan.assumptions || {};
    $("plan-mode").textContent = a.intrinsics_note
      ? `The prediction assumes the intrinsics ${a.intrinsics_note}${a.intrinsics_source ? ` — ${a.intrinsics_source}` : ""}`
        + `${a.target ? `, and the session's target: ${a.target}` : ""}.` : "";
    $("plan-comparison").textContent = plan.comparison || "";
    $("plan-message").textContent = plan.message || "";
    $("plan-dy").hidden = true;
    if (plan.candidates.some((c) => c.d_mm !== null)) railChart(plan); else gridChart(plan);
    fillTables(plan);
    document.body.dataset.planReady = "1";
  }

  async function request(url, options) {
    const r = await fetch(url, { credentials: "same-origin", ...options });
    const body = await r.json().catch(() => ({}));
    if (!r.ok) {
      const detail = Array.isArray(body.detail) ? body.detail.map((d) => d.msg).join("; ") : body.detail;
      throw new Error(detail || `HTTP ${r.status}`);
    }
    return body;
  }

  function submit(ev) {
    if (ev) ev.preventDefault();
    let cell;
    try { cell = JSON.parse($("cell-json").value); } catch (e) { showError(`The cell file is not JSON: ${e.message}`); return; }
    const seed = encodeURIComponent($("cell-seed").value || "4");
    request(`${cfg.apiUrl}?seed=${seed}`, { method: "POST", body: JSON.stringify(cell),
      headers: { "Content-Type": "application/json", "X-Requested-With": "vantage" } })
      .then(show).catch((e) => { showError(e.message); document.body.dataset.planReady = "error"; });
  }

  if (cfg.sessionId !== null) {
    request(cfg.apiUrl).then(show).catch((e) => { showError(e.message); document.body.dataset.planReady = "error"; });
  } else {
    $("plan-form").addEventListener("submit", submit);
    $("cell-file").addEventListener("change", async (ev) => {
      const f = ev.target.files[0];
      if (f) { $("cell-json").value = await f.text(); submit(); }
    });
  }
})();
