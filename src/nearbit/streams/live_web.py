"""The rig-floor page of ``nearbit live --web HOST:PORT``: a toolface dial with the trail of
the last seconds, inclination and azimuth with their σ, rpm and the current status, for any
number of browsers at once, with nothing loaded from the internet.

``GET /`` is the page (inline HTML, CSS, SVG and script); ``GET /events`` a Server-Sent
Events stream of display updates (JSON) at most :data:`UPDATE_S` apart, the latest state
first, so a browser that joins sees the current values at once. The server lives in the
``select`` loop of ``nearbit live`` (non-blocking sockets): a browser that does not read
loses updates past its buffer (the next one carries the whole state), never the chain's time.

The dial shows gravity toolface, or magnetic toolface where the tool is within
:data:`MTF_BELOW_INC_DEG` of vertical (gravity toolface is undefined there), as a directional
driller expects; the status banner is green only for an 'ok' row, red when the fluxgates are
disturbed or a sample was rejected, amber for any other qualified row (no heading, near
vertical, ...), and grey while there is no estimate: a bad reading is never shown as a good
one.
"""
from __future__ import annotations

import json
import socket
import time

import numpy as np

#: seconds between display updates at most (5 a second: readable, not flickering)
UPDATE_S = 0.2
#: the trail of the dial, seconds of stream time
TRAIL_S = 5.0
#: points of the trail at most
TRAIL_POINTS = 50
#: below this inclination (degrees) the dial shows magnetic toolface
MTF_BELOW_INC_DEG = 5.0
#: bytes held for a browser that does not read; beyond, its updates are dropped
BROWSER_BUFFER_BYTES = 1 << 18
#: status words that turn the banner red
ALARM_WORDS = ("mag_disturbed", "outlier", "nan_reading", "saturated", "time_gap")


def _num(x, nd=2):
    x = float(x)
    return None if not np.isfinite(x) else round(x, nd)


class DisplayFeed:
    """The display's state from the result rows as they come: the last row's angles, σ and
    status, rpm from the gyro, and the toolface trail."""

    def __init__(self):
        self.state = None
        self.trail = []  # (t, toolface deg, 'gtf'|'mtf')
        self.t_last_sent = -np.inf

    def update(self, result, gyr_z=None):
        """Take a block of rows (and its z gyro, rad/s); returns the update to send now, or None."""
        t = np.asarray(result.time, float)
        inc = np.asarray(result.inc, float)
        for i in range(len(t)):
            mtf = np.isfinite(inc[i]) and inc[i] < MTF_BELOW_INC_DEG
            tf = float(result.mtf[i] if mtf else result.gtf[i])
            # a point every TRAIL_S/TRAIL_POINTS of stream time: the trail spans seconds at any rate
            if np.isfinite(tf) and (not self.trail or t[i] - self.trail[-1][0] >= TRAIL_S / TRAIL_POINTS):
                self.trail.append((float(t[i]), tf, "mtf" if mtf else "gtf"))
        cut = float(t[-1]) - TRAIL_S
        k = 0
        while k < len(self.trail) and self.trail[k][0] < cut:
            k += 1
        del self.trail[:k]
        i = len(t) - 1
        ex = result.extra
        mtf_now = bool(np.isfinite(inc[i]) and inc[i] < MTF_BELOW_INC_DEG)
        status = str(result.status[i])
        rpm = None
        if gyr_z is not None and len(gyr_z):
            rpm = _num(np.nanmean(np.asarray(gyr_z, float)[-20:]) * 60.0 / (2 * np.pi), 1)
        self.state = {
            "t": _num(t[i], 3), "inc": _num(inc[i]), "azi": _num(result.azi[i]), "gtf": _num(result.gtf[i], 1),
            "mtf": _num(result.mtf[i], 1),
            "inc_sigma": _num(ex["inc_sigma_deg"][i], 3) if "inc_sigma_deg" in ex else None,
            "azi_sigma": _num(ex["azi_sigma_deg"][i], 3) if "azi_sigma_deg" in ex else None,
            "tf_kind": "MTF" if mtf_now else "GTF", "rpm": rpm, "status": status,
            "alarm": any(w in status.split("+") for w in ALARM_WORDS),
            "ok": status == "ok",
            "trail": [[round(a, 3), round(b, 1), c] for a, b, c in self.trail],
        }
        now = time.monotonic()
        if now - self.t_last_sent >= UPDATE_S:
            self.t_last_sent = now
            return self.state
        return None


