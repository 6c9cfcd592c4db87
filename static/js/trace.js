// The live trace of the session runner: load force, displacement and velocity with uPlot,
// fed by the trial's server-sent events (decimated chunks while it runs, then the stored
// signal). Follows #trial-state after every htmx swap; #trace itself is preserved.
// The time axis runs from 0 to the latest sample, so it grows as samples arrive; the force
// axis (left) and the motion axis (right) put their zero at the same height. The first
// chunk flips #rig-live to "live"; #trace's data-state says what it shows (see runner.html).
(function () {
  "use strict";
  var current = null; // {trialId, source, plot, data, pending, ranges}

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

  function extent(series) {
    var lo = 0, hi = 0;  // zero is always in range
    series.forEach(function (values) {
      for (var i = 0; i < values.length; i++) {
        var v = values[i];
        if (v === null || !isFinite(v)) continue;
        if (v < lo) lo = v;
        if (v > hi) hi = v;
      }
    });
    if (hi - lo <= 0) hi = lo + 1;
    var pad = 0.08 * (hi - lo);
    return [lo < 0 ? lo - pad : 0, hi > 0 ? hi + pad : 0];
  }

  // Both y ranges with their zero at the same height: the larger share below zero wins.
  function ranges(d) {
    var n = extent([d[1]]), m = extent([d[2], d[3]]);
    var below = Math.min(0.9, Math.max(-n[0] / (n[1] - n[0]), -m[0] / (m[1] - m[0])));
    function align(r) {
      if (r[1] <= 0) return [r[0], -r[0] * (1 - below) / below];
      return [-below * r[1] / (1 - below), r[1]];
    }
    var t = d[0].length ? d[0][d[0].length - 1] : 0;
    return { x: [0, Math.max(t, 0.1)], N: align(n), m: align(m) };
  }

  function makePlot(el) {
    var dims = size(el);
    function range(key) { return function () { return current && current.ranges ? current.ranges[key] : [0, 1]; }; }
    var opts = {
      width: dims.width, height: dims.height,
      scales: { x: { time: false, range: range("x") }, N: { range: range("N") }, m: { range: range("m") } },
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
      hooks: {
        draw: [function (u) {
          // What the chart shows, for tests and for anyone reading the DOM.
          el.dataset.xMax = String(u.scales.x.max);
          el.dataset.zeroForce = u.valToPos(0, "N").toFixed(1);
          el.dataset.zeroMotion = u.valToPos(0, "m").toFixed(1);
        }],
      },
    };
    return new uPlot(opts, [[], [], [], []], el);
  }

  // Why a finished trial has no trace; the page may learn that it faulted a poll later.
  function nothingToDraw() {
    var el = box(), state = document.getElementById("trial-state");
    if (el) el.dataset.state = state && state.dataset.trialState === "faulted" ? "faulted" : "none";
  }

  function markLive() {
    var cue = document.getElementById("rig-live");
    if (cue) cue.dataset.live = "true";
  }

  function append(points) {
    if (points.t.length) markLive();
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
      if (!current || !current.plot) return;
      current.pending = false;
      current.ranges = ranges(current.data);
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
      if (points.t.length) {
        replace(points);
        el.dataset.state = "drawn";
        return;
      }
      // Nothing to draw: no empty axes, and the reason instead of the placeholder.
      current.plot.destroy();
      current.plot = null;
      nothingToDraw();
    });
    source.addEventListener("end", function () { source.close(); if (current && current.source === source) current.source = null; });
  }

  function sync() {
    var state = document.getElementById("trial-state");
    if (!state || !box()) { close(); return; }
    var id = state.dataset.trialId, st = state.dataset.trialState;
    if (st === "pending") { if (current) close(); return; }
    if (current && current.trialId === id) { // already following (or drawn)
      if (current.data[0].length) markLive(); // the swap brought the server's cue back
      if (!current.plot) nothingToDraw();
      return;
    }
    open(state);
  }

  window.addEventListener("resize", function () {
    var el = box();
    if (current && current.plot && el) current.plot.setSize(size(el));
  });
  document.addEventListener("htmx:afterSettle", sync);
  document.addEventListener("DOMContentLoaded", sync);
})();
