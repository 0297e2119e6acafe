"""A WebSocket client on a plain blocking socket, written from RFC 6455: for ``tta bench foxglove``, whose
latency figure must not include its own client's overhead.

The ``websockets`` library's sync client reads frames on a background thread, assembles them in
Python-level buffers and hands each message to the caller's thread; for a 680 kB frame on this machine
that costs ~2.8 ms more than reading the frame here, in the caller's thread, straight into one buffer
(docs/foxglove.md, "Figures"). What it speaks: the opening handshake (``Sec-WebSocket-Accept`` checked,
one subprotocol from those offered), unmasked server frames of any length, fragmented messages,
masked client frames, answering pings, and the closing handshake. No extensions (no compression).
"""

from __future__ import annotations

import base64
import hashlib
import os
import socket
import struct
from collections.abc import Sequence
from urllib.parse import urlsplit

GUID = b"258EAFA5-E914-47DA-95CA-C5AB0DC85B11"
OP_CONT, OP_TEXT, OP_BINARY, OP_CLOSE, OP_PING, OP_PONG = 0x0, 0x1, 0x2, 0x8, 0x9, 0xA


class WebSocketError(ConnectionError):
    """The server broke the protocol, refused the handshake or closed the connection."""


def accept_key(key: str) -> str:
    """The ``Sec-WebSocket-Accept`` a server must answer to ``Sec-WebSocket-Key: key`` (RFC 6455 4.2.2)."""
    return base64.b64encode(hashlib.sha1(key.encode() + GUID).digest()).decode()


