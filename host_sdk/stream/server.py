"""A QTM RT protocol server (version 1.25) that existing Qualisys clients read unchanged.

    server = RTServer(RigParameters(labels, rate_hz=120), host="127.0.0.1", port=22223)
    server.start()
    for fs in capture.framesets():
        server.publish(StreamFrame(fs.strobe.seq, t_us, xyz))    # never blocks the capture
    server.end()                                                # streaming clients get NoMoreData
    server.close()                                              # sends what is queued, then hangs up

TCP only, on the address given (127.0.0.1 unless told otherwise): no UDP, no broadcast, no
discovery responder. Every client has a reader thread (its commands, answered in order) and
a writer thread fed by a bounded queue of frames: a client that reads slower than the rig
captures loses its oldest queued frames, counted per client (``stats()``, with the frames
still queued when it hangs up), and never holds up ``publish`` or another client.

Commands (case-insensitive): ``Version 1.25``, ``QTMVersion``, ``ByteOrder``, ``GetParameters
All|General|3D|Skeleton[:global]``, ``StreamFrames AllFrames|Frequency:N|FrequencyDivisor:N <components>``,
``StreamFrames Stop``, ``GetCurrentFrame <components>``; components 3D, 3DRes, 3DNoLabels,
3DNoLabelsRes, Skeleton, Skeleton:global. Anything else is answered with an Error packet saying what this server does.
"""

from __future__ import annotations

import collections
import errno
import logging
import socket
import threading
import time
from dataclasses import dataclass

from .errors import StreamError
from .packets import (COMPONENT_NAMES, Component, PacketReader, PacketType, StreamFrame, data_packet,
                      no_more_data_packet, text_packet)
from .params import PROTOCOL_VERSION, RigParameters, parameters_xml

__all__ = ["RTServer", "DEFAULT_PORT", "parse_address"]

log = logging.getLogger(__name__)

# QTM's little-endian RT port; QTM's base port 22222 speaks the version 1.0 protocol.
DEFAULT_PORT = 22223
DEFAULT_QUEUE = 256  # frames per client: ~2 s at 120 Hz before a stalled client starts losing frames
SERVER_NAME = "mocap-rig"
SEND_BUFFER = 32 * 1024  # bytes: ~60 frames of 39 markers in the kernel per client


def parse_address(text: str, default_port: int = DEFAULT_PORT) -> tuple[str, int]:
    """'HOST:PORT', 'HOST' or ':PORT' -> (host, port); StreamError with what to give otherwise."""
    host, sep, port_s = text.rpartition(":")
    if not sep:
        host, port_s = text, str(default_port)
    host = host.strip("[]") or "127.0.0.1"
    try:
        port = int(port_s)
    except ValueError:
        raise StreamError(f"--serve {text!r}: the port {port_s!r} is not a number; give HOST:PORT, "
                          "e.g. 127.0.0.1:22223") from None
    if not 0 <= port <= 65535:
        raise StreamError(f"--serve {text!r}: port {port} is outside 0..65535; give HOST:PORT, e.g. 127.0.0.1:22223")
    return host, port


@dataclass
class _Stream:
    components: tuple[Component, ...]
    divisor: int


