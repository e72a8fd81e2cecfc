"""Grouping per-sensor samples into 60 Hz ticks, each as soon as it is complete.

A tick takes one sample from every live sensor, first in first out, at the sensors' own
pace. A grid on the host clock (the Timebase this replaced) either waits for the tick
time (latency) or, with samples stamped on arrival, splits jittery ones across ticks
(one used twice, the next never); FIFO uses every sample once, in order. Then:

- a sensor faster than the tick rate (BNO08x RVC sends 100 Hz) is decimated at ingest by
  its measured rate: of a 100 Hz stream 3 samples in 5 are kept, evenly, bursts or not;
- a sensor whose sample is missing (a lost packet) is held: ``deadline`` s after the tick's
  first sample arrived the tick goes with that sensor's previous sample, flagged as a gap;
- at the start, a sensor that has not sent yet is waited for up to ``stale_after`` (its first
  sample may come later than the deadline; going without it would pair it a frame off);
- a sensor left a sample ahead of the others for ``realign_after`` ticks in a row (its
  sample came just after a gap's deadline) skips its oldest sample to pair up again;
- a sensor with no sample for ``stale_after`` s is stale: held, and no longer waited for;
- a backlog over ``max_queue`` (the main thread stalled) drops the oldest samples.

Pure logic with explicit times (seconds, time.monotonic()), so tests need no sleeping.
"""
from collections import deque
from dataclasses import dataclass
from itertools import takewhile

from ...model.base.constants import RATE
from .devices.timebase import SequenceTracker, StaleEvent

RATE_WINDOW = 1.0  # s over which a sensor's rate is measured
RATE_SPAN = 0.1  # s of complete samples before a rate is measured


@dataclass
class Tick:
    index: int
    time: float  # latest arrival among the samples used
    complete: float  # when it could go: its last needed arrival, or its deadline
    samples: list  # one sample per sensor; held ones repeat (None before a first sample)
    fresh: list  # per sensor: False when held (gap-filled)


