"""The network's cost per message: a websocket round on the server's stack against a bare one.

A co-play worker spends a large part of its CPU on its event loop (``benchmarks/load.py``'s
``net`` column): the websockets in and out. This measures how much of that is the web stack
(uvicorn's websocket protocol, the ASGI calls, Starlette's ``WebSocket``) and how much any
asyncio server pays on this machine (the system calls, the event loop's wake-ups). Two
servers, each in a process of its own on 127.0.0.1, answer the same client:

- ``stack``: FastAPI and uvicorn with ``herding serve``'s websocket settings (its websocket
  implementation, no per-message compression) and its listening socket
  (``server.run.bind``), one websocket route (without the server's own middleware);
- ``bare``: an ``asyncio.Protocol`` with just enough of RFC 6455 for this client (the
  handshake, masked single-frame text messages under 126 bytes, the close).

Each round the client sends one text message (a pointer input's size) and waits for both
answers: a 300-byte binary message (a scene frame's size) and a short text one (a status).
The figures are the server process's CPU time per round, µs, and a round's time, ms, for
each server in turn, ``--repeat`` times (the machine's speed moves: compare the two within a
repeat). The client waits for each answer, so every round is a wake-up of its own: a loaded
worker, whose wake-ups carry many sessions' messages, pays less per message than this.

    .venv/bin/python benchmarks/ws_floor.py                 # 5,000 rounds, 3 repeats
    .venv/bin/python benchmarks/ws_floor.py --rounds 20000 --repeat 5
    .venv/bin/python benchmarks/ws_floor.py --nagle         # and the old listening socket
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import hashlib
import os
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import uvicorn
from fastapi import FastAPI, WebSocket, WebSocketDisconnect
from websockets.sync.client import connect

from server.run import WS_DEFLATE, bind

SERVERS = ("stack", "bare", "stack-nagle")
FRAME = b"x" * 300
"""The binary answer: a scene frame's size, bytes."""
STATUS = b'{"type":"status","state":"running","trial":1,"of":3,"inside":2,"frame":100}'
"""The text answer: a (short) status."""
INPUT = '{"type":"pointer","x":0.125,"y":-0.25,"t":1234.5}'
"""The client's message: a pointer input."""
NAGLE_ROUNDS = 100
"""Rounds of ``--nagle``'s server (each waits for a delayed acknowledgement)."""
ANSWER_WAIT_S = 10.0
"""How long the client waits for an answer before it gives up, s."""
_GUID = b"258EAFA5-E914-47DA-95CA-C5AB0DC85B11"


