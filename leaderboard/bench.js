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

// Filters: a <select data-filter="family|access"> hides every element whose data-family /
// data-access (a space-separated list) does not hold the chosen value; "" shows everything.
document.addEventListener("DOMContentLoaded", function () {
  var selects = document.querySelectorAll("select[data-filter]");
  function apply() {
    var chosen = {};
    selects.forEach(function (s) { chosen[s.dataset.filter] = s.value; });
    Object.keys(chosen).forEach(function (name) {
      document.querySelectorAll("[data-" + name + "]").forEach(function (el) {
        if (el.tagName === "SELECT") return;
        var values = el.getAttribute("data-" + name).split(" ");
        var hidden = chosen[name] !== "" && values.indexOf(chosen[name]) < 0;
        el.classList.toggle("filtered-" + name, hidden);
        el.classList.toggle("filtered", Object.keys(chosen).some(function (n) {
          return el.classList.contains("filtered-" + n);
        }));
      });
    });
  }
  selects.forEach(function (s) { s.addEventListener("change", apply); });
});
