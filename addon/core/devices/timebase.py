"""Per-sensor timing: one 60 Hz clock, dropped packets, stale sensors.

Pure logic: every call takes explicit host times in seconds (e.g. time.monotonic()), so
tests drive it without sleeping. Typical use from a reader thread::

    tb = Timebase(n_sensors=6)
    tb.push(sensor, sample, arrival=time.monotonic(), device_us=s.t_us, seq=s.seq)
    for frame in tb.poll(time.monotonic()): ...
    for event in tb.take_events(time.monotonic()): ...
"""
from dataclasses import dataclass


class SequenceTracker:
    """Counts packets lost between sequence numbers that wrap at 2**bits."""

    def __init__(self, bits=16):
        self.mod = 1 << bits
        self.last = None
        self.dropped = self.duplicates = self.resets = 0

    def update(self, seq):
        """Returns how many packets were lost just before this one."""
        last, self.last = self.last, seq % self.mod
        if last is None:
            return 0
        delta = (self.last - last) % self.mod
        if delta == 0:
            self.duplicates += 1
            return 0
        if delta > self.mod // 2:  # far behind: the device restarted, not half a wrap lost
            self.resets += 1
            return 0
        self.dropped += delta - 1
        return delta - 1


class DeviceClock:
    """Maps a wrapping device microsecond counter onto host seconds.

    offset = min(host - device) is the least-latency estimate; it may creep up by at most
    ``max_drift`` s/s so a device clock slower than the host's does not lag forever.
    """

    def __init__(self, bits=32, max_drift=200e-6):
        self.mod = 1 << bits
        self.max_drift = max_drift
        self._last_raw = None
        self._wraps = 0
        self._offset = None
        self._last_host = None

    def to_host(self, device_us, arrival):
        if self._last_raw is not None and device_us < self._last_raw - self.mod // 2:
            self._wraps += 1
        self._last_raw = device_us
        device = (device_us + self._wraps * self.mod) * 1e-6
        est = arrival - device
        if self._offset is None:
            self._offset = est
        else:
            creep = self.max_drift * max(0.0, arrival - self._last_host)
            self._offset = min(self._offset + creep, est)
        self._last_host = arrival
        return device + self._offset


@dataclass
class Frame:
    """One tick of the common clock: per-sensor latest sample at or before ``time``
    (None before a sensor's first sample) and whether each sensor is stale."""
    index: int
    time: float
    samples: list
    stale: tuple


@dataclass
class StaleEvent:
    sensor: int
    time: float
    stale: bool  # True: went stale; False: data is back
    gap: float  # seconds since its previous sample


class Timebase:
    def __init__(self, n_sensors, rate=60.0, stale_after=0.1, seq_bits=16, max_backlog=60):
        self.n = n_sensors
        self.rate = rate
        self.stale_after = stale_after
        self.max_backlog = max_backlog
        self.seq = [SequenceTracker(seq_bits) for _ in range(n_sensors)]
        self.clocks = [DeviceClock() for _ in range(n_sensors)]
        self._queue = [[] for _ in range(n_sensors)]  # (aligned time, sample), time order
        self._held = [None] * n_sensors
        self._last_arrival = [None] * n_sensors
        self._stale = [False] * n_sensors
        self._events = []
        self._t0 = None
        self._next = 0
        self.skipped_frames = 0

    @property
    def dropped(self):
        return [s.dropped for s in self.seq]

    def push(self, sensor, sample, arrival, device_us=None, seq=None):
        """Records one sample; returns packets lost before it (0 without seq)."""
        lost = self.seq[sensor].update(seq) if seq is not None else 0
        t = arrival if device_us is None else self.clocks[sensor].to_host(device_us, arrival)
        q = self._queue[sensor]
        if q and t < q[-1][0]:
            t = q[-1][0]  # keep time order if the clock estimate stepped back
        q.append((t, sample))
        prev = self._last_arrival[sensor]
        if self._stale[sensor]:
            self._stale[sensor] = False
            self._events.append(StaleEvent(sensor, arrival, False, arrival - prev))
        self._last_arrival[sensor] = arrival
        if self._t0 is None:
            self._t0 = t
        return lost

    def take_events(self, now):
        """Stale / recovered events since the last call, checking staleness at ``now``."""
        for s in range(self.n):
            last = self._last_arrival[s]
            if last is not None and not self._stale[s] and now - last > self.stale_after:
                self._stale[s] = True
                self._events.append(StaleEvent(s, now, True, now - last))
        events, self._events = self._events, []
        return events

    def is_stale(self, sensor, now):
        last = self._last_arrival[sensor]
        return last is None or now - last > self.stale_after

    def poll(self, now):
        """Frames for every tick t0 + k/rate <= now not yet returned (a long stall skips
        ahead, keeping at most ``max_backlog`` frames)."""
        if self._t0 is None:
            return []
        last = int((now - self._t0) * self.rate + 1e-9)
        if last - self._next >= self.max_backlog:
            self.skipped_frames += last - self.max_backlog + 1 - self._next
            self._next = last - self.max_backlog + 1
        frames = []
        while self._next <= last:
            t = self._t0 + self._next / self.rate
            for s in range(self.n):
                q = self._queue[s]
                k = 0
                while k < len(q) and q[k][0] <= t + 1e-9:
                    k += 1
                if k:
                    self._held[s] = q[k - 1][1]
                    del q[:k]
            stale = tuple(self.is_stale(s, t) for s in range(self.n))
            frames.append(Frame(self._next, t, list(self._held), stale))
            self._next += 1
        return frames