class _Browser:
    def __init__(self, sock, peer):
        self.sock, self.peer = sock, peer
        self.request = b""
        self.buf = bytearray()
        self.events = False
        self.close_after = False
        self.sent = self.dropped = 0


class WebServer:
    """The page and its event stream on a listening socket (see the module docstring)."""

    def __init__(self, sock: socket.socket):
        self.listener = sock
        self.browsers: list = []
        self.last = None
        self.served_pages = 0

    def accept(self):
        from .live_net import accept_ready

        for conn, peer in accept_ready(self.listener):
            self.browsers.append(_Browser(conn, peer))

    def sockets(self):
        return [b.sock for b in self.browsers]

    def wants_write(self):
        return [b.sock for b in self.browsers if b.buf]

    def on_readable(self, ready):
        from .live_net import recv_now

        for b in list(self.browsers):
            if b.sock not in ready:
                continue
            data = recv_now(b.sock, 4096)
            if data is None:
                continue
            if not data:
                self._close(b)
                continue
            if b.events:
                continue  # a browser says nothing on an event stream; ignore it
            b.request += data
            if b"\r\n\r\n" in b.request or len(b.request) > 8192:
                self._respond(b)

    def _respond(self, b):
        line = b.request.split(b"\r\n", 1)[0].decode("latin-1", errors="replace").split()
        path = line[1] if len(line) >= 2 else "/"
        if len(line) < 2 or line[0] != "GET":
            self._reply(b, "405 Method Not Allowed", "text/plain", b"GET only\n")
        elif path.split("?")[0] == "/":
            self.served_pages += 1
            self._reply(b, "200 OK", "text/html; charset=utf-8", PAGE.encode("utf-8"))
        elif path.split("?")[0] == "/events":
            b.events = True
            b.buf += (b"HTTP/1.1 200 OK\r\nContent-Type: text/event-stream\r\nCache-Control: no-cache\r\n"
                      b"Connection: keep-alive\r\n\r\n")
            if self.last is not None:
                b.buf += self._event(self.last)
        else:
            self._reply(b, "404 Not Found", "text/plain", b"not found\n")
        self.flush()

    def _reply(self, b, status, ctype, body):
        b.buf += (f"HTTP/1.1 {status}\r\nContent-Type: {ctype}\r\nContent-Length: {len(body)}\r\n"
                  f"Cache-Control: no-store\r\nConnection: close\r\n\r\n").encode() + body
        b.close_after = True

    @staticmethod
    def _event(state) -> bytes:
        return b"data: " + json.dumps(state, separators=(",", ":")).encode() + b"\n\n"

    def publish(self, state):
        self.last = state
        ev = self._event(state)
        for b in self.browsers:
            if not b.events:
                continue
            if b.buf and len(b.buf) + len(ev) > BROWSER_BUFFER_BYTES:
                b.dropped += 1
                continue
            b.buf += ev
            b.sent += 1
        self.flush()

    def flush(self):
        from .live_net import send_pending

        for b in list(self.browsers):
            if not send_pending(b.sock, b.buf) or (b.close_after and not b.buf):
                self._close(b)

    def _close(self, b):
        if b in self.browsers:
            self.browsers.remove(b)
        try:
            b.sock.close()
        except OSError:
            pass

    def counts(self) -> str:
        n = sum(b.events for b in self.browsers)
        return f"web: {self.served_pages} page(s) served, {n} browser(s) watching"

    def close(self):
        for b in list(self.browsers):
            self._close(b)
        self.listener.close()


PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>nearbit live toolface</title>
<meta name="viewport" content="width=device-width, initial-scale=1">
<style>
body { background: #111; color: #eee; font-family: sans-serif; margin: 0; }
#banner { font-size: 2.2em; font-weight: bold; text-align: center; padding: 0.3em; background: #555; }
#banner.ok { background: #1d6b2a; } #banner.alarm { background: #b00020; } #banner.none { background: #555; }
#banner.caution { background: #b36b00; }
main { display: flex; flex-wrap: wrap; justify-content: center; align-items: center; gap: 2em; padding: 1em; }
.big { font-size: 3em; font-weight: bold; } .label { color: #aaa; font-size: 1.1em; }
.sigma { color: #bbb; font-size: 1.3em; } td { padding: 0.2em 0.8em; }
</style></head><body>
<div id="banner" class="none">waiting for data</div>
<main>
<svg id="dial" width="420" height="500" viewBox="-210 -210 420 500">
  <circle r="190" fill="#222" stroke="#888" stroke-width="3"/>
  <g id="ticks"></g>
  <g id="trail"></g>
  <line id="needle" x1="0" y1="0" x2="0" y2="-170" stroke="#ffcc00" stroke-width="8" stroke-linecap="round"
        transform="rotate(0)"/>
  <circle r="10" fill="#ffcc00"/>
  <text id="tfkind" x="-60" y="262" text-anchor="middle" fill="#aaa" font-size="26">GTF</text>
  <text id="tfval" x="40" y="266" text-anchor="middle" fill="#fff" font-size="44" font-weight="bold">--</text>
</svg>
<table>
<tr><td class="label">inclination</td><td><span id="inc" class="big">--</span><span class="big">&deg;</span>
 <span class="sigma">&plusmn; <span id="inc_sigma">--</span>&deg;</span></td></tr>
<tr><td class="label">azimuth</td><td><span id="azi" class="big">--</span><span class="big">&deg;</span>
 <span class="sigma">&plusmn; <span id="azi_sigma">--</span>&deg;</span></td></tr>
<tr><td class="label">rpm</td><td><span id="rpm" class="big">--</span></td></tr>
<tr><td class="label">time</td><td><span id="t" class="sigma">--</span> s</td></tr>
<tr><td class="label">status</td><td><span id="status" class="sigma">--</span></td></tr>
</table>
</main>
<script>
(function () {
  var ticks = document.getElementById("ticks");
  for (var a = 0; a < 360; a += 30) {
    var r = a * Math.PI / 180, x = Math.sin(r), y = -Math.cos(r);
    var l = document.createElementNS("http://www.w3.org/2000/svg", "line");
    l.setAttribute("x1", 175 * x); l.setAttribute("y1", 175 * y);
    l.setAttribute("x2", 190 * x); l.setAttribute("y2", 190 * y);
    l.setAttribute("stroke", "#888"); l.setAttribute("stroke-width", "3"); ticks.appendChild(l);
    var t = document.createElementNS("http://www.w3.org/2000/svg", "text");
    t.setAttribute("x", 155 * x); t.setAttribute("y", 155 * y + 7); t.setAttribute("fill", "#ccc");
    t.setAttribute("font-size", "18"); t.setAttribute("text-anchor", "middle");
    t.textContent = a === 0 ? "HS" : String(a); ticks.appendChild(t);
  }
  function set(id, v, nd) {
    document.getElementById(id).textContent = (v === null || v === undefined) ? "--" :
      (nd === undefined ? String(v) : Number(v).toFixed(nd));
  }
  function show(s) {
    var banner = document.getElementById("banner");
    banner.textContent = s.status;
    banner.className = s.inc === null ? "none" : (s.alarm ? "alarm" : (s.ok ? "ok" : "caution"));
    set("inc", s.inc, 2); set("azi", s.azi, 2); set("inc_sigma", s.inc_sigma, 2); set("azi_sigma", s.azi_sigma, 2);
    set("rpm", s.rpm, 1); set("t", s.t, 3); set("status", s.status);
    var tf = s.tf_kind === "MTF" ? s.mtf : s.gtf;
    set("tfkind", s.tf_kind); set("tfval", tf, 1);
    var needle = document.getElementById("needle");
    needle.setAttribute("transform", "rotate(" + (tf === null ? 0 : tf) + ")");
    needle.setAttribute("visibility", tf === null ? "hidden" : "visible");
    needle.setAttribute("data-toolface", tf === null ? "" : String(tf));
    var g = document.getElementById("trail");
    while (g.firstChild) g.removeChild(g.firstChild);
    var n = s.trail.length;
    for (var i = 0; i < n; i++) {
      var r = s.trail[i][1] * Math.PI / 180, c = document.createElementNS("http://www.w3.org/2000/svg", "circle");
      c.setAttribute("cx", 120 * Math.sin(r)); c.setAttribute("cy", -120 * Math.cos(r)); c.setAttribute("r", 6);
      c.setAttribute("fill", "#ffcc00"); c.setAttribute("fill-opacity", String(0.1 + 0.9 * (i + 1) / n));
      g.appendChild(c);
    }
    document.body.setAttribute("data-updates", String(Number(document.body.getAttribute("data-updates") || 0) + 1));
  }
  var es = new EventSource("/events");
  es.onmessage = function (e) { show(JSON.parse(e.data)); };
  es.onerror = function () {
    var b = document.getElementById("banner"); b.textContent = "connection lost: reconnecting"; b.className = "none";
  };
})();
</script>
</body></html>
"""
