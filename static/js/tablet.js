/* The subject tablet: shows the prompts of the current trial one at a time, keeps every
   answer in localStorage until the server has acknowledged it, and goes on answering
   while the network is down (the server sends the trial's whole remaining prompt plan;
   a descending series stops locally by its rule). Answers and undos are sent in order,
   each answer with its own Idempotency-Key, so a retry or a double tap stores it once. */
(function () {
  "use strict";

  var root = document.getElementById("tablet");
  if (!root) { return; }
  var screenEl = document.getElementById("tablet-screen");
  var bannerEl = document.getElementById("tablet-connection");
  var undoEl = document.getElementById("tablet-undo");
  var pendingEl = document.getElementById("tablet-pending");
  var csrfMeta = document.querySelector('meta[name="tablet-csrf"]');
  var csrf = csrfMeta ? csrfMeta.getAttribute("content") : "";
  var urls = { state: root.dataset.stateUrl, answer: root.dataset.answerUrl, undo: root.dataset.undoUrl };
  var STORE_KEY = "assistlab.tablet.v1";
  var TAP_GUARD_MS = 300;  // the next prompt's buttons ignore taps this long (a double tap answers once)

  var store = load();      // { queue: [ops], view: {...} }
  var view = null;         // what the screen shows
  var offline = false;
  var unpaired = false;
  var flushing = false;
  var pollTimer = null;
  var pollMs = 2000;
  var retryMs = 1000;
  var guardTimer = null;
  var undoGuardUntil = 0;
  var rendered = "";
  var answered = false;    // an answer or an undo since the last screen: its heading takes the focus
  var asked = 0;           // requests that return a state, numbered as they are sent
  var shownAsked = 0;      // the number of the request whose state the screen shows

  function load() {
    try {
      var raw = window.localStorage.getItem(STORE_KEY);
      var parsed = raw ? JSON.parse(raw) : null;
      if (parsed && Array.isArray(parsed.queue)) { return parsed; }
    } catch (e) { /* unreadable: start afresh */ }
    return { queue: [], view: null };
  }

  function save() {
    store.view = view;
    try { window.localStorage.setItem(STORE_KEY, JSON.stringify(store)); } catch (e) { /* full or private mode */ }
  }

  // crypto.randomUUID exists only in secure contexts; a lab tablet often talks plain http.
  function newKey() {
    if (window.crypto && typeof window.crypto.randomUUID === "function") { return window.crypto.randomUUID(); }
    var b = new Uint8Array(16);
    window.crypto.getRandomValues(b);
    b[6] = (b[6] & 0x0f) | 0x40;
    b[8] = (b[8] & 0x3f) | 0x80;
    var hex = Array.prototype.map.call(b, function (x) { return (x + 0x100).toString(16).slice(1); }).join("");
    return hex.slice(0, 8) + "-" + hex.slice(8, 12) + "-" + hex.slice(12, 16) + "-" + hex.slice(16, 20) + "-" + hex.slice(20);
  }

  function fromServer(state) {
    var undo = [];
    if (state.undo && state.trial) {
      undo.push({ key: state.undo.key, trial_id: state.trial.id, prompts: state.undo.prompts });
    }
    return { screen: state.screen, session_status: state.session_status, trial: state.trial,
             prompts: state.prompts || [], undo: undo, thanks: false, adaptive: !!state.adaptive };
  }

  // The server's state is the truth once nothing of ours is still on its way to it, and
  // unless a state asked for later has been shown already: a poll sent before an answer
  // can come back after the answer's reply, with the prompts the answer has closed.
  function adopt(state, asked) {
    if (asked < shownAsked) { return; }
    if (state.poll_ms) { pollMs = state.poll_ms; }
    if (store.queue.length) { return; }
    shownAsked = asked;
    var next = fromServer(state);
    // "Thank you" stays until the next trial runs: the answered trial (or the pending one
    // after it, once the server has moved on) is all the server can say meanwhile.
    if (view && view.thanks && next.screen === "waiting" && next.trial && next.trial.state === "pending") {
      next.thanks = true;
    }
    view = next;
    save();
    render();
  }

  // --- rendering: every screen is a <template> of the page (templates/tablet/tablet.html) ----

  var format = window.AssistLabFormat;

  function clone(id) {
    return document.getElementById(id).content.firstElementChild.cloneNode(true);
  }

  function slot(node, name) {
    return node.querySelector('[data-slot="' + name + '"]');
  }

  // Text into a slot; a slot left without text is removed (no empty line on the screen).
  function fill(node, name, text) {
    var target = slot(node, name);
    if (!target) { return; }
    if (text === undefined || text === null || text === "") { target.remove(); } else { target.textContent = text; }
  }

  function fillTrial(node, trial) {
    if (trial) {
      fill(node, "number", String(trial.number));
      // an adaptive session's trial count is an upper bound: its runs may finish early
      fill(node, "of", (view && view.adaptive ? "at most " : "") + String(trial.of));
      fill(node, "no-trial", null);
    } else {
      fill(node, "progress", null);
    }
  }

  function choiceNode(prompt, choice) {
    var id = document.getElementById("choice-" + prompt.kind) ? "choice-" + prompt.kind : "choice";
    var button = clone(id);
    button.dataset.value = String(choice.value);
    var space = choice.label.indexOf(" ");
    if (slot(button, "value")) {
      // The label is "<value> <words>": the value is written by the one rule (format.js).
      fill(button, "value", format.scaleValue(choice.value));
      fill(button, "label", space < 0 ? choice.label : choice.label.slice(space + 1));
    } else {
      fill(button, "label", choice.label);
    }
    return button;
  }

  function promptNode(prompt, trial) {
    var box = clone("screen-prompt");
    box.classList.add("tablet-kind-" + prompt.kind);
    fillTrial(box, trial);
    fill(box, "criterion", prompt.criterion_label);
    fill(box, "question", prompt.question);
    if (prompt.reference_label) { fill(box, "reference-label", prompt.reference_label); } else { fill(box, "reference", null); }
    var choices = slot(box, "choices");
    choices.classList.add("tablet-choices-" + prompt.choices.length);
    prompt.choices.forEach(function (choice) { choices.appendChild(choiceNode(prompt, choice)); });
    return box;
  }

  // Which screen the state shows: a name of a #screen-<name> template, or "prompt".
  function screenName() {
    if (unpaired) { return "unpaired"; }
    if (view.screen === "prompts" && view.prompts.length) { return "prompt"; }
    if (view.screen === "complete" || view.screen === "abandoned") { return view.screen; }
    if (view.session_status === "paused") { return "paused"; }
    if (view.thanks) { return "thanks"; }
    if (view.trial && view.trial.state === "running") { return view.trial.rig_live ? "go" : "ready"; }
    return "waiting";
  }

  function screenNode(name) {
    if (name === "prompt") { return promptNode(view.prompts[0], view.trial); }
    var node = clone("screen-" + name);
    fillTrial(node, view.trial);
    // offline, an adaptive session cannot go on: the next trial's level comes from the server
    if (name === "waiting" && offline && view.adaptive) { fill(node, "adaptive-offline", "The next trial needs the connection: its level comes from the server."); } else { fill(node, "adaptive-offline", null); }
    return node;
  }

  // New buttons ignore taps for a moment: the second tap of a double tap must not answer
  // the next prompt. One timer, so a quick second render extends the guard, never cuts it.
  function guard() {
    root.classList.add("tablet-guard");
    if (guardTimer !== null) { window.clearTimeout(guardTimer); }
    guardTimer = window.setTimeout(function () {
      guardTimer = null;
      root.classList.remove("tablet-guard");
    }, TAP_GUARD_MS);
  }

  // Key order differs between sources (the page's JSON is sorted): compare canonically.
  function canonical(value) {
    if (Array.isArray(value)) { return "[" + value.map(canonical).join(",") + "]"; }
    if (value && typeof value === "object") {
      return "{" + Object.keys(value).sort().map(function (k) { return JSON.stringify(k) + ":" + canonical(value[k]); }).join(",") + "}";
    }
    return JSON.stringify(value === undefined ? null : value);
  }

  function render() {
    var name = screenName();
    var signature = canonical([name, view.session_status, view.trial, view.prompts[0] || null]);
    if (signature !== rendered) {
      rendered = signature;
      var hadFocus = answered || (root.contains(document.activeElement) && document.activeElement !== document.body);
      answered = false;
      screenEl.replaceChildren(screenNode(name));
      guard();
      // The new screen's heading takes the focus the answered button had (it is gone now),
      // so a keyboard or switch user goes on from the question, and a screen reader reads it.
      if (hadFocus || name === "prompt") {
        var heading = screenEl.querySelector("[tabindex='-1']");
        if (heading) { heading.focus({ preventScroll: true }); }
      }
    }
    undoEl.hidden = unpaired || !(view.screen === "prompts" && view.undo.length);
    var n = store.queue.filter(function (op) { return op.op === "answer"; }).length;
    pendingEl.textContent = n ? (n === 1 ? "1 answer waiting to be sent" : n + " answers waiting to be sent") : "";
    bannerEl.hidden = !offline;
    root.classList.toggle("tablet-offline", offline);
  }

  // --- answering ---------------------------------------------------------------------

  function onTap(event) {
    var button = event.target.closest(".tablet-choice");
    if (!button || button.disabled || guardTimer !== null) { return; }
    if (!view || view.screen !== "prompts" || !view.prompts.length) { return; }
    Array.prototype.forEach.call(screenEl.querySelectorAll(".tablet-choice"), function (b) { b.disabled = true; });
    button.classList.add("tablet-chosen");
    var prompt = view.prompts[0];
    var raw = button.dataset.value;
    var value = prompt.kind === "weight_judgement" || prompt.kind === "interval_judgement" ? raw : parseInt(raw, 10);
    // The tap time goes with the answer: an offline tablet uploads it later (the server bounds it).
    var body = { trial_id: view.trial.id, kind: prompt.kind, answered_at: new Date().toISOString() };
    if (prompt.kind === "interval_judgement") {
      body.heavier = value;
    } else if (prompt.kind === "weight_judgement") {
      body.reference_label = prompt.reference_label;
      body.judgement = value;
    } else {
      body.value = value;
      if (prompt.criterion) { body.criterion = prompt.criterion; }
    }
    var key = newKey();
    var before = view.prompts.slice();
    var rest = view.prompts.slice(1);
    if (prompt.continue_on && prompt.continue_on.indexOf(value) < 0) {
      // The stop rule of the descending series: any judgement but "lighter" ends it.
      rest = rest.filter(function (p) { return p.kind !== "weight_judgement"; });
    }
    store.queue.push({ op: "answer", key: key, body: body, attempted: false });
    view.prompts = rest;
    if (rest.length) {
      view.undo.push({ key: key, trial_id: view.trial.id, prompts: before });
    } else {
      view.undo = [];
      view.screen = "waiting";
      view.thanks = true;
    }
    save();
    answered = true;
    window.setTimeout(function () { render(); flush(); }, 120);  // let the tap show
  }

  function onUndo() {
    // Its own guard: a double tap on undo undoes one answer, not two.
    if (!view || !view.undo.length || Date.now() < undoGuardUntil) { return; }
    undoGuardUntil = Date.now() + TAP_GUARD_MS;
    var last = view.undo.pop();
    var queued = -1;
    store.queue.forEach(function (op, i) { if (op.op === "answer" && op.key === last.key && !op.attempted) { queued = i; } });
    if (queued >= 0) {
      store.queue.splice(queued, 1);  // never left the tablet: forget it here
    } else {
      store.queue.push({ op: "undo", key: last.key, body: { trial_id: last.trial_id, key: last.key } });
    }
    view.prompts = last.prompts;
    view.screen = "prompts";
    view.thanks = false;
    save();
    answered = true;
    render();
    flush();
  }

  // --- the network -------------------------------------------------------------------

  function request(method, url, body, key) {
    var headers = { "Accept": "application/json", "X-CSRF-Token": csrf };
    if (body) { headers["Content-Type"] = "application/json"; }
    if (key) { headers["Idempotency-Key"] = key; }
    return window.fetch(url, { method: method, headers: headers, credentials: "same-origin", cache: "no-store",
                               body: body ? JSON.stringify(body) : undefined });
  }

  function setOffline(value) {
    if (offline !== value) { offline = value; render(); }
  }

  function flush() {
    if (flushing || unpaired || !store.queue.length) { return; }
    flushing = true;
    var op = store.queue[0];
    op.attempted = true;
    save();
    var url = op.op === "answer" ? urls.answer : urls.undo;
    var number = ++asked;
    request("POST", url, op.body, op.op === "answer" ? op.key : null).then(function (response) {
      if (response.status === 401 || response.status === 403) {
        unpaired = true;
        render();
        return null;
      }
      if (response.status >= 500 || response.status === 429 || response.status === 408) {
        throw new Error("server busy: " + response.status);
      }
      // 2xx stored (or replayed); 404/409/422: refused for good (e.g. the trial was re-run): drop it.
      if (store.queue[0] === op) { store.queue.shift(); }
      save();
      setOffline(false);
      retryMs = 1000;
      return response.json().catch(function () { return null; }).then(function (data) {
        if (!response.ok && window.console) { window.console.warn("tablet: answer refused", response.status, data); }
        if (data && data.state) { adopt(data.state, number); } else if (!store.queue.length) { schedulePoll(0); }
        render();
      });
    }).catch(function () {
      setOffline(true);
      retryMs = Math.min(retryMs * 2, 5000);
      return new Promise(function (resolve) { window.setTimeout(resolve, retryMs); });
    }).then(function () {
      flushing = false;
      if (store.queue.length) { flush(); }
    });
  }

  function poll() {
    pollTimer = null;
    if (store.queue.length) {
      flush();
      schedulePoll(pollMs);
      return;
    }
    var number = ++asked;
    request("GET", urls.state).then(function (response) {
      if (response.status === 401) { unpaired = true; render(); return; }
      if (!response.ok) { throw new Error("state: " + response.status); }
      unpaired = false;
      setOffline(false);
      return response.json().then(function (state) { adopt(state, number); });
    }).catch(function () {
      setOffline(true);
    }).then(function () { schedulePoll(pollMs); });
  }

  function schedulePoll(ms) {
    if (pollTimer !== null) { window.clearTimeout(pollTimer); }
    pollTimer = window.setTimeout(poll, ms);
  }

  // --- start -------------------------------------------------------------------------

  var initial = null;
  try { initial = JSON.parse(document.getElementById("tablet-state").textContent); } catch (e) { initial = null; }
  if (store.queue.length && store.view) {
    view = store.view;  // answers still on their way: our own view is ahead of the server's
  } else if (initial) {
    view = fromServer(initial);
    if (initial.poll_ms) { pollMs = initial.poll_ms; }
  } else {
    view = { screen: "waiting", session_status: "", trial: null, prompts: [], undo: [], thanks: false };
  }
  if (!Array.isArray(view.undo)) { view.undo = []; }
  save();
  render();
  screenEl.addEventListener("click", onTap);
  undoEl.addEventListener("click", onUndo);
  window.addEventListener("online", function () { flush(); schedulePoll(0); });
  window.addEventListener("offline", function () { setOffline(true); });
  flush();
  schedulePoll(pollMs);
}());
