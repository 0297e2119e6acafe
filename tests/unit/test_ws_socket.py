"""tools/ws_socket.py, the benchmark's RFC 6455 client, against the ``websockets`` library's server:
the handshake (accept key, subprotocol), text and binary messages of every length encoding, fragmented
messages, a server's ping answered, a server's close, a timeout with nothing sent."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Iterator

import pytest
from websockets.asyncio.server import ServerConnection, serve

from tools.ws_socket import SocketWebSocket, WebSocketError, accept_key, frame

SIZES = (0, 5, 125, 126, 65535, 65536, 700_000)


def test_accept_key_is_rfc_6455s_example() -> None:
    assert accept_key("dGhlIHNhbXBsZSBub25jZQ==") == "s3pPLMBiTxaQ9kYGzzhZRbK+xOo="  # RFC 6455 section 1.3


def test_client_frames_are_masked_and_unmask_to_the_data() -> None:
    f = frame(0x2, b"abcdef", mask=b"\x01\x02\x03\x04")
    assert f[0] == 0x82 and f[1] == 0x80 | 6 and f[2:6] == b"\x01\x02\x03\x04"
    assert bytes(b ^ f[2 + i % 4] for i, b in enumerate(f[6:])) == b"abcdef"
    assert frame(0x1, b"x" * 300)[1:4] == bytes([126]) + (300).to_bytes(2, "big")


async def _handler(ws: ServerConnection) -> None:
    async for msg in ws:
        if msg == "sizes":
            for n in SIZES:
                await ws.send(bytes(i % 251 for i in range(n)) if n < 1000 else bytes(n))
        elif msg == "fragments":
            await ws.send(["one ", "two ", "three"])
        elif msg == "ping":
            pong = await ws.ping(b"hi")
            await asyncio.wait_for(pong, 10.0)
            await ws.send("pong received")
        elif msg == "close":
            await ws.close(1001, "going away")
        else:
            await ws.send(msg)  # echo


@pytest.fixture()
def server() -> Iterator[str]:
    loop = asyncio.new_event_loop()
    ready = threading.Event()
    stop: list[asyncio.Future[None]] = []
    port: list[int] = []

    async def main() -> None:
        async with serve(_handler, "127.0.0.1", 0, max_size=None, subprotocols=["b.v1", "a.v1"]) as srv:
            port.append(srv.sockets[0].getsockname()[1])
            stop.append(loop.create_future())
            ready.set()
            await stop[0]

    t = threading.Thread(target=loop.run_until_complete, args=(main(),), daemon=True)
    t.start()
    assert ready.wait(30.0)
    yield f"ws://127.0.0.1:{port[0]}/"
    loop.call_soon_threadsafe(stop[0].set_result, None)
    t.join(30.0)


def test_messages_of_every_length_both_ways(server: str) -> None:
    ws = SocketWebSocket(server, ["a.v1"], timeout_s=30.0)
    assert ws.subprotocol == "a.v1"
    ws.send("héllo")
    assert ws.recv(30.0) == "héllo"
    ws.send(b"\x00\xff" * 40_000)  # a masked 80 kB binary message
    assert ws.recv(30.0) == b"\x00\xff" * 40_000
    ws.send("sizes")
    for n in SIZES:
        got = ws.recv(30.0)
        assert isinstance(got, bytes) and len(got) == n
        assert got == (bytes(i % 251 for i in range(n)) if n < 1000 else bytes(n))
    ws.close()


def test_fragments_pings_timeouts_and_a_servers_close(server: str) -> None:
    ws = SocketWebSocket(server, ["c.v1", "b.v1"], timeout_s=30.0)
    assert ws.subprotocol == "b.v1"
    with pytest.raises(TimeoutError):
        ws.recv(0.05)
    ws.send("fragments")
    assert ws.recv(30.0) == "one two three"
    ws.send("ping")
    assert ws.recv(30.0) == "pong received"  # the server's ping was answered
    ws.send("close")
    with pytest.raises(WebSocketError, match="going away"):
        ws.recv(30.0)
    assert ws.closed


def test_a_subprotocol_the_server_does_not_speak_is_refused(server: str) -> None:
    with pytest.raises(WebSocketError):
        SocketWebSocket(server, ["c.v1"], timeout_s=30.0)
    with pytest.raises(ValueError, match="ws://"):
        SocketWebSocket("wss://127.0.0.1:1/", timeout_s=1.0)
