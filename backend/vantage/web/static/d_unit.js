// The unit of d (distance along the rail) on this page: the server rendered it from `?d_unit=mm|cm`; the
// choice is remembered in localStorage and a page opened without the parameter is reopened in the remembered
// unit. Sets window.vantageDUnit ({unit, per: mm per unit, digits}) for the charts.
(function () {
  const KEY = "vantage.d_unit";
  const sel = document.getElementById("d-unit");
  if (!sel) return;
  const unit = sel.value;
  window.vantageDUnit = { unit, per: unit === "cm" ? 10 : 1, digits: unit === "cm" ? 1 : 0 };
  const params = new URLSearchParams(window.location.search);
  const to = (u) => { params.set("d_unit", u); return `${window.location.pathname}?${params}${window.location.hash}`; };
  let stored = null;
  try { stored = window.localStorage.getItem(KEY); } catch (e) { stored = null; }  // storage may be disabled
  const remember = (u) => { try { window.localStorage.setItem(KEY, u); } catch (e) { /* not remembered */ } };
  if (!params.has("d_unit") && (stored === "mm" || stored === "cm") && stored !== unit) {
    window.location.replace(to(stored));
    return;
  }
  if (params.has("d_unit")) remember(unit);
  sel.addEventListener("change", () => { remember(sel.value); window.location.assign(to(sel.value)); });
})();