def _cpu_s(pid: int) -> float:
    """User + system CPU time of a process, s."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class _Bare(asyncio.Protocol):
    """The bare server's connection: the handshake, then each text frame answered."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.open = False
        self.transport: asyncio.Transport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        """Keep the transport."""
        assert isinstance(transport, asyncio.Transport)
        self.transport = transport

    def data_received(self, data: bytes) -> None:
        """The request's head (answered with 101), then frames."""
        assert self.transport is not None
        self.buf += data
        if not self.open:
            end = self.buf.find(b"\r\n\r\n")
            if end < 0:
                return
            lines = bytes(self.buf[:end]).decode("latin-1").split("\r\n")
            del self.buf[:end + 4]
            key = next(v.strip() for k, _, v in (line.partition(":") for line in lines[1:])
                       if k.strip().lower() == "sec-websocket-key")
            accept = base64.b64encode(hashlib.sha1(key.encode() + _GUID).digest()).decode()
            self.transport.write(b"HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\n"
                                 b"Connection: Upgrade\r\nSec-WebSocket-Accept: "
                                 + accept.encode() + b"\r\n\r\n")
            self.open = True
        while len(self.buf) >= 6:
            opcode, size = self.buf[0] & 0x0F, self.buf[1] & 0x7F
            if size >= 126 or opcode != 1:  # only small text frames come; a close ends it
                self.transport.close()
                return
            if len(self.buf) < 6 + size:
                return
            mask, payload = bytes(self.buf[2:6]), bytes(self.buf[6:6 + size])
            del self.buf[:6 + size]
            key = int.from_bytes((mask * (size // 4 + 1))[:size], "little")
            (int.from_bytes(payload, "little") ^ key).to_bytes(size, "little").decode()
            self.transport.write(struct.pack("!BBH", 0x82, 126, len(FRAME)) + FRAME)
            self.transport.write(bytes([0x81, len(STATUS)]) + STATUS)


async def _serve_bare() -> None:
    server = await asyncio.get_running_loop().create_server(_Bare, "127.0.0.1", 0)
    print(server.sockets[0].getsockname()[1], flush=True)
    await server.serve_forever()


def _serve_stack(nagle: bool = False) -> None:
    """The stack's server; nagle: on a listening socket made with the protocol number left
    0, as ``server.run.bind`` made it before 6f07a55 (asyncio then leaves Nagle's algorithm
    on for the connections it accepts)."""
    app = FastAPI()

    @app.websocket("/ws")
    async def answer(ws: WebSocket) -> None:
        await ws.accept()
        try:
            while True:
                await ws.receive_text()
                await ws.send_bytes(FRAME)
                await ws.send_text(STATUS.decode())
        except WebSocketDisconnect:
            pass

    if nagle:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.bind(("127.0.0.1", 0))
        sock.listen()
    else:
        sock = bind("127.0.0.1", 0)
    print(sock.getsockname()[1], flush=True)
    config = uvicorn.Config(app, log_level="warning", ws_per_message_deflate=WS_DEFLATE)
    uvicorn.Server(config).run(sockets=[sock])


def measure(kind: str, rounds: int) -> tuple[float, float]:
    """Server CPU per round of ``kind``'s server, µs, and the time a round takes, ms."""
    proc = subprocess.Popen([sys.executable, __file__, "--serve", kind],
                            stdout=subprocess.PIPE, text=True,
                            cwd=Path(__file__).resolve().parents[1])
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline().strip()
        if not line.isdigit():
            raise RuntimeError(f"the {kind} server did not start")
        port = int(line)
        for _ in range(100):  # until it listens
            try:  # no keepalive pings: the bare server answers text frames only
                ws = connect(f"ws://127.0.0.1:{port}/ws", compression=None, open_timeout=5,
                             ping_interval=None)
                break
            except OSError:
                time.sleep(0.1)
        else:
            raise RuntimeError(f"the {kind} server did not start")
        with ws:
            for _ in range(200):  # warm
                ws.send(INPUT)
                ws.recv(ANSWER_WAIT_S)
                ws.recv(ANSWER_WAIT_S)
            cpu0, wall0 = _cpu_s(proc.pid), time.perf_counter()
            for _ in range(rounds):
                ws.send(INPUT)
                if ws.recv(ANSWER_WAIT_S) != FRAME or ws.recv(ANSWER_WAIT_S) != STATUS.decode():
                    raise RuntimeError(f"the {kind} server answered something else")
            return ((_cpu_s(proc.pid) - cpu0) / rounds * 1e6,
                    (time.perf_counter() - wall0) / rounds * 1e3)
    finally:
        proc.kill()
        proc.wait()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=5000,
                    help="rounds per measurement (default 5000)")
    ap.add_argument("--repeat", type=int, default=3,
                    help="measurements of each server, in turn (default 3)")
    ap.add_argument("--nagle", action="store_true",
                    help="also time the stack on a listening socket made as server.run.bind "
                         "made it before 6f07a55 (Nagle's algorithm left on; 100 rounds)")
    ap.add_argument("--serve", choices=SERVERS, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.serve == "bare":
        asyncio.run(_serve_bare())
        return 0
    if args.serve in ("stack", "stack-nagle"):
        _serve_stack(nagle=args.serve == "stack-nagle")
        return 0
    if not 100 <= args.rounds <= 1_000_000 or not 1 <= args.repeat <= 20:
        ap.error("rounds must be 100..1000000 and repeat 1..20")
    print(f"{'repeat':>6} {'stack µs':>9} {'bare µs':>8} {'stack − bare':>12} "
          f"{'stack ms':>9} {'bare ms':>8}")
    for i in range(args.repeat):
        (stack, stack_ms), (bare, bare_ms) = (measure("stack", args.rounds),
                                              measure("bare", args.rounds))
        print(f"{i + 1:>6} {stack:9.0f} {bare:8.0f} {stack - bare:12.0f} {stack_ms:9.3f} "
              f"{bare_ms:8.3f}", flush=True)
    if args.nagle:
        cpu, ms = measure("stack-nagle", NAGLE_ROUNDS)
        print(f"the stack on a socket with Nagle's algorithm on (as before 6f07a55): "
              f"{cpu:.0f} µs, {ms:.3f} ms a round ({NAGLE_ROUNDS} rounds)")
    print("µs: server CPU per round (one text in; a 300-byte binary and a short text out); "
          "ms: a round's time, the client's send to its second answer; stack: FastAPI and "
          "uvicorn with herding serve's websocket settings and listening socket; bare: an "
          "asyncio protocol with a minimal framer (the floor any asyncio server pays here).")
    return 0


if __name__ == "__main__":
    sys.exit(main())
