"""A device emulator: streams a take in a real protocol, at real rate, over pseudo-terminals.

Each port is an ``os.openpty()`` pair: the emulator writes the master end, a reader opens
the slave path (``serial.Serial(emu.paths[0], 115200)``) as if it were a USB adapter.

Input frames: a list of frames, each a list with one entry per sensor, either a dict
``{"quat": (w, x, y, z), "acc": (ax, ay, az), "gyro": (gx, gy, gz)}`` or a tuple
``(quat, acc, gyro)``: quat sensor to world, acc specific force in m/s^2 (sensor frame),
gyro rad/s (sensor frame) or None.

Faults, each a probability per sensor sample unless said otherwise:

- ``garbage_rate``: 1..16 random bytes before the sample (CSV: a random line ending in a
  newline, since line noise without one would also ruin the next, good line);
- ``drop_rate``: the sample is not sent (its sequence number is still used up);
- ``bad_checksum_rate``: the checksum is wrong (WitMotion: that of the quaternion packet,
  which closes the group, so the whole sample is lost);
- ``split_rate``: probability per write that it is split at random points into up to four
  writes, 1 ms apart;
- ``stray_sync``: the spare fields carry sync bytes (WitMotion temperature 0x5555, RVC
  MI/MR/reserved 0xAA); hub frames contain 0xD5 0x50 in floats and timestamps naturally;
- ``unplug_after`` seconds: all ports go away (master and slave closed, readers see EOF or
  an error). A pty path cannot be recreated, so after ``replug_delay`` seconds new ptys are
  made, ``paths`` is updated and ``on_replug(new_paths)`` is called from the thread; frames
  due meanwhile are lost. Happens once.

Commands from the host: on a WitMotion port, the yaw-zero command (``witmotion.YAW_ZERO_COMMAND``)
makes the sensor's current heading zero from its next sample on, as a WT901 does: every later
orientation is turned about world Z by minus the yaw it had then.

``hold_seconds`` repeats the first frame that long before the take (for a T-pose
calibration); ``loop`` repeats the take until ``stop()``. ``sent[port]`` logs
``(sensor, frame_index, status)`` with status "ok", "dropped", "bad" or "unplugged".
"""
import math
import os
import random
import threading
import time
import tty

from ....model.base.constants import RATE, G
from . import bno08x_rvc, hub, witmotion

PROTOCOLS = ("hub-binary", "hub-csv", "witmotion", "rvc")
_DEG = 57.29577951308232
_CALSW, _CALSW_YAW_ZERO = 0x01, 0x0004   # WitMotion's calibration register and its "Z angle to 0"


def _norm(entry):
    if isinstance(entry, dict):
        q, a, g = entry["quat"], entry.get("acc", (0.0, 0.0, G)), entry.get("gyro")
    else:
        q, a, g = (tuple(entry) + (None, None))[:3]
        a = (0.0, 0.0, G) if a is None else a
    return tuple(q), tuple(a), None if g is None else tuple(g)


def _open_pty():
    master, slave = os.openpty()
    tty.setraw(slave)
    # Non-blocking: with no reader the pty buffer fills; a real UART loses those bytes too.
    os.set_blocking(master, False)
    return master, slave, os.ttyname(slave)


