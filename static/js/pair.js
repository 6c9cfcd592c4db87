// The pairing link is /pair#<token>: the token is in the fragment, which the browser never
// sends, so opening the link (or a chat app's preview of it) spends nothing and no access
// log holds it. Here it moves into the confirm form; only its button pairs (a POST).
(function () {
  "use strict";
  var token = window.location.hash.replace(/^#/, "");
  if (!/^[A-Za-z0-9_-]{20,100}$/.test(token)) return;
  history.replaceState(null, "", window.location.pathname); // not kept in the history either
  document.getElementById("pair-token").value = token;
  document.getElementById("pair-link-form").hidden = false;
  document.getElementById("pair-code-form").hidden = true;
  document.getElementById("pair-confirm").focus();
})();
