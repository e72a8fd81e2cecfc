"""Reader threads: one per serial port, bytes -> parser -> Packets on a queue.Queue.

A reader never touches bpy. It survives an unplugged port: on a SerialException or OSError
it reports "lost", closes the port, tries to open the same path every ``retry`` s (a
/dev/serial/by-id/... link, or a symlink the replayer keeps pointing at its current pty)
and reports "reconnected" when it opens again. Permission errors are fatal (the fix is a
group membership, not a retry). A port that delivers no valid frame for ``no_frame_after``
s gets one "no_frames" event saying why: silence (power, port) or bytes that do not parse
(baud rate, or another protocol, named when the bytes parse as one).
"""
import threading
import time

import serial

from . import protocols
from .devices import ports
from .protocols import Packet, PortEvent

SNIFF_BYTES = 4096


class PortReader:
    """``sensors``: the sensor index for one-sensor-per-port protocols, or a dict
    {hub sensor id: sensor index} for hub protocols (ids not in it are ignored)."""

    def __init__(self, path, protocol, sensors, out, baud=None, retry=0.25, no_frame_after=2.0,
                 port=None, open_port=ports.open_port):
        self.path = path
        self.protocol = protocols.get(protocol) if isinstance(protocol, str) else protocol
        self.sensors = sensors
        self.out = out
        self.baud = baud or self.protocol.baud
        self.retry = retry
        self.no_frame_after = no_frame_after
        self._open_port = open_port
        self._port = port  # already opened by the caller (errors surface before threads start)
        self._stop = threading.Event()
        self._thread = None
        self.connected = False
        self.frames = self.bad_bytes = self.bytes = 0

    @property
    def indices(self):
        return tuple(self.sensors.values()) if isinstance(self.sensors, dict) else (self.sensors,)

    def start(self):
        self._thread = threading.Thread(target=self._run, name=f"dualpose-read-{self.path}", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout=2.0):
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def _event(self, kind, message):
        self.out.put(PortEvent(self.path, kind, message, time.monotonic(), self.indices))

    def _run(self):
        port, first = self._port, True
        self._port = None
        while not self._stop.is_set():
            if port is None:
                try:
                    port = self._open_port(self.path, self.baud)
                except ports.DeviceError as exc:
                    if "permission denied" in str(exc):
                        self._event("error", str(exc))
                        return
                    self._stop.wait(self.retry)
                    continue
                if not first:
                    self._event("reconnected", f"{self.path} is back")
            if first:
                self._event("connected", f"{self.path} open ({self.protocol.name}, {self.baud} baud)")
            first = False
            self.connected = True
            try:
                self._read(port)
            except (serial.SerialException, OSError) as exc:
                self._event("lost", f"lost {self.path} ({exc.__class__.__name__}: {exc}); "
                                    f"retrying every {self.retry:g} s")
            finally:
                self.connected = False
                try:
                    port.close()
                except (serial.SerialException, OSError):
                    pass
                port = None

    def _read(self, port):
        parser = self.protocol.parser()
        convert, out, hub = self.protocol.convert, self.out, isinstance(self.sensors, dict)
        opened, warned, sniff = time.monotonic(), False, bytearray()
        got_frame = False
        while not self._stop.is_set():
            data = port.read(port.in_waiting or 1)
            now = time.monotonic()
            if data:
                self.bytes += len(data)
                if not got_frame and len(sniff) < SNIFF_BYTES:
                    sniff += data
                for sample in parser.feed(data):
                    sid, raw = convert(sample)
                    s = self.sensors.get(sid) if hub else self.sensors
                    if s is not None:
                        out.put(Packet(s, raw, now))
                got_frame = got_frame or parser.frames > 0
                self.frames, self.bad_bytes = parser.frames, parser.bad_bytes
            if not got_frame and not warned and now - opened > self.no_frame_after:
                warned = True
                self._event("no_frames", no_frame_message(self.path, self.protocol, self.baud, sniff,
                                                          self.no_frame_after))


def no_frame_message(path, protocol, baud, data, seconds=2.0):
    """Why a port gave no valid frame: silence, or bytes of the wrong baud or protocol."""
    if not data:
        return (f"no data from {path} in {seconds:g} s: is the sensor powered and streaming, and is this "
                f"its port? ({ports.LIST_HINT})")
    other = protocols.sniff(data, exclude=protocol.name)
    if other:
        return (f"{path} sends valid {other[0]} frames, not {protocol.name}: use --protocol {other[0]} "
                "(or set Protocol in the Live panel)")
    return (f"{len(data)} bytes from {path} in {seconds:g} s but no valid {protocol.name} frame: likely a wrong baud "
            f"rate ({baud} now; WitMotion ships at 9600 or 115200, BNO08x RVC uses 115200) or a wrong "
            "protocol (--protocol)")
