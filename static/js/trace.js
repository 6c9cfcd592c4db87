// The live trace of the session runner: load force, displacement and velocity with uPlot,
// fed by the trial's server-sent events (decimated chunks while it runs, then the stored
// signal). Follows #trial-state after every htmx swap; #trace itself is preserved.
(function () {
  "use strict";
  var current = null; // {trialId, source, plot, data, pending}

  function box() { return document.getElementById("trace"); }

  function close() {
    if (current && current.source) current.source.close();
    if (current && current.plot) current.plot.destroy();
    current = null;
    var el = box();
    if (el) el.dataset.state = "empty";
  }

  function size(el) {
    return { width: Math.max(320, el.clientWidth - 16), height: 300 };
  }

  function makePlot(el) {
    var dims = size(el);
    var opts = {
      width: dims.width, height: dims.height,
      scales: { x: { time: false }, N: { auto: true }, m: { auto: true } },
      axes: [
        { label: "time (s)" },
        { scale: "N", label: "load force (N)" },
        { scale: "m", side: 1, label: "m · m/s", grid: { show: false } },
      ],
      series: [
        {},
        { label: "load force (N)", scale: "N", stroke: "#2856a3", width: 2 },
        { label: "displacement (m)", scale: "m", stroke: "#2b7a4b", width: 2 },
        { label: "velocity (m/s)", scale: "m", stroke: "#a86200", width: 2 },
      ],
      legend: { live: false },
      cursor: { show: false },
    };
    return new uPlot(opts, [[], [], [], []], el);
  }

  function append(points) {
    var d = current.data;
    for (var i = 0; i < points.t.length; i++) {
      d[0].push(points.t[i]); d[1].push(points.force[i]); d[2].push(points.x[i]); d[3].push(points.v[i]);
    }
    schedule();
  }

  function replace(points) {
    current.data = [points.t.slice(), points.force.slice(), points.x.slice(), points.v.slice()];
    schedule();
  }

  function schedule() {
    if (current.pending) return;
    current.pending = true;
    window.requestAnimationFrame(function () {
      if (!current) return;
      current.pending = false;
      current.plot.setData(current.data);
      var el = box();
      if (el) el.dataset.points = String(current.data[0].length);
    });
  }

  function open(state) {
    close();
    var el = box();
    if (!el || typeof uPlot === "undefined") return;
    current = { trialId: state.dataset.trialId, source: null, plot: makePlot(el), data: [[], [], [], []], pending: false };
    el.dataset.state = "live";
    el.dataset.trialId = current.trialId;
    var source = new EventSource(state.dataset.traceUrl);
    current.source = source;
    // A reconnect replays the stream from its start: start the series again.
    source.addEventListener("open", function () { if (current && current.source === source) current.data = [[], [], [], []]; });
    source.addEventListener("chunk", function (e) { if (current && current.source === source) append(JSON.parse(e.data)); });
    source.addEventListener("final", function (e) {
      if (!current || current.source !== source) return;
      var points = JSON.parse(e.data);
      if (points.t.length) replace(points);
      el.dataset.state = points.t.length ? "drawn" : "empty";
    });
    source.addEventListener("end", function () { source.close(); if (current && current.source === source) current.source = null; });
  }

  function sync() {
    var state = document.getElementById("trial-state");
    if (!state || !box()) { close(); return; }
    var id = state.dataset.trialId, st = state.dataset.trialState;
    if (st === "pending") { if (current) close(); return; }
    if (current && current.trialId === id) return; // already following (or drawn)
    open(state);
  }

  window.addEventListener("resize", function () {
    var el = box();
    if (current && current.plot && el) current.plot.setSize(size(el));
  });
  document.addEventListener("htmx:afterSettle", sync);
  document.addEventListener("DOMContentLoaded", sync);
})();
