"""Per-sensor timing pieces used by core/ticks.py: dropped packets from sequence numbers, stale events."""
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


@dataclass
class StaleEvent:
    sensor: int
    time: float
    stale: bool  # True: went stale; False: data is back
    gap: float  # seconds since its previous sample