class _Client:
    def __init__(self, server: "RTServer", sock: socket.socket, addr, queue_frames: int):
        self.server = server
        self.sock = sock
        self.addr = f"{addr[0]}:{addr[1]}"
        self.stream: _Stream | None = None
        self.queue: collections.deque = collections.deque()
        self.queue_frames = queue_frames
        self.cond = threading.Condition()
        self.send_lock = threading.Lock()
        self.sent = 0
        self.dropped = 0
        self.closed = False
        self._drain = False
        self.reader = threading.Thread(target=self._read, name=f"rt-read {self.addr}", daemon=True)
        self.writer = threading.Thread(target=self._write, name=f"rt-write {self.addr}", daemon=True)

    def start(self) -> None:
        self.reader.start()
        self.writer.start()

    # -- to the client
    def send(self, data: bytes) -> bool:
        try:
            with self.send_lock:
                self.sock.sendall(data)
            return True
        except OSError as exc:
            self._hang_up(f"send failed: {exc}")
            return False

    def offer(self, frame: StreamFrame) -> None:
        """The capture's thread: queue a frame, or lose the oldest queued one when full. Never blocks."""
        s = self.stream
        if s is None or self.closed or frame.frame % s.divisor:
            return
        with self.cond:
            if len(self.queue) >= self.queue_frames:
                self.queue.popleft()
                self.dropped += 1
            self.queue.append((frame, s.components))
            self.cond.notify()

    def offer_end(self) -> None:
        if self.stream is None or self.closed:
            return
        with self.cond:
            self.queue.append((None, None))
            self.cond.notify()

    def _write(self) -> None:
        while True:
            with self.cond:
                while not self.queue and not self.closed and not self._drain:
                    self.cond.wait(0.5)
                if self.closed or (self._drain and not self.queue):
                    return
                frame, comps = self.queue.popleft()
            data = no_more_data_packet() if frame is None else data_packet(frame, comps)
            if not self.send(data):
                with self.cond:
                    self.dropped += frame is not None  # cut off mid-send
                return
            self.sent += frame is not None

    def flush_and_close(self, timeout_s: float) -> None:
        with self.cond:
            self._drain = True
            self.cond.notify()
        self.writer.join(timeout_s)
        self._hang_up(None)
        self.writer.join(5.0)  # a send cut off by the hang-up counts its frame lost before stats() is read

    def _hang_up(self, why: str | None) -> None:
        with self.cond:
            if self.closed:
                return
            self.closed = True
            self.dropped += sum(f is not None for f, _ in self.queue)  # never delivered: lost as well
            self.queue.clear()
            self.cond.notify_all()
        if why:
            log.info("stream client %s: %s", self.addr, why)
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sock.close()
        self.server._gone(self)

    # -- from the client
    def _read(self) -> None:
        reader = PacketReader()
        self.send(text_packet(PacketType.COMMAND, "QTM RT Interface connected"))
        while not self.closed:
            try:
                data = self.sock.recv(4096)
            except OSError as exc:
                self._hang_up(f"receive failed: {exc}")
                return
            if not data:
                self._hang_up("disconnected")
                return
            try:
                packets = reader.feed(data)
            except StreamError as exc:
                log.warning("stream client %s: %s; hanging up", self.addr, exc)
                self.send(text_packet(PacketType.ERROR, str(exc)))
                self._hang_up(None)
                return
            for kind, body in packets:
                if kind != PacketType.COMMAND:
                    self.send(text_packet(PacketType.ERROR, f"packet type {kind} is not a command; send Command "
                                                            "packets (type 1)"))
                    continue
                self._command(body.rstrip(b"\0").decode("utf-8", "replace").strip())

    def _error(self, text: str) -> None:
        self.send(text_packet(PacketType.ERROR, text))

    def _command(self, line: str) -> None:
        words = line.split()
        if not words:
            return self._error("empty command")
        cmd, args = words[0].lower(), words[1:]
        log.debug("stream client %s: %s", self.addr, line)
        if cmd == "version":
            if not args:
                return self.send(text_packet(PacketType.COMMAND, f"Version is {PROTOCOL_VERSION}"))
            if args[0] != PROTOCOL_VERSION:
                return self._error(f"Version {args[0]} not supported: this server speaks version {PROTOCOL_VERSION}")
            return self.send(text_packet(PacketType.COMMAND, f"Version set to {PROTOCOL_VERSION}"))
        if cmd == "qtmversion":
            return self.send(text_packet(PacketType.COMMAND, f"QTM Version is {SERVER_NAME}"))
        if cmd == "byteorder":
            return self.send(text_packet(PacketType.COMMAND, "Byte order is little endian"))
        if cmd == "getparameters":
            try:
                xml = parameters_xml(args, self.server.parameters)
            except StreamError as exc:
                return self._error(str(exc))
            return self.send(text_packet(PacketType.XML, xml))
        if cmd == "streamframes":
            return self._stream_frames(args)
        if cmd == "getcurrentframe":
            comps = self._components(args)
            if comps is None:
                return None
            last = self.server.last_frame
            return self.send(no_more_data_packet() if last is None else data_packet(last, comps))
        return self._error(f"Command not supported: {words[0]}; this server answers Version, QTMVersion, ByteOrder, "
                           "GetParameters, StreamFrames and GetCurrentFrame")

    def _components(self, words: list[str]) -> tuple[Component, ...] | None:
        if not words:
            self._error("no component named; give 3D, 3DRes, 3DNoLabels, 3DNoLabelsRes, Skeleton or Skeleton:global")
            return None
        bad = [w for w in words if w.lower() not in COMPONENT_NAMES]
        if bad:
            self._error(f"component {' '.join(bad)} not supported; this rig streams 3D, 3DRes, 3DNoLabels, "
                        "3DNoLabelsRes, Skeleton and Skeleton:global")
            return None
        return tuple(COMPONENT_NAMES[w.lower()] for w in words)

    def _stream_frames(self, args: list[str]) -> None:
        if args and args[0].lower() == "stop":
            self.stream = None
            with self.cond:
                self.queue.clear()
            return None
        if not args:
            return self._error("StreamFrames needs a rate (AllFrames, Frequency:N, FrequencyDivisor:N) and components")
        rate, rest = args[0].lower(), args[1:]
        if rest and rest[0].lower().startswith("udp"):
            return self._error("StreamFrames over UDP is not supported: this server streams on the TCP connection "
                               "only; leave out the UDP option")
        divisor = self._divisor(rate)
        if divisor is None:
            return None
        comps = self._components(rest)
        if comps is None:
            return None
        if self.server.ended:
            return self.send(no_more_data_packet())
        self.stream = _Stream(comps, divisor)
        if self.server.last_frame is None:
            # As QTM does while no measurement runs: NoMoreData now, frames once the capture starts.
            self.send(no_more_data_packet())
        return None

    def _divisor(self, rate: str) -> int | None:
        if rate == "allframes":
            return 1
        kind, _, n = rate.partition(":")
        try:
            value = float(n)
        except ValueError:
            value = float("nan")
        if kind in ("frequency", "frequencydivisor") and value > 0:
            if kind == "frequencydivisor":
                return max(1, round(value))
            return max(1, round(self.server.parameters.rate_hz / value))
        self._error(f"StreamFrames rate {rate!r} not understood; give AllFrames, Frequency:N or FrequencyDivisor:N")
        return None


