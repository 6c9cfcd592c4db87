// Keyboard shortcut of the session runner: R runs the current trial (not while typing).
(function () {
  "use strict";
  document.addEventListener("keyup", function (event) {
    if (event.key !== "r" && event.key !== "R") return;
    if (event.ctrlKey || event.metaKey || event.altKey) return;
    var target = event.target;
    if (target && target.closest && target.closest("input, textarea, select, [contenteditable]")) return;
    var button = document.getElementById("run-button");
    if (button && !button.disabled) button.click();
  });
})();