class Emulator:
    def __init__(self, frames, protocol="hub-binary", per_sensor_ports=False, rate=RATE,
                 hold_seconds=0.0, loop=False, garbage_rate=0.0, drop_rate=0.0,
                 bad_checksum_rate=0.0, split_rate=0.0, stray_sync=False, unplug_after=None,
                 replug_delay=0.5, on_replug=None, seed=0):
        if protocol not in PROTOCOLS:
            raise ValueError(f"protocol must be one of {PROTOCOLS}, not {protocol!r}")
        self.frames = [[_norm(e) for e in f] for f in frames]
        self.n_sensors = len(self.frames[0]) if self.frames else 0
        if not per_sensor_ports and protocol in ("witmotion", "rvc") and self.n_sensors > 1:
            raise ValueError(f"{protocol} has no sensor id; use per_sensor_ports=True")
        self.protocol = protocol
        self.per_sensor = per_sensor_ports
        self.rate = rate
        self.hold = int(round(hold_seconds * rate))
        self.loop = loop
        self.garbage_rate, self.drop_rate = garbage_rate, drop_rate
        self.bad_checksum_rate, self.split_rate = bad_checksum_rate, split_rate
        self.stray_sync = stray_sync
        self.unplug_after, self.replug_delay, self.on_replug = unplug_after, replug_delay, on_replug
        self.rng = random.Random(seed)
        n_ports = self.n_sensors if per_sensor_ports else 1
        self.n_ports = n_ports
        self.sent = [[] for _ in range(n_ports)]
        self.overflow_bytes = 0
        self.finished = threading.Event()
        self._stop = threading.Event()
        self._ptys = []
        self._seq = [0] * self.n_sensors
        self._heading = [None] * self.n_sensors   # per sensor: the yaw-zero turn (w-first quaternion)
        self._heard = [b""] * n_ports              # host -> device bytes not yet understood
        self._thread = None

    # --- life cycle ---
    @property
    def paths(self):
        return [p[2] for p in self._ptys]

    def open(self):
        """Creates the ptys (so a reader can open them before streaming starts)."""
        if not self._ptys:
            self._ptys = [_open_pty() for _ in range(self.n_ports)]
        return self.paths

    def start(self):
        self.open()
        self._thread = threading.Thread(target=self._run, name="dualpose-emulator", daemon=True)
        self._thread.start()
        return self.paths

    def stop(self):
        self._stop.set()
        if self._thread is not None and self._thread.is_alive():   # a signal may come between Thread() and start()
            self._thread.join(timeout=5)
        self._close()

    def wait(self, timeout=None):
        """Waits for a non-looping take to finish; True if it did."""
        return self.finished.wait(timeout)

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()

    def _close(self):
        for master, slave, _ in self._ptys:
            for fd in (master, slave):
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._ptys = []

    # --- streaming ---
    def _schedule(self):
        take = [self.frames[0]] * self.hold + self.frames if self.frames else []
        while True:
            yield from enumerate(take)
            if not self.loop or not take:
                return

    def _run(self):
        start = time.monotonic()
        unplugged_until = None
        for k, (index, frame) in enumerate(self._schedule()):
            at = k / self.rate   # the schedule's own time: (start + at) - start can round below `at`
            if self._stop.wait(max(0.0, start + at - time.monotonic())):
                return
            if self.unplug_after is not None and unplugged_until is None and at >= self.unplug_after:
                self._close()
                unplugged_until = at + self.replug_delay
            if unplugged_until is not None and not self._ptys:
                if at < unplugged_until:
                    self._skip(frame, index)
                    continue
                self.open()
                if self.on_replug is not None:
                    self.on_replug(self.paths)
            t_us = int(k * 1e6 / self.rate)
            for port in range(self.n_ports):
                sensors = [port] if self.per_sensor else range(self.n_sensors)
                if self.protocol == "witmotion" and self._yaw_zero_heard(port):
                    for s in sensors:
                        self._heading[s] = _yaw_turn(frame[s][0], self._heading[s])
                data = b"".join(self._encode(s, frame[s], index, t_us, port) for s in sensors)
                self._write(port, data)
        self.finished.set()

    def _skip(self, frame, index):
        for s in range(self.n_sensors):
            self._seq[s] += 1
            self.sent[s if self.per_sensor else 0].append((s, index, "unplugged"))

    def _encode(self, s, entry, index, t_us, port):
        rng = self.rng
        seq = self._seq[s]
        self._seq[s] += 1
        out = b""
        if rng.random() < self.garbage_rate:
            junk = bytes(rng.randrange(256) for _ in range(rng.randint(1, 16)))
            out += junk + b"\n" if self.protocol == "hub-csv" else junk
        if rng.random() < self.drop_rate:
            self.sent[port].append((s, index, "dropped"))
            return out
        ok = rng.random() >= self.bad_checksum_rate
        self.sent[port].append((s, index, "ok" if ok else "bad"))
        q, acc, gyro = entry
        if self._heading[s] is not None:
            q = _qmul(self._heading[s], q)
        if self.protocol in ("hub-binary", "hub-csv"):
            sample = hub.HubSample(s, seq & 0xFFFF, t_us & 0xFFFFFFFF, q, acc, gyro)
            enc = hub.encode_binary if self.protocol == "hub-binary" else hub.encode_csv
            return out + enc(sample, checksum_ok=ok)
        acc_g = tuple(a / G for a in acc)
        if self.protocol == "rvc":
            spare = (0xAA, 0xAA, 0xAA) if self.stray_sync else (0, 0, 0)
            return out + bno08x_rvc.encode_sample(seq, q, acc_g, spare=spare, checksum_ok=ok)
        gyro_dps = tuple(g * _DEG for g in gyro) if gyro is not None else (0.0, 0.0, 0.0)
        temp = 0x5555 / 100.0 if self.stray_sync else 25.0
        return out + witmotion.encode_sample(q, acc_g, gyro_dps, temperature_c=temp, checksum_ok=ok)

    def _yaw_zero_heard(self, port):
        """True once the host has written the yaw-zero command to ``port`` since the last call."""
        try:
            self._heard[port] += os.read(self._ptys[port][0], 256)
        except (BlockingIOError, OSError, IndexError):
            return False
        # As the device reads them (WT901 manual), not from our own constant: a register write is
        # FF AA, register, value (int16 LE); register 0x01 (CALSW) set to 4 zeroes the Z angle.
        found, heard = False, self._heard[port]
        while (i := heard.find(b"\xff\xaa")) >= 0 and len(heard) >= i + 5:
            found = found or (heard[i + 2] == _CALSW and heard[i + 3] | heard[i + 4] << 8 == _CALSW_YAW_ZERO)
            heard = heard[i + 5:]
        self._heard[port] = heard[-4:] if heard.find(b"\xff\xaa") < 0 else heard
        return found

    def _write(self, port, data):
        if not data or port >= len(self._ptys):
            return
        master = self._ptys[port][0]
        pieces = [data]
        if len(data) > 1 and self.rng.random() < self.split_rate:
            cuts = sorted(self.rng.sample(range(1, len(data)), min(3, len(data) - 1)))
            pieces = [data[a:b] for a, b in zip([0] + cuts, cuts + [len(data)], strict=True)]
        for i, piece in enumerate(pieces):
            if i:
                time.sleep(0.001)
            while piece:
                try:
                    piece = piece[os.write(master, piece):]
                except OSError:  # buffer full (nobody reading) or port closed
                    self.overflow_bytes += len(piece)
                    break


def _qmul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def _yaw_turn(q, before=None):
    """The turn about world Z that takes the heading of ``q`` (as already turned by ``before``) to zero."""
    if before is not None:
        q = _qmul(before, q)
    yaw = math.radians(witmotion.quat_to_euler_zyx(q)[2])
    turn = (math.cos(-yaw / 2), 0.0, 0.0, math.sin(-yaw / 2))
    return turn if before is None else _qmul(turn, before)