def frame(opcode: int, data: bytes, mask: bytes | None = None) -> bytes:
    """One final frame; masked with ``mask`` (4 bytes) as a client must send it, unmasked without."""
    n = len(data)
    b1 = 0x80 if mask is not None else 0
    if n < 126:
        head = struct.pack("!BB", 0x80 | opcode, b1 | n)
    elif n < 1 << 16:
        head = struct.pack("!BBH", 0x80 | opcode, b1 | 126, n)
    else:
        head = struct.pack("!BBQ", 0x80 | opcode, b1 | 127, n)
    if mask is None:
        return head + data
    key = (mask * (n // 4 + 1))[:n]
    masked = (int.from_bytes(data, "little") ^ int.from_bytes(key, "little")).to_bytes(n, "little")
    return head + mask + masked


class SocketWebSocket:
    """A client connection: :meth:`recv` returns one whole message (``str`` for text, ``bytes`` for
    binary), read in the calling thread; :meth:`send` sends one."""

    def __init__(self, url: str, subprotocols: Sequence[str] = (), timeout_s: float = 10.0) -> None:
        u = urlsplit(url)
        if u.scheme != "ws" or not u.hostname:
            raise ValueError(f"{url!r}: only ws://HOST[:PORT][/PATH] is spoken")
        self.timeout_s = timeout_s  # for the handshake and for the rest of a frame once it has begun
        self.sock = socket.create_connection((u.hostname, u.port or 80), timeout=timeout_s)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._buf = bytearray()
        self.closed = False
        key = base64.b64encode(os.urandom(16)).decode()
        lines = [f"GET {u.path or '/'}{'?' + u.query if u.query else ''} HTTP/1.1",
                 f"Host: {u.netloc}", "Upgrade: websocket", "Connection: Upgrade",
                 f"Sec-WebSocket-Key: {key}", "Sec-WebSocket-Version: 13"]
        if subprotocols:
            lines.append(f"Sec-WebSocket-Protocol: {', '.join(subprotocols)}")
        self.sock.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
        while b"\r\n\r\n" not in self._buf:
            self._fill()
        end = self._buf.index(b"\r\n\r\n")
        head = bytes(self._buf[:end]).decode("latin-1").split("\r\n")
        del self._buf[:end + 4]
        headers = {k.strip().lower(): v.strip() for k, _, v in (h.partition(":") for h in head[1:])}
        if not head[0].startswith("HTTP/1.1 101"):
            raise WebSocketError(f"handshake refused: {head[0]}")
        if headers.get("sec-websocket-accept") != accept_key(key):
            raise WebSocketError("handshake: wrong Sec-WebSocket-Accept")
        self.subprotocol = headers.get("sec-websocket-protocol")
        if subprotocols and self.subprotocol not in subprotocols:
            raise WebSocketError(f"handshake: subprotocol {self.subprotocol!r}, offered {list(subprotocols)}")

    # --- reading --------------------------------------------------------------------------------
    def _fill(self) -> None:
        chunk = self.sock.recv(1 << 16)
        if not chunk:
            self.closed = True
            raise WebSocketError("connection closed by the server")
        self._buf += chunk

    def _exact(self, n: int) -> bytes:
        """``n`` bytes: from what is buffered, the rest read straight into one buffer."""
        if len(self._buf) >= n:
            out = bytes(self._buf[:n])
            del self._buf[:n]
            return out
        out_b = bytearray(n)
        view = memoryview(out_b)
        got = len(self._buf)
        view[:got] = self._buf
        self._buf.clear()
        while got < n:
            r = self.sock.recv_into(view[got:])
            if r == 0:
                self.closed = True
                raise WebSocketError("connection closed by the server")
            got += r
        return bytes(out_b)

    def _frame(self) -> tuple[bool, int, bytes]:
        b0, b1 = self._exact(2)
        if b0 & 0x70:
            raise WebSocketError("a frame with reserved bits set (no extension was agreed)")
        n = b1 & 0x7F
        if n == 126:
            n = struct.unpack("!H", self._exact(2))[0]
        elif n == 127:
            n = struct.unpack("!Q", self._exact(8))[0]
        if b1 & 0x80:
            raise WebSocketError("a masked frame from the server")
        return bool(b0 & 0x80), b0 & 0x0F, self._exact(n)

    def recv(self, timeout: float | None = None) -> str | bytes:
        """The next message; TimeoutError when none starts within ``timeout`` [s] (None: wait)."""
        if self.closed:
            raise WebSocketError("connection closed")
        if not self._buf:
            self.sock.settimeout(timeout)
            try:
                self._fill()
            except TimeoutError:
                raise TimeoutError("no message") from None
            finally:
                self.sock.settimeout(self.timeout_s)
        parts: list[bytes] = []
        opcode = None
        while True:
            fin, op, data = self._frame()
            if op == OP_PING:
                self._send(OP_PONG, data)
                continue
            if op == OP_PONG:
                continue
            if op == OP_CLOSE:
                self._shutdown(data[:2])  # echo the server's status code
                raise WebSocketError(f"closed by the server: {data[2:].decode(errors='replace')!r}")
            if op != OP_CONT:
                if opcode is not None:
                    raise WebSocketError("a new message inside a fragmented one")
                opcode = op
            elif opcode is None:
                raise WebSocketError("a continuation frame without a message")
            parts.append(data)
            if fin:
                break
        payload = parts[0] if len(parts) == 1 else b"".join(parts)
        if opcode == OP_TEXT:
            return payload.decode("utf-8")
        if opcode == OP_BINARY:
            return payload
        raise WebSocketError(f"unknown opcode {opcode}")

    # --- writing --------------------------------------------------------------------------------
    def _send(self, opcode: int, data: bytes) -> None:
        self.sock.sendall(frame(opcode, data, os.urandom(4)))

    def send(self, message: str | bytes) -> None:
        """One text (``str``) or binary (``bytes``) message."""
        if isinstance(message, str):
            self._send(OP_TEXT, message.encode("utf-8"))
        else:
            self._send(OP_BINARY, bytes(message))

    def _shutdown(self, payload: bytes) -> None:
        """Send a close frame with ``payload`` unless the connection is known closed (best effort), then
        close the socket."""
        if not self.closed:
            try:
                self._send(OP_CLOSE, payload)
            except OSError:
                pass
        self.closed = True
        self.sock.close()

    def close(self) -> None:
        """The closing handshake (best effort), then the socket."""
        self._shutdown(struct.pack("!H", 1000))
