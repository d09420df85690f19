// Leave empty filter fields out of the query string, so the URL says only what was asked.
document.querySelectorAll("form.filters").forEach((form) => {
  form.addEventListener("submit", () => {
    form.querySelectorAll("input").forEach((input) => { if (input.value === "") input.disabled = true; });
  });
});