class TickAssembler:
    def __init__(self, n, rate=RATE, stale_after=0.1, deadline=0.6, realign_after=30, max_queue=8,
                 seq_bits=None):
        self.n = n
        self.period = 1.0 / rate
        self.stale_after = stale_after
        self.deadline = deadline * self.period  # in periods
        self.realign_after = realign_after
        self.max_queue = max_queue
        self.queues = [deque() for _ in range(n)]  # (arrival, sample)
        self.held = [None] * n
        self.last_arrival = [None] * n
        self.stale = [False] * n
        self.seq = [SequenceTracker(seq_bits) for _ in range(n)] if seq_bits else None
        self._seen = [deque() for _ in range(n)]  # the last RATE_WINDOW s of sample times
        self._phase = [1.0] * n  # decimation: ticks' worth of samples since the last kept one
        self._share = [1.0] * n  # measured sample interval, in ticks
        self._behind = [0] * n
        self._start = None  # the first sample's arrival
        self._events = []
        self.index = 0
        self.lost = [0] * n  # packets the device sent that never arrived (sequence gaps)
        self.resampled = [0] * n  # samples skipped by decimation (faster than the tick rate)
        self.realigned = [0] * n
        self.overflow = [0] * n  # dropped from a backlog

    def reset_sensor(self, s):
        """Forget a sensor's sequence and rate state (after its port reconnects)."""
        if self.seq:
            self.seq[s] = SequenceTracker(self.seq[s].mod.bit_length() - 1)
        self._phase[s] = self._share[s] = 1.0
        self._seen[s].clear()

    def push(self, s, sample, arrival, device_time=None):
        """Queue one sample of sensor s. device_time: the device's own clock in seconds, if any
        (better than arrival for measuring its rate)."""
        if self.seq and getattr(sample, "seq", None) is not None:
            self.lost[s] += self.seq[s].update(sample.seq)
        prev = self.last_arrival[s]
        if self._start is None:
            self._start = arrival
        if self.stale[s]:
            self.stale[s] = False
            self._events.append(StaleEvent(s, arrival, False, arrival - prev))
        self.last_arrival[s] = arrival
        if not self._keep(s, arrival if device_time is None else device_time):
            self.resampled[s] += 1
            return
        self.queues[s].append((arrival, sample))

    def _keep(self, s, t):
        share = self._measure(s, t)  # of a tick, per sample
        if share >= 0.8:
            self._phase[s] = 1.0
            return True
        self._phase[s] += share  # keep a sample each time a whole tick's worth has come
        if self._phase[s] < 1.0:
            return False
        self._phase[s] -= 1.0
        return True

    def _measure(self, s, t):
        """The sensor's sample interval in ticks, over the last RATE_WINDOW s. Read in bursts (a
        stalled host, a USB adapter's buffering), samples share an arrival time: count those
        after the window's first time and up to its last complete one, so a 60 Hz sensor still
        measures 60 Hz and a 100 Hz one 100 Hz."""
        seen = self._seen[s]
        if seen and t < seen[-1] - 1.0:  # the device clock wrapped or restarted
            seen.clear()
            self._share[s] = 1.0
        seen.append(t)
        while t - seen[0] > RATE_WINDOW:
            seen.popleft()
        # Times only grow, so the samples sharing the first or the newest time sit at the ends.
        first = seen[0]
        lead = sum(1 for _ in takewhile(lambda x: x == first, seen))
        tail = sum(1 for _ in takewhile(lambda x: x == t, reversed(seen)))
        done = len(seen) - lead - tail
        if done > 0 and seen[-tail - 1] - first >= RATE_SPAN:
            self._share[s] = (seen[-tail - 1] - first) / (done * self.period)
        return self._share[s]

    def take_events(self):
        events, self._events = self._events, []
        return events

    def _update_stale(self, now):
        for s in range(self.n):
            last = self.last_arrival[s]
            if last is not None and not self.stale[s] and not self.queues[s] and now - last > self.stale_after:
                self.stale[s] = True
                self._events.append(StaleEvent(s, now, True, now - last))

    def poll(self, now):
        """Every tick that is complete (or past its deadline) at ``now``, in order."""
        ticks = []
        while True:
            self._update_stale(now)
            heads = [q[0][0] for q in self.queues if q]
            if not heads:
                return ticks
            # At the start a sensor that has not spoken yet is waited for up to stale_after: a
            # tick without its first sample would pair every later one a frame off.
            starting = now - self._start < self.stale_after
            missing = [s for s in range(self.n) if not self.queues[s] and not self.stale[s]
                       and (self.last_arrival[s] is not None or starting)]
            first = min(heads)
            if missing:
                wait = self.deadline if all(self.last_arrival[s] is not None for s in missing) else self.stale_after
                if now - first < wait:
                    return ticks
                complete = first + wait
            else:
                complete = max(heads)
            ticks.append(self._emit(complete))

    def _emit(self, complete):
        fresh = [False] * self.n
        arrivals = []
        for s, q in enumerate(self.queues):
            if q:
                arrival, self.held[s] = q.popleft()
                fresh[s] = True
                arrivals.append(arrival)
        self._balance(fresh)
        tick = Tick(self.index, max(arrivals), complete, list(self.held), fresh)
        self.index += 1
        return tick

    def _balance(self, fresh):
        live = [s for s in range(self.n) if not self.stale[s]]
        low = min((len(self.queues[s]) for s in live), default=0)
        for s in range(self.n):
            q = self.queues[s]
            while len(q) > self.max_queue:
                q.popleft()
                self.overflow[s] += 1
            self._behind[s] = self._behind[s] + 1 if fresh[s] and len(q) > low else 0
            if self._behind[s] >= self.realign_after and q:
                q.popleft()
                self.realigned[s] += 1
                self._behind[s] = 0
