// Session dashboard: charts (plotly.js served by Vantage itself), view exclusion, renaming and deleting.
// Sections: shared helpers · ΔY vs d · averaging · reprojection error per view (+ exclusion) · coverage ·
// registration · session editing. Axis titles use plotly's object form ({title: {text}}): plotly.js 4 ignores
// a bare string.
(function () {
  const report = JSON.parse(document.getElementById("report-data").textContent);
  const sessionId = report.session.id;
  const layoutBase = {
    margin: { l: 70, r: 20, t: 40, b: 60 }, font: { size: 12 },
    legend: { orientation: "h", x: 0, y: 1.02, yanchor: "bottom" }, showlegend: true,
  };
  const config = window.vantagePlotConfig;
  const HEADERS = { "Content-Type": "application/json", "X-Requested-With": "vantage" };
  const RMS_LIMIT_PX = 0.5;
  // d (along the rail) in the unit the page was rendered in (d_unit.js): mm per unit and decimals shown.
  const D = window.vantageDUnit || { unit: "cm", per: 10, digits: 1 };

  // --- shared helpers -------------------------------------------------------------------------------------

  /** An axis with a rendered title (and any other axis settings). */
  function axis(text, extra) { return { title: { text }, ...(extra || {}) }; }

  /** Plotly.newPlot(el, …) once `el` scrolls into view (charts.js: vantageLazy), then `then()` (its handlers). */
  function plot(el, traces, layout, cfg, then) {
    const draw = () => { Plotly.newPlot(el, traces, layout, cfg); if (then) then(); };
    if (window.vantageLazy) window.vantageLazy.chart(el, draw); else draw();
  }

  function fmt(v, digits) { return v === null || v === undefined ? "—" : Number(v).toFixed(digits); }

  async function send(method, url, body) {
    const r = await fetch(url, { method, headers: HEADERS, credentials: "same-origin",
      body: body === undefined ? undefined : JSON.stringify(body) });
    if (!r.ok) {
      const b = await r.json().catch(() => ({}));
      const detail = Array.isArray(b.detail) ? b.detail.map((d) => d.msg).join("; ") : b.detail;
      throw new Error(detail || `HTTP ${r.status}`);
    }
    return r.status === 204 ? null : r.json();
  }

  function button(text, onClick, cls) {
    const b = document.createElement("button");
    b.type = "button"; b.textContent = text; if (cls) b.className = cls;
    b.addEventListener("click", onClick);
    return b;
  }

  // --- ΔY vs d --------------------------------------------------------------------------------------------

  /** d0 estimates as chart markers: the headline one (report.prediction.basis) a filled star, the others open;
   * the least-squares one carries its Fieller interval, and each legend entry says which interval it has. */
  function d0Traces(p, ref) {
    const out = [];
    const add = (basis, d0Mm, name, interval) => {
      if (d0Mm === undefined || d0Mm === null) return;
      const x = d0Mm / D.per + ref.d, headline = p.basis === basis;
      const t = { x: [x], y: [0], mode: "markers", type: "scatter",
        name: `${name}${headline ? " — the headline answer" : ""}`,
        marker: { symbol: headline ? "star" : "star-open", size: headline ? 16 : 12,
          color: { bracket: "#2e7d32", lstsq: "#d9480f", two_point: "#555" }[basis] },
        hovertemplate: `${name}<br>d0 = %{x:.${D.digits}f} ${D.unit} along the rail<extra></extra>` };
      if (interval) {
        const [a, b] = interval.map((v) => v / D.per + ref.d);
        t.error_x = { type: "data", symmetric: false, array: [b - x], arrayminus: [x - a], color: t.marker.color };
        t.hovertemplate = `${name}<br>d0 = %{x:.${D.digits}f} ${D.unit}, interval ${a.toFixed(D.digits)} … ${b.toFixed(D.digits)} ${D.unit}<extra></extra>`;
      }
      out.push(t);
    };
    if (p.bracket) {
      add("bracket", p.bracket.d0_mm, `d0 interpolated between ${p.bracket.between.join(" and ")} (no interval)`);
    }
    if (p.lstsq) {
      const iv = p.lstsq.d0_interval_mm;
      const pct = Math.round(100 * p.lstsq.confidence);
      add("lstsq", p.lstsq.d0_mm, iv ? `d0 of the least-squares line, bar = ${pct} % Fieller interval`
        : `d0 of the least-squares line (not bounded at ${pct} %)`, iv);
    }
    if (p.two_point) add("two_point", p.two_point.d0_mm, `d0 of the two-point line (no interval)`);
    return out;
  }

  function dyChart() {
    const el = document.getElementById("dy-chart");
    if (!el) return;
    const locs = report.locations.filter((l) => l.delta_y_mean_mm !== null);
    if (!locs.length) { el.textContent = "No location analysed yet."; return; }
    const traces = [{
      x: locs.map((l) => l.d_mm / D.per), y: locs.map((l) => l.delta_y_mean_mm), text: locs.map((l) => l.label),
      customdata: locs.map((l) => [l.n_views, l.delta_y_sum_mm]),
      mode: "markers+text", textposition: "top center", type: "scatter", name: "measured ΔY (mean over views)",
      marker: { size: 10, color: "#1f6feb" },
      hovertemplate: `%{text}: d = %{x:.${D.digits}f} ${D.unit}<br>ΔY = %{y:.3f} mm (mean over %{customdata[0]} views; `
        + "Σ %{customdata[1]:.2f} mm)<extra></extra>",
    }];
    const p = report.prediction;
    const refLoc = report.locations.find((l) => l.is_reference) || locs[0];
    const ref = { label: refLoc.label, d: refLoc.d_mm / D.per };
    const ds = locs.map((l) => l.d_mm / D.per - ref.d);
    let lo = Math.min(0, ...ds), hi = Math.max(...ds);
    if (p.d0_mm !== undefined && p.d0_mm !== null) { lo = Math.min(lo, p.d0_mm / D.per); hi = Math.max(hi, p.d0_mm / D.per); }
    const pad = 0.08 * (hi - lo || 1); lo -= pad; hi += pad;
    const xs = [...Array(41).keys()].map((i) => lo + (hi - lo) * i / 40);
    if (p.two_point) {
      const f = p.two_point.f_mm_per_cm, a = p.two_point.delta_y_ref_mm, fx = f * D.per / 10;
      traces.push({ x: xs.map((x) => x + ref.d), y: xs.map((x) => a + fx * x), mode: "lines", type: "scatter",
        name: `two-point line ${p.two_point.reference}–${p.two_point.with} (eq. 4), f = ${f.toFixed(3)} mm/cm`,
        line: { dash: "dash", color: "#888" },
        hovertemplate: `two-point line: d = %{x:.${D.digits}f} ${D.unit}, ΔY = %{y:.3f} mm<extra></extra>` });
    }
    if (p.lstsq) {
      const f = p.lstsq.f_mm_per_cm, a = p.lstsq.intercept_mm, fx = f * D.per / 10;
      traces.push({ x: xs.map((x) => x + ref.d), y: xs.map((x) => a + fx * x), mode: "lines", type: "scatter",
        name: `least squares over ${p.lstsq.n} locations, f = ${f.toFixed(3)} ± ${p.lstsq.f_se_mm_per_cm.toFixed(3)} mm/cm (1σ)`,
        line: { color: "#d9480f" }, hovertemplate: `least squares: d = %{x:.${D.digits}f} ${D.unit}, ΔY = %{y:.3f} mm<extra></extra>` });
      const band = p.lstsq.rows;
      if (band.length && band[0].pi_low_mm !== null) {
        const sorted = [...band].sort((u, v) => u.d_cm - v.d_cm);
        traces.push({ x: sorted.map((r) => r.d_mm / D.per + ref.d).concat([...sorted].reverse().map((r) => r.d_mm / D.per + ref.d)),
          y: sorted.map((r) => r.pi_high_mm).concat([...sorted].reverse().map((r) => r.pi_low_mm)), type: "scatter", mode: "lines",
          fill: "toself", fillcolor: "rgba(217,72,15,0.12)", line: { width: 0 },
          name: `${Math.round(100 * p.lstsq.confidence)} % prediction interval of a new location's ΔY`, hoverinfo: "skip" });
      }
    }
    const geo = report.prediction_geometric;
    if (geo && geo.fit) {  // the geometric ΔY model beside the line (services/geometric.py)
      traces.push({ x: geo.fit.curve.map((c) => c.d_mm / D.per), y: geo.fit.curve.map((c) => c.delta_y_mm), mode: "lines",
        name: `geometric model${geo.chosen === "geometric" ? " (chosen by residuals)" : ""}`,
        line: { color: "#2e7d32", dash: "dot" } });
    }
    traces.push(...d0Traces(p, ref));
    plot(el, traces, { ...layoutBase, margin: { ...layoutBase.margin, t: 110 },
      xaxis: axis(`d along the rail from ${ref.label} at ${ref.d.toFixed(D.digits)} ${D.unit} (${D.unit})`, { zeroline: false }),
      yaxis: axis("ΔY, mean over views (mm)"),
      shapes: [{ type: "line", xref: "paper", x0: 0, x1: 1, y0: 0, y1: 0, line: { color: "#aaa", width: 1 } }],
      annotations: [{ xref: "paper", x: 1, y: 0, text: "ΔY = 0", showarrow: false, xanchor: "right", yanchor: "bottom",
        font: { color: "#888" } }] }, config);
  }

  // --- averaging ------------------------------------------------------------------------------------------

  function averagingChart() {
    const el = document.getElementById("averaging-chart");
    if (!el) return;
    const traces = [], best = { x: [], y: [], text: [] };
    const criteria = new Set();
    for (const loc of report.locations.filter((l) => l.averaging.length)) {
      const withTracker = loc.averaging.some((t) => t.overall_mm !== null);
      const what = withTracker ? "overall detection error" : "pose scatter";
      criteria.add(what);
      // the mean×N family of the filter study: its criterion ± σ (older studies: the stored figure, no σ)
      const family = loc.averaging.some((t) => t.criterion_value !== null && t.criterion_value !== undefined);
      const ys = loc.averaging.map((t) => (family ? t.criterion_value : (withTracker ? t.overall_mm : t.pose_scatter_mm)));
      const sd = loc.averaging.map((t) => t.criterion_sigma || 0);
      traces.push({ x: loc.averaging.map((t) => t.n_frames), y: ys, mode: "lines+markers", type: "scatter",
        name: `${loc.label}: ${what} (mm)`, error_y: family ? { type: "data", array: sd, visible: true } : undefined,
        hovertemplate: `${loc.label}: N = %{x} frames, ${what} %{y:.4f} mm<extra></extra>` });
      loc.averaging.forEach((t, i) => { if (t.is_best) { best.x.push(t.n_frames); best.y.push(ys[i]); best.text.push(loc.label); } });
    }
    if (best.x.length) {
      traces.push({ ...best, mode: "markers", type: "scatter", name: "recommended (the cheapest within the noise)",
        marker: { symbol: "star", size: 14, color: "#2e7d32" },
        hovertemplate: "%{text}: recommended N = %{x} frames (%{y:.4f} mm)<extra></extra>" });
    }
    const ytitle = criteria.size === 1 ? `${[...criteria][0]} (mm)` : "overall detection error, or pose scatter without a tracker (mm)";
    plot(el, traces, { ...layoutBase, xaxis: axis("frames averaged per stop, N (log scale)",
      { type: "log", tickvals: [1, 2, 4, 8, 16, 32] }), yaxis: axis(ytitle) }, config);
  }

  // --- reprojection error per view, and exclusion ----------------------------------------------------------

  function setExcluded(label, stops) {
    return send("PUT", `/api/v1/sessions/${sessionId}/locations/${encodeURIComponent(label)}/excluded`, { stops });
  }

  const UNDO_KEY = `vantage-exclusion-${sessionId}`;

  /** Poll the re-solve's job (as the upload page does), showing its step and progress in `status` and `bar`;
   * resolves when it is done, rejects with the job's error when it failed. */
  function followJob(jobUrl, status, bar) {
    return new Promise((resolve, reject) => {
      const poll = () => fetch(jobUrl, { credentials: "same-origin" }).then((r) => {
        if (r.status === 404) return reject(new Error("the job no longer exists (was the database reset?)"));
        return r.json().then((j) => {
          bar.value = j.progress;
          if (j.status === "done") return resolve(j);
          if (j.status === "failed") return reject(new Error(j.error || "the re-solve failed"));
          status.textContent = j.status === "queued" ? "Re-solving: waiting for a worker…"
            : `Re-solving: ${j.step} (${Math.round(j.progress * 100)} %)`;
          setTimeout(poll, 400);
        });
      }).catch(() => setTimeout(poll, 1000));  // the server away for a moment: ask again
      poll();
    });
  }

  /** Re-solve `label` with `stops` excluded (a job: PUT answers 202), follow it, remember how to undo it,
   * and reload on this location's panel; on failure the stored results are unchanged and the box says why. */
  function resolveAndReload(loc, stops, what) {
    const box = document.getElementById(`exclusion-${loc.label}`);
    const before = loc.views.filter((v) => v.excluded).map((v) => v.stop);
    const status = box.querySelector(".status");
    box.querySelectorAll("button").forEach((b) => { b.disabled = true; });
    box.querySelectorAll("progress").forEach((b) => b.remove());
    const bar = document.createElement("progress");
    bar.className = "resolve-progress"; bar.max = 1; bar.value = 0;
    status.before(bar, " ");
    status.textContent = "Re-solving…";
    return setExcluded(loc.label, stops).then((accepted) => followJob(accepted.job_url, status, bar)).then(() => {
      status.textContent = `Re-solved ${loc.label}; reloading…`;
      sessionStorage.setItem(UNDO_KEY, JSON.stringify({ label: loc.label, before, what,
        rms_px: loc.rms_px, delta_y_mean_mm: loc.delta_y_mean_mm }));
      // Come back to this location's panel, open, after the reload (only the first one starts open).
      history.replaceState(null, "", `#location-${encodeURIComponent(loc.label)}`);
      window.location.reload();
    }).catch((e) => {
      box.querySelectorAll("button").forEach((b) => { b.disabled = false; });
      bar.remove();
      status.textContent = `Could not re-solve ${loc.label} (nothing was changed): ${e.message}`;
    });
  }

  /** The views table's checkboxes: ticking one asks (as a click on its bar does); cancelling unticks it. */
  function viewTables() {
    document.querySelectorAll("input.exclude-view").forEach((box) => {
      box.addEventListener("change", () => {
        const loc = report.locations.find((l) => l.label === box.dataset.location);
        if (loc) askExclusion(loc, box.dataset.stop);
      });
    });
  }

  /** Every checkbox of `label`'s views table back to the stored exclusion (after a cancel). */
  function resetChecks(loc) {
    document.querySelectorAll(`input.exclude-view[data-location="${CSS.escape(loc.label)}"]`).forEach((box) => {
      const view = loc.views.find((v) => v.stop === box.dataset.stop);
      box.checked = Boolean(view && view.excluded);
    });
  }

  /** Ask before excluding (or including) a view: nothing changes until the user confirms. */
  function askExclusion(loc, stop) {
    const box = document.getElementById(`exclusion-${loc.label}`);
    const view = loc.views.find((v) => v.stop === stop);
    const excluded = new Set(loc.views.filter((v) => v.excluded).map((v) => v.stop));
    const including = excluded.has(stop);
    if (including) excluded.delete(stop); else excluded.add(stop);
    const what = including ? `included stop ${stop} again` : `excluded stop ${stop}`;
    box.replaceChildren();
    box.className = "confirm exclusion";
    const text = document.createElement("p");
    // What the re-solve recomputes (services.resolve.resolve_session): under shared intrinsics one camera model
    // is solved over every location's views, so every location's poses change; otherwise only this one. A
    // frame-processing study is redone only where the intrinsics it used moved by more than their σ.
    const study = `A frame-processing study, and the hand-eye of a location whose views did not change, is redone `
      + `only where the intrinsics it used moved by more than their σ (the progress names each kept one).`;
    const scope = report.intrinsics.mode === "shared"
      ? `The intrinsics are shared, so the camera model is solved again over every location's views: every `
        + `location's poses, ΔY, errors, registration and verdict are recomputed, not only ${loc.label}'s `
        + `(the other locations' own calibrations are unchanged and not redone). ${study}`
      : `Only ${loc.label} is recomputed (its ΔY, errors, registration, hand-eye and verdict); the other locations `
        + `keep their results, and only their consistency check against the joint model is refreshed. ${study}`;
    text.textContent = (including
      ? `Include stop ${stop} in ${loc.label}'s calibration again and re-solve? `
      : `Exclude stop ${stop} (RMS ${fmt(view && view.rms_px, 3)} px) from ${loc.label}'s calibration and re-solve? `)
      + `${scope} You can undo it.`;
    const status = document.createElement("span");
    status.className = "status";
    box.append(text, button(including ? "Include and re-solve" : "Exclude and re-solve",
      () => resolveAndReload(loc, [...excluded], what), "confirm-yes"),
    " ", button("Cancel", () => { box.hidden = true; box.replaceChildren(); resetChecks(loc);
      const origin = document.getElementById(`exclude-${loc.label}-${stop}`);
      if (origin) origin.focus(); }, "confirm-no"), " ", status);
    box.hidden = false;
    box.querySelector("button.confirm-yes").focus();  // keyboard users land on the question's answer
  }

  /** After a re-solve: what changed, and one click to undo it. */
  function offerUndo() {
    const saved = JSON.parse(sessionStorage.getItem(UNDO_KEY) || "null");
    sessionStorage.removeItem(UNDO_KEY);
    if (!saved) return;
    const loc = report.locations.find((l) => l.label === saved.label);
    const box = loc && document.getElementById(`exclusion-${loc.label}`);
    if (!box) return;
    box.replaceChildren();
    box.className = "confirm exclusion done";
    const text = document.createElement("p");
    text.textContent = `${loc.label}: ${saved.what} and re-solved. RMS ${fmt(saved.rms_px, 3)} → ${fmt(loc.rms_px, 3)} px, `
      + `ΔY mean ${fmt(saved.delta_y_mean_mm, 3)} → ${fmt(loc.delta_y_mean_mm, 3)} mm.`;
    const status = document.createElement("span");
    status.className = "status";
    box.append(text, button("Undo", () => resolveAndReload(loc, saved.before, `undid: ${saved.what}`), "undo"),
      " ", button("Dismiss", () => { box.hidden = true; }, "dismiss"), " ", status);
    box.hidden = false;
    box.querySelector("button.undo").focus();  // the next key press can undo what was just done
  }

  function viewCharts() {
    for (const loc of report.locations) {
      const el = document.getElementById(`views-${loc.label}`);
      if (!el) continue;
      const used = loc.views.filter((v) => v.detected && !v.excluded && v.rms_px !== null);
      used.sort((a, b) => b.rms_px - a.rms_px);
      const excluded = loc.views.filter((v) => v.excluded);
      // An excluded view has no error in the solve without it: a hatched grey bar over the whole height of the
      // plot (it must stay clickable to include the view again), never a bar that looks like a measurement.
      const top = 1.15 * Math.max(RMS_LIMIT_PX, ...used.map((v) => v.rms_px));
      const order = [...used.map((v) => v.stop), ...excluded.map((v) => v.stop)];
      const traces = [{ type: "bar", name: "RMS reprojection error of a view in the solve (px)",
        x: used.map((v) => v.stop), y: used.map((v) => v.rms_px), marker: { color: "#1f6feb" },
        hovertemplate: "stop %{x}: RMS %{y:.3f} px (click to exclude)<extra></extra>" }];
      if (excluded.length) {
        traces.push({ type: "bar", name: "excluded view, not in the solve (click to include)",
          x: excluded.map((v) => v.stop), y: excluded.map(() => top), text: excluded.map(() => "excluded"),
          textposition: "inside", insidetextanchor: "middle", textangle: -90,
          marker: { color: "rgba(150,150,150,0.35)", line: { color: "#777", width: 1 }, pattern: { shape: "/", fgcolor: "#777" } },
          hovertemplate: "stop %{x}: excluded, not in the solve (click to include it again)<extra></extra>" });
      }
      traces.push({ type: "scatter", mode: "lines", name: `limit ${RMS_LIMIT_PX} px (the RMS check)`,
        x: [order[0], order[order.length - 1]], y: [RMS_LIMIT_PX, RMS_LIMIT_PX], line: { color: "#c62828", dash: "dot" },
        hovertemplate: `limit ${RMS_LIMIT_PX} px<extra></extra>` });
      plot(el, traces, { ...layoutBase, barmode: "overlay", margin: { ...layoutBase.margin, t: 70 },
        xaxis: axis("stop (view), worst first", { type: "category", categoryorder: "array", categoryarray: order }),
        yaxis: axis("RMS reprojection error (px)", { range: [0, top] }) }, config, () => el.on("plotly_click", (ev) => {
        const point = ev.points.find((pt) => pt.data.type === "bar");
        if (point) askExclusion(loc, point.x);
      }));
    }
  }

  // --- coverage -------------------------------------------------------------------------------------------

  function coverageCharts() {
    for (const loc of report.locations) {
      const el = document.getElementById(`coverage-${loc.label}`);
      const cal = loc.calibration;
      const counts = cal && cal.verdict && cal.verdict.coverage_counts;
      if (!el || !counts) continue;
      const [w, h] = cal.image_size, rows = counts.length, cols = counts[0].length;
      const cw = w / cols, ch = h / rows;
      const xs = [...Array(cols).keys()].map((i) => (i + 0.5) * cw), ys = [...Array(rows).keys()].map((j) => (j + 0.5) * ch);
      const custom = counts.map((row, j) => row.map((_, i) => [i * cw, (i + 1) * cw, j * ch, (j + 1) * ch]));
      plot(el, [{ type: "heatmap", x: xs, y: ys, z: counts, customdata: custom, colorscale: [[0, "#ffffff"], [1, "#08306b"]], zmin: 0,
        name: "corners per cell", showscale: true, colorbar: { title: { text: "corners per cell" } },
        hovertemplate: "u %{customdata[0]:.0f}–%{customdata[1]:.0f} px, v %{customdata[2]:.0f}–%{customdata[3]:.0f} px: "
          + "%{z} corners<extra></extra>" }],
      { ...layoutBase, showlegend: false, margin: { ...layoutBase.margin, t: 20 },
        xaxis: axis(`image u (px), ${cols} cells of ${cw.toFixed(0)} px`, { range: [0, w], constrain: "domain" }),
        yaxis: axis(`image v (px, top = 0), ${rows} cells of ${ch.toFixed(0)} px`, { range: [h, 0] }) }, config);
    }
  }

  // --- registration ---------------------------------------------------------------------------------------

  function registrationCharts() {
    for (const loc of report.locations) {
      const el = document.getElementById(`registration-${loc.label}`);
      const reg = loc.registration;
      if (!el || !reg || !reg.per_stop.length) continue;
      const stops = [...reg.per_stop].sort((a, b) => b.norm_mm - a.norm_mm);
      const traces = [{ type: "bar", name: "‖e‖ of the fit over all stops (mm)", x: stops.map((s) => s.stop),
        y: stops.map((s) => s.norm_mm), customdata: stops.map((s) => [s.ex_mm, s.ey_mm, s.ez_mm]), marker: { color: "#1f6feb" },
        hovertemplate: "stop %{x}: ‖e‖ = %{y:.3f} mm (ex %{customdata[0]:.3f}, ey %{customdata[1]:.3f}, "
          + "ez %{customdata[2]:.3f} mm)<extra></extra>" }];
      if (stops.some((s) => s.loo_mm !== null)) {
        traces.push({ type: "scatter", mode: "markers", name: "leave-one-out ‖e‖: fitted without that stop (mm)",
          x: stops.map((s) => s.stop), y: stops.map((s) => s.loo_mm), marker: { symbol: "diamond", size: 9, color: "#d9480f" },
          hovertemplate: "stop %{x}: leave-one-out ‖e‖ = %{y:.3f} mm<extra></extra>" });
      }
      plot(el, traces, { ...layoutBase, margin: { ...layoutBase.margin, t: 70 },
        xaxis: axis("stop, worst first", { type: "category", categoryorder: "array", categoryarray: stops.map((s) => s.stop) }),
        yaxis: axis("detection error ‖e‖ against the tracker (mm)", { rangemode: "tozero" }) }, config);
    }
  }

  // --- session editing: rename, notes, delete -------------------------------------------------------------

  function sessionEditing() {
    const form = document.getElementById("edit-form");
    if (!form) return;
    const confirmBox = document.getElementById("delete-confirm");
    document.getElementById("edit-button").addEventListener("click", () => { form.hidden = false; confirmBox.hidden = true; });
    document.getElementById("edit-cancel").addEventListener("click", () => { form.hidden = true; form.reset(); });
    form.addEventListener("submit", (ev) => {
      ev.preventDefault();
      const error = document.getElementById("edit-error");
      error.textContent = "";
      send("PATCH", `/api/v1/sessions/${sessionId}`, { name: document.getElementById("edit-name").value,
        notes: document.getElementById("edit-notes").value })
        .then(() => window.location.reload())
        .catch((e) => { error.textContent = e.message; });
    });
    document.getElementById("delete-button").addEventListener("click", () => { confirmBox.hidden = false; form.hidden = true; });
    document.getElementById("delete-no").addEventListener("click", () => { confirmBox.hidden = true; });
    document.getElementById("delete-yes").addEventListener("click", () => {
      const error = document.getElementById("delete-error");
      error.textContent = "";
      send("DELETE", `/api/v1/sessions/${sessionId}`).then(() => { window.location.assign("/"); })
        .catch((e) => { error.textContent = `Not deleted: ${e.message}`; });
    });
  }

  function openFromHash() {
    const m = /^#location-(.+)$/.exec(window.location.hash);
    const el = m && document.getElementById(`location-${decodeURIComponent(m[1])}`);
    if (!el) return;
    el.open = true;
    el.scrollIntoView();
  }

  /** The Rerun viewer (a 12 MB download) loads only when its panel is opened, once. */
  function lazyViewer() {
    const panel = document.getElementById("viewer-panel");
    const frame = document.getElementById("rerun-viewer");
    if (!panel || !frame || !frame.dataset.src) return;
    const load = () => { if (panel.open && !frame.src) frame.src = frame.dataset.src; };
    panel.addEventListener("toggle", load);
    load();
  }

  /** Printing: every closed section (the other locations, hand-eye) opened for the print, closed again after. */
  function printAllSections() {
    let opened = [];
    window.addEventListener("beforeprint", () => {
      opened = [...document.querySelectorAll("details:not([open]):not(#viewer-panel)")];
      opened.forEach((d) => { d.open = true; });
      if (window.vantageLazy) window.vantageLazy.drawAll();  // every chart on paper, not only those scrolled to
      window.dispatchEvent(new Event("resize"));  // plotly redraws the charts that were hidden at full width
    });
    window.addEventListener("afterprint", () => { opened.forEach((d) => { d.open = false; }); opened = []; });
  }

  window.vantageCharts = { dyChart, averagingChart, viewCharts, coverageCharts, registrationCharts, setExcluded };
  openFromHash();
  dyChart(); averagingChart(); viewCharts(); coverageCharts(); registrationCharts();
  viewTables(); offerUndo(); sessionEditing(); printAllSections(); lazyViewer();
  document.body.dataset.chartsReady = "1";
})();