class RTServer:
    """The QTM RT server of one rig. parameters: what GetParameters reports (labels, rate).
    host, port: where to listen (port 0: any free port; ``address`` says which). queue_frames:
    frames held per client before its oldest are lost."""

    def __init__(self, parameters: RigParameters, host: str = "127.0.0.1", port: int = DEFAULT_PORT, *,
                 queue_frames: int = DEFAULT_QUEUE):
        self.parameters = parameters
        self.host, self.port = host, port
        self.queue_frames = max(1, int(queue_frames))
        self.last_frame: StreamFrame | None = None
        self.ended = False
        self.published = 0
        self._clients: list[_Client] = []
        self._past: list[_Client] = []
        self._lock = threading.Lock()
        self._sock: socket.socket | None = None
        self._accept: threading.Thread | None = None
        self._closing = False

    @property
    def address(self) -> tuple[str, int]:
        if self._sock is None:
            raise StreamError("the stream server is not started")
        return self._sock.getsockname()[:2]

    def start(self) -> "RTServer":
        try:
            infos = socket.getaddrinfo(self.host, self.port, type=socket.SOCK_STREAM)
        except socket.gaierror as exc:
            raise StreamError(f"cannot serve on {self.host}:{self.port}: {exc.strerror}; give an address of "
                              "this host, e.g. 127.0.0.1:22223") from None
        family, _, _, _, sockaddr = infos[0]
        sock = socket.socket(family, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind(sockaddr)
            sock.listen(8)
        except OSError as exc:
            sock.close()
            if exc.errno == errno.EADDRINUSE:
                raise StreamError(f"cannot serve on {self.host}:{self.port}: the port is in use (QTM or another "
                                  "mocap-rig live?); stop that or give another port") from None
            if exc.errno == errno.EADDRNOTAVAIL:
                raise StreamError(f"cannot serve on {self.host}:{self.port}: no interface of this host has that "
                                  "address; give 127.0.0.1 or one of this host's addresses") from None
            raise StreamError(f"cannot serve on {self.host}:{self.port}: {exc.strerror}") from None
        sock.settimeout(0.2)
        self._sock = sock
        self._accept = threading.Thread(target=self._accept_loop, name="rt-accept", daemon=True)
        self._accept.start()
        log.info("QTM RT server (protocol %s) on %s:%d", PROTOCOL_VERSION, *self.address)
        return self

    def _accept_loop(self) -> None:
        while not self._closing:
            try:
                conn, addr = self._sock.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            # The queue, not the kernel, holds a slow client's backlog: a send buffer left to grow
            # (to 4 MB on Linux) would hide thousands of frames of latency behind it.
            conn.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER)
            client = _Client(self, conn, addr, self.queue_frames)
            with self._lock:
                if self._closing:
                    conn.close()
                    return
                self._clients.append(client)
            log.info("stream client %s connected", client.addr)
            client.start()

    def _gone(self, client: _Client) -> None:
        with self._lock:
            if client in self._clients:
                self._clients.remove(client)
                self._past.append(client)  # its figures are read when asked: a cut-off send still counts
        if client.dropped:
            log.warning("stream client %s lost %d frames (it read slower than the rig captures)", client.addr,
                        client.dropped)

    def publish(self, frame: StreamFrame) -> None:
        """Hand one frame to every streaming client's queue; returns at once."""
        self.last_frame = frame
        self.published += 1
        with self._lock:
            clients = list(self._clients)
        for c in clients:
            c.offer(frame)

    def streaming_clients(self) -> int:
        """Clients connected now that have asked for frames (StreamFrames)."""
        with self._lock:
            return sum(c.stream is not None and not c.closed for c in self._clients)

    def end(self) -> None:
        """The capture ended: streaming clients get a NoMoreData packet after their last frame."""
        self.ended = True
        with self._lock:
            clients = list(self._clients)
        for c in clients:
            c.offer_end()

    @staticmethod
    def _client_stats(c: _Client) -> dict:
        return {"client": c.addr, "sent": c.sent, "dropped": c.dropped, "connected": not c.closed}

    def stats(self) -> dict:
        """frames published, and per client (connected now or before) frames sent and lost."""
        with self._lock:
            clients = [self._client_stats(c) for c in self._past + self._clients]
        return {"published": self.published, "clients": clients}

    def close(self, flush_s: float = 2.0) -> None:
        """Stop accepting, send each client what is queued (up to flush_s in all), hang up."""
        self._closing = True
        if self._sock is not None:
            self._sock.close()
        if self._accept is not None:
            self._accept.join(1.0)
        with self._lock:
            clients = list(self._clients)
        until = time.monotonic() + flush_s
        for c in clients:
            c.flush_and_close(max(0.0, until - time.monotonic()))

    def __enter__(self) -> "RTServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()
