"""The sockets of ``nearbit live``: a TCP source of CSV lines (:class:`TcpSource`) and a TCP
server of result rows to any number of clients (:class:`RowServer`), both driven by one
``select`` loop so the chain never waits on the network.

A client that reads slowly or not at all never holds the chain back: each client has a
bounded buffer (:data:`CLIENT_BUFFER_BYTES`); rows that do not fit are dropped for that client
alone and counted, and a client that disconnects is dropped. Loopback addresses are the
default of the command line; another address is the user's choice.
"""
from __future__ import annotations

import os
import socket
from typing import Optional

#: bytes of rows held for one client that does not read (about 4000 CSV rows); beyond,
#: that client's rows are dropped and counted (the environment variable is for tests)
CLIENT_BUFFER_BYTES = int(os.environ.get("NEARBIT_LIVE_CLIENT_BUFFER_BYTES", 1 << 20))


#: the kernel's send buffer of each client socket
CLIENT_SOCKET_BUFFER_BYTES = 1 << 16


def accept_ready(listener: socket.socket):
    """The connections waiting on a non-blocking listening socket, each made non-blocking:
    yields (socket, peer) until there are none."""
    while True:
        try:
            conn, peer = listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        conn.setblocking(False)
        yield conn, peer


def recv_now(sock: socket.socket, size: int = 1 << 16):
    """What a non-blocking socket has to read now: the bytes, None when nothing has come,
    b"" when the peer has gone (closed or failed)."""
    try:
        return sock.recv(size)
    except (BlockingIOError, InterruptedError):
        return None
    except OSError:
        return b""


def send_pending(sock: socket.socket, buf: bytearray) -> bool:
    """Send what the non-blocking socket takes of ``buf`` now (removing it from ``buf``);
    False when the peer has gone."""
    while buf:
        try:
            k = sock.send(buf)
        except (BlockingIOError, InterruptedError):
            return True
        except OSError:
            return False
        del buf[:k]
    return True


def parse_address(text: str, option: str) -> tuple:
    """HOST:PORT (HOST may be empty: loopback) -> (host, port); ValueError with one line."""
    host, sep, port = str(text).rpartition(":")
    if not sep:
        host, port = "127.0.0.1", text
    host = host.strip("[]") or "127.0.0.1"
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"{option}: {text!r} is not HOST:PORT") from None
    if not 0 <= p <= 65535:
        raise ValueError(f"{option}: port {p} is not 0-65535")
    return host, p


def listening_socket(host: str, port: int, option: str) -> socket.socket:
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
        family = infos[0][0]
        s = socket.socket(family, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((host, port))
        s.listen(8)
    except OSError as exc:
        raise ValueError(f"{option}: cannot listen on {host}:{port}: {exc.strerror or exc}") from None
    s.setblocking(False)
    return s


class TcpSource:
    """CSV lines from TCP connections on a listening socket, one connection at a time: when
    the source disconnects, the next connection goes on with the same stream (its first line
    is the header again)."""

    def __init__(self, sock: socket.socket):
        self.listener = sock
        self.conn: Optional[socket.socket] = None
        self.peer = None
        self.connections = 0
        host, port = sock.getsockname()[:2]
        self.name = f"tcp {host}:{port}"

    def fileno_to_watch(self):
        return self.conn if self.conn is not None else self.listener

    def on_readable(self):
        """('open', peer) for a new connection, ('data', bytes), ('closed', peer) or None."""
        if self.conn is None:
            for conn, peer in accept_ready(self.listener):
                self.conn, self.peer = conn, peer
                self.connections += 1
                return ("open", peer)
            return None
        data = recv_now(self.conn)
        if data is None:
            return None
        if data:
            return ("data", data)
        peer, self.peer = self.peer, None
        self.conn.close()
        self.conn = None
        return ("closed", peer)

    def close(self):
        if self.conn is not None:
            self.conn.close()
        self.listener.close()


class _Client:
    def __init__(self, sock, peer):
        self.sock, self.peer = sock, peer
        self.buf = bytearray()
        self.sent = self.dropped = 0
        self.header_sent = False
        self.gone = False
        self.thinner = None

    @property
    def name(self):
        return f"client {self.peer[0]}:{self.peer[1]}"


class RowServer:
    """Rows to every TCP client connected to a listening socket; each gets every row from
    when it joins (a CSV client the header first). Never blocks: see the module docstring."""

    def __init__(self, sock: socket.socket, buffer_bytes: int = CLIENT_BUFFER_BYTES):
        self.listener = sock
        self.clients: list = []
        self.closed: list = []  # clients gone, kept for the counts
        self.buffer_bytes = buffer_bytes

    def accept(self):
        for conn, peer in accept_ready(self.listener):
            # a modest kernel buffer: the backlog of a client that does not read shows here,
            # in its own buffer, and is counted, instead of hiding in megabytes of socket buffer
            conn.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, CLIENT_SOCKET_BUFFER_BYTES)
            self.clients.append(_Client(conn, peer))

    def send(self, text: bytes, header: bytes, n_rows: int, every_s=None, result=None, formatter=None):
        """Queue rows for every client (with every_s, each client's own thinning of
        ``result``'s rows through ``formatter(result, rows)``)."""
        from .live import Thinner

        for c in self.clients:
            data, n = text, n_rows
            if every_s:
                c.thinner = c.thinner or Thinner(every_s)
                keep = c.thinner.keep(result.time)
                if not len(keep):
                    continue
                if len(keep) < n_rows:
                    data, n = formatter(result, keep), len(keep)
            if not c.header_sent:
                data = header + data
                c.header_sent = True
            if c.buf and len(c.buf) + len(data) > self.buffer_bytes:
                # rows wait only while the client reads; a client that keeps them waiting
                # past the buffer loses these (a block always goes to a client that has read)
                c.dropped += n
                continue
            c.buf += data
            c.sent += n
        self.flush()

    def wants_write(self):
        return [c.sock for c in self.clients if c.buf]

    def flush(self):
        for c in list(self.clients):
            if not send_pending(c.sock, c.buf):
                self._drop(c)

    def _drop(self, c):
        # rows queued but never delivered count as dropped
        c.gone = True
        self.clients.remove(c)
        self.closed.append(c)
        try:
            c.sock.close()
        except OSError:
            pass

    def poll_closed(self, readable):
        """A readable client socket has closed (or sent something, which is ignored)."""
        for c in list(self.clients):
            if c.sock in readable and recv_now(c.sock, 4096) == b"":
                self._drop(c)

    def counts(self):
        parts = []
        for c in self.closed + self.clients:
            state = "gone" if c.gone else "connected"
            parts.append(f"{c.name}: {c.sent} row(s) queued, {c.dropped} dropped ({state})")
        return parts or ["no client"]

    def close(self, linger_s: float = 2.0):
        """Send what is queued (for at most linger_s), then close every connection."""
        import select
        import time

        deadline = time.monotonic() + linger_s
        while self.wants_write() and time.monotonic() < deadline:
            select.select([], self.wants_write(), [], 0.05)
            self.flush()
        for c in list(self.clients):
            self._drop(c)
            c.gone = False  # closed by us, not lost
        self.listener.close()
