/* How numbers read on the tablet: the rules of app/web/formatting.py (scale values and
   weights), so the subject and the experimenter see the same "+1", "0", "−1", "0.10 kg".
   tests/web/test_formatting.py runs both over the same values. */
(function (root) {
  "use strict";
  var MINUS = "\u2212";
  var MISSING = "\u2013";

  function finite(value) {
    return value !== null && value !== undefined && typeof value !== "boolean" && isFinite(Number(value));
  }

  function scaleValue(value) {
    if (!finite(value)) { return MISSING; }
    var v = Math.round(Number(value));
    if (v > 0) { return "+" + v; }
    if (v < 0) { return MINUS + (-v); }
    return "0";
  }

  function kg(value) {
    if (!finite(value)) { return MISSING; }
    var x = Number(value);
    var two = Math.abs(x - Math.round(x * 100) / 100) <= 1e-9;
    return x.toFixed(two ? 2 : 3).replace("-", MINUS);
  }

  function weight(value) {
    var text = kg(value);
    return text === MISSING ? text : text + " kg";
  }

  var api = { scaleValue: scaleValue, kg: kg, weight: weight };
  if (typeof module !== "undefined" && module.exports) { module.exports = api; } else { root.AssistLabFormat = api; }
}(this));
