/* A link to a page that takes seconds to build (the analysis report) says so at once:
   a[data-busy] gets aria-busy and shows its data-busy text until the next page arrives
   (or the browser comes back to this one from its cache). */
(function () {
  "use strict";

  function reset() {
    Array.prototype.forEach.call(document.querySelectorAll("a[data-busy][aria-busy]"), function (a) {
      a.removeAttribute("aria-busy");
    });
  }

  document.addEventListener("click", function (event) {
    var a = event.target.closest ? event.target.closest("a[data-busy]") : null;
    if (!a || event.defaultPrevented || event.button !== 0 || event.metaKey || event.ctrlKey || event.shiftKey || event.altKey) {
      return;
    }
    a.setAttribute("aria-busy", "true");
  });
  window.addEventListener("pageshow", reset);
}());
