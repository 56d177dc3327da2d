// nightshow ground station: the board (clock, fleet tiles or table, alarms), drawn in the browser.
// The server sends one compact JSON payload per update (gcs/panels/board.py) into a hidden element;
// this draws it. Tiles up to 32 drones, a virtualised table beyond (only the rows in view exist).
// A click on a tile, a row or a drone's alarm writes the drone into the "drone #" field, whose
// update is an ordinary viser GUI event for the server. If no payload arrives for STALE_MS the
// page turns red: the station (or the connection to it) is gone, and nothing on it is current.
(function () {
  if (window.__nsBoard) return;
  window.__nsBoard = true;
  const STALE_MS = 1500;
  const COLOURS = ["green", "blue", "yellow", "red", "grey"];
  const css = document.createElement("style");
  css.textContent = __CSS__;
  document.head.appendChild(css);
  const lost = document.createElement("div");
  lost.id = "ns-lost";
  document.body.appendChild(lost);

  let last = null, lastText = "", lastAt = Date.now(), lastUtc = null;
  let sortKey = "sev", sortDir = -1, filter = "";
  let order = [];

  function b64(s, Type) {
    const bin = atob(s), u8 = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) u8[i] = bin.charCodeAt(i);
    return new Type(u8.buffer);
  }
  function pad(n, w) { return String(n).padStart(w, "0"); }
  function hms(utc) {
    const d = new Date(utc * 1000);
    return pad(d.getUTCHours(), 2) + ":" + pad(d.getUTCMinutes(), 2) + ":" + pad(d.getUTCSeconds(), 2);
  }
  function span(s) {
    if (s === null || s === undefined) return "";
    const a = Math.abs(s), m = Math.floor(a / 60), sec = a - 60 * m;
    return (s < 0 ? "-" : "") + (m ? m + ":" + pad(sec.toFixed(1), 4) : sec.toFixed(1)) + " s";
  }
  function esc(s) { return String(s).replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" })[c]); }

  // The selection bridge: the "drone #" text field of the drone panel.
  function select(n) {
    const labels = Array.from(document.querySelectorAll("p, span, label, div")).filter(
      (e) => e.childElementCount === 0 && e.textContent === "drone #");
    for (const l of labels) {
      let box = l.parentElement;
      for (let k = 0; k < 5 && box && !box.querySelector("input"); k++) box = box.parentElement;
      const input = box && box.querySelector("input");
      if (!input) continue;
      const setter = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, "value").set;
      setter.call(input, String(n));
      input.dispatchEvent(new Event("input", { bubbles: true }));
      if (last) { last.sel = n; drawFleet(); }
      return true;
    }
    return false;
  }
  window.nsSelect = select;

  function drawClock(c) {
    const el = document.getElementById("ns-clock");
    if (!el) return;
    const ms = pad(Math.floor((c.utc * 1000) % 1000), 3);
    const parts = [];
    if (c.t1 !== null) parts.push((c.t1 > 0 ? "t1 in " + span(c.t1) : "t1 " + span(-c.t1) + " ago"));
    if (c.t2 !== null) parts.push((c.t2 > 0 ? "t2 in " + span(c.t2) : "t2 " + span(-c.t2) + " ago"));
    el.innerHTML =
      '<div class="ns-utc">' + hms(c.utc) + "." + ms + ' <small style="font-size:12px;color:#adb5bd">UTC</small></div>' +
      '<div class="ns-showtime">' + (c.show === null ? "no take-off" : "show " + span(c.show)) + "</div>" +
      '<div class="ns-phase"><b>' + esc(c.phase) + "</b>" + (c.next ? " &middot; " + esc(c.next) : "") + "</div>" +
      '<div class="ns-count">' + esc(parts.join("  ")) + "</div>" +
      '<div class="ns-count">' + esc(c.fleet) + "</div>";
  }

  function drawTiles(f) {
    const el = document.getElementById("ns-fleet");
    if (el.dataset.kind !== "tiles") { el.innerHTML = '<div class="ns-tiles"></div>'; el.dataset.kind = "tiles"; }
    const grid = el.firstChild;
    const known = new Map(f.num.map((n, i) => [n, i]));
    const want = [];
    for (let n = 1; n <= f.expected; n++) want.push(n);
    while (grid.children.length > want.length) grid.removeChild(grid.lastChild);
    while (grid.children.length < want.length) {
      const t = document.createElement("div");
      t.className = "ns-tile";
      t.innerHTML = '<span class="n"></span><span class="w"></span><span class="b"><i></i></span>';
      t.addEventListener("click", () => select(Number(t.dataset.drone)));
      grid.appendChild(t);
    }
    want.forEach((n, k) => {
      const t = grid.children[k], i = known.get(n);
      const heard = i !== undefined;
      const cls = "ns-tile " + (heard ? "ns-c" + f.col[i] : "unheard") + (n === f.sel ? " sel" : "");
      if (t.className !== cls) t.className = cls;
      t.dataset.drone = n;
      t.dataset.health = heard ? COLOURS[f.col[i]] : "unheard";
      const word = heard ? f.words[f.word[i]] : "-";
      t.children[0].textContent = n;
      if (t.children[1].textContent !== word) t.children[1].textContent = word;
      t.title = heard ? "drone " + n + ": " + f.causes[f.cause[i]] : "drone " + n + ": not heard yet";
      t.children[2].firstChild.style.width = (heard ? f.bat[i] : 0) + "%";
    });
  }

  const COLS = [["sev", ""], ["num", "drone"], ["net", "net"], ["word", "state"], ["bat", "batt"], ["err", "err m"],
                ["cause", "cause"]];
  function drawTable(f) {
    const el = document.getElementById("ns-fleet");
    if (el.dataset.kind !== "table") {
      el.dataset.kind = "table";
      el.innerHTML =
        '<div class="ns-tablebar"><input placeholder="filter: 17, 100-200, red, yellow, net 2, RTK ..." aria-label="filter drones">' +
        "<span></span></div>" +
        '<div class="ns-thead">' + COLS.map(([k, l]) => '<span data-k="' + k + '">' + l + "</span>").join("") + "</div>" +
        '<div class="ns-scroll"><div class="ns-space"></div></div>';
      el.querySelector("input").addEventListener("input", (e) => { filter = e.target.value.trim().toLowerCase(); drawTable(last.fleet); });
      el.querySelector(".ns-thead").addEventListener("click", (e) => {
        const k = e.target.dataset.k;
        if (!k) return;
        sortDir = sortKey === k ? -sortDir : (k === "num" || k === "net" ? 1 : -1);
        sortKey = k;
        drawTable(last.fleet);
      });
      el.querySelector(".ns-scroll").addEventListener("scroll", () => drawRows(last.fleet));
    }
    const n = f.num.length;
    const key = {
      sev: (i) => f.col[i] * 1e4 - f.num[i] / 1e4, num: (i) => f.num[i], net: (i) => f.net[i] * 1e4 + f.num[i],
      word: (i) => f.word[i], bat: (i) => f.bat[i], err: (i) => f.err[i], cause: (i) => f.cause[i],
    }[sortKey];
    let idx = [];
    const m = filter.match(/^(\d+)\s*-\s*(\d+)$/), netm = filter.match(/^net\s*(\d+)$/);
    const ci = COLOURS.indexOf(filter);
    for (let i = 0; i < n; i++) {
      if (filter) {
        if (m) { if (f.num[i] < +m[1] || f.num[i] > +m[2]) continue; }
        else if (netm) { if (f.net[i] !== +netm[1]) continue; }
        else if (ci >= 0) { if (f.col[i] !== ci) continue; }
        else if (/^\d+$/.test(filter)) { if (String(f.num[i]) !== filter) continue; }
        else if (!(f.words[f.word[i]] + " " + f.causes[f.cause[i]]).toLowerCase().includes(filter)) continue;
      }
      idx.push(i);
    }
    idx.sort((a, b) => sortDir * (key(a) - key(b)) || f.num[a] - f.num[b]);
    order = idx;
    el.querySelector(".ns-tablebar span").textContent = idx.length + " of " + f.expected + " shown";
    el.querySelectorAll(".ns-thead span").forEach((s) => s.classList.toggle("on", s.dataset.k === sortKey));
    drawRows(f);
  }
  function drawRows(f) {
    // A pool of row elements updated in place: a row under the pointer is never replaced (a click
    // whose press and release land on two different elements is no click).
    const el = document.getElementById("ns-fleet");
    const scroll = el.querySelector(".ns-scroll"), space = el.querySelector(".ns-space");
    const H = 20;
    space.style.height = order.length * H + "px";
    const first = Math.max(0, Math.floor(scroll.scrollTop / H) - 5);
    const lastRow = Math.min(order.length, Math.ceil((scroll.scrollTop + scroll.clientHeight) / H) + 5);
    const need = lastRow - first;
    while (space.children.length < need) {
      const row = document.createElement("div");
      row.className = "ns-row";
      row.innerHTML = '<span class="dot"></span><span></span><span></span><span></span><span></span><span></span><span></span>';
      space.appendChild(row);
    }
    while (space.children.length > need) space.removeChild(space.lastChild);
    for (let r = first; r < lastRow; r++) {
      const i = order[r], row = space.children[r - first], c = row.children;
      const cls = "ns-row" + (f.num[i] === f.sel ? " sel" : "");
      if (row.className !== cls) row.className = cls;
      row.style.top = r * H + "px";
      row.dataset.drone = f.num[i];
      row.dataset.health = COLOURS[f.col[i]];
      const vals = [null, String(f.num[i]), String(f.net[i]), f.words[f.word[i]], f.bat[i] + "%",
                    (f.err[i] / 10).toFixed(1), f.causes[f.cause[i]]];
      const dot = "dot ns-c" + f.col[i];
      if (c[0].className !== dot) c[0].className = dot;
      for (let k = 1; k < 7; k++) if (c[k].textContent !== vals[k]) c[k].textContent = vals[k];
    }
  }
  document.addEventListener("click", (e) => {
    const row = e.target.closest && e.target.closest(".ns-row, .ns-alarm[data-drone]");
    if (row) select(Number(row.dataset.drone));
  });

  function drawFleet() {
    const f = last.fleet;
    f.sel = last.sel;
    if (f.table) drawTable(f); else drawTiles(f);
  }

  function drawAlarms(a) {
    const el = document.getElementById("ns-alarms");
    if (!el) return;
    const head = '<div class="ns-alarmhead"><span>Alarms: ' + a.active + " active" +
      (a.unacked ? ", " + a.unacked + " new" : "") + "</span></div>";
    const rows = a.list.map((x) =>
      '<div class="ns-alarm s' + x.s + (x.on ? "" : " off") + '"' + (x.d ? ' data-drone="' + x.d + '"' : "") + ">" +
      '<span class="sv"></span><span class="t">' + hms(x.t) + "</span><span class=\"x\">" + esc(x.x) + "</span></div>");
    el.innerHTML = head + '<div class="ns-alarms">' +
      (rows.length ? rows.join("") : '<div class="ns-noalarm">no alarms</div>') + "</div>";
  }

  // Three elements, each redrawn only when its text changed: the clock (every update), the fleet
  // (when a drone's state does), the alarm list (when an alarm moves). Each container remembers what
  // it shows (`__ns`): one the page rebuilt (an empty new element) is drawn again at once.
  let fleetText = "", alarms = null;
  function stale(id, text) { const el = document.getElementById(id); return el !== null && el.__ns !== text; }
  function mark(id, text) { const el = document.getElementById(id); if (el) el.__ns = text; }
  function take() {
    const src = document.getElementById("ns-data"), fsrc = document.getElementById("ns-fleet-data");
    const asrc = document.getElementById("ns-alarm-data");
    if (!src || !fsrc || !asrc) return;
    const text = src.textContent, ftext = fsrc.textContent, atext = asrc.textContent;
    if (text !== lastText || !last) {
      const p = JSON.parse(text);
      p.fleet = last ? last.fleet : null;
      if (p.clock.utc !== lastUtc) {
        lastUtc = p.clock.utc; lastAt = Date.now();
        document.body.classList.remove("ns-stale");
      }
      lastText = text;
      last = p;
    }
    if (ftext !== fleetText) {
      const f = JSON.parse(ftext);
      f.num = Array.from(b64(f.num, Uint16Array));
      f.col = b64(f.col, Uint8Array); f.word = b64(f.word, Uint8Array); f.bat = b64(f.bat, Uint8Array);
      f.cause = b64(f.cause, Uint16Array); f.err = b64(f.err, Uint16Array); f.net = b64(f.net, Uint8Array);
      last.fleet = f;
      fleetText = ftext;
    }
    if (stale("ns-clock", text)) { drawClock(last.clock); mark("ns-clock", text); }
    const shown = ftext + "|" + last.sel;
    if (stale("ns-fleet", shown) && last.fleet) { drawFleet(); mark("ns-fleet", shown); }
    if (stale("ns-alarms", atext)) {
      alarms = JSON.parse(atext);
      drawAlarms(alarms);
      mark("ns-alarms", atext);
    }
  }
  new MutationObserver(take).observe(document.body, { childList: true, subtree: true, characterData: true });
  setInterval(() => {
    take();
    const stale = last !== null && Date.now() - lastAt > STALE_MS;
    if (stale) {
      lost.textContent = "GROUND STATION CONNECTION LOST: nothing received for " +
        ((Date.now() - lastAt) / 1000).toFixed(0) + " s; last data " + hms(lastUtc) + " UTC. Nothing shown is current.";
    }
    document.body.classList.toggle("ns-stale", stale);
  }, 250);
})();
