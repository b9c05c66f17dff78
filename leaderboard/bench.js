// Sortable tables without dependencies: click a header to sort by that column
// (numbers by their data-value, text alphabetically); click again to reverse.
document.addEventListener("DOMContentLoaded", function () {
  document.querySelectorAll("table.sortable").forEach(function (table) {
    table.querySelectorAll("th").forEach(function (th, col) {
      th.addEventListener("click", function () {
        var body = table.tBodies[0];
        var rows = Array.prototype.slice.call(body.rows);
        var numeric = th.dataset.type === "num";
        var dir = th.dataset.dir === "asc" ? -1 : 1;
        table.querySelectorAll("th").forEach(function (h) { delete h.dataset.dir; });
        th.dataset.dir = dir === 1 ? "asc" : "desc";
        function key(row) {
          var cell = row.cells[col];
          var v = cell.dataset.value !== undefined ? cell.dataset.value : cell.textContent.trim();
          if (!numeric) return v.toLowerCase();
          return v === "" ? Infinity : parseFloat(v);
        }
        rows.sort(function (a, b) {
          var ka = key(a), kb = key(b);
          return (ka < kb ? -1 : ka > kb ? 1 : 0) * dir;
        });
        rows.forEach(function (r) { body.appendChild(r); });
      });
    });
  });
});

// "copy BibTeX": the entry's BibTeX (in its data-bibtex attribute) to the clipboard; where the
// clipboard is not available (a file:// page in some browsers) it is selected in a text box instead.
document.addEventListener("DOMContentLoaded", function () {
  document.querySelectorAll("button.copy-bibtex").forEach(function (button) {
    button.addEventListener("click", function () {
      var text = button.dataset.bibtex;
      function fallback() {
        var box = document.createElement("textarea");
        box.value = text; box.className = "bibtex"; box.readOnly = true;
        button.after(box); box.select();
      }
      if (navigator.clipboard && navigator.clipboard.writeText) {
        navigator.clipboard.writeText(text).then(function () { button.textContent = "copied"; }, fallback);
      } else {
        fallback();
      }
      document.body.dataset.lastBibtex = text;
    });
  });
});
