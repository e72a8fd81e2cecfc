"""Shared resync scaffold for the binary frame parsers (WitMotion, BNO08x RVC, hub binary).

A subclass sets SYNC (the header: one or two bytes) and MIN_LEN (the shortest frame, header included)
and implements ``_decode(buf, i)`` for a frame whose header starts at ``buf[i]``, with at
least MIN_LEN bytes there. It returns:

* ``(size, sample)``: a good frame of ``size`` bytes; ``sample`` is appended unless None;
* ``None`` (BAD): a bad frame (counted in bad_frames and bad_bytes); one byte is dropped,
  as the real frame may start inside this one;
* NOT_A_FRAME: not a frame after all (bad_bytes only); one byte is dropped;
* WAIT: more bytes are needed (a longer frame); parsing stops until the next feed.
"""

BAD = None
NOT_A_FRAME = (-1, None)
WAIT = (0, None)


class FrameParser:
    """Incremental parser base; ``feed(data)`` returns decoded samples and never raises.

    Counters: frames (good), bad_frames, bad_bytes (bytes dropped while resyncing).
    """

    SYNC = b"\x00"
    MIN_LEN = 1
    # Drop (and count) a tail with no header byte in it rather than keep it for the next feed.
    TRIM_TAIL = False

    def __init__(self):
        self._buf = bytearray()
        self.frames = self.bad_frames = self.bad_bytes = 0

    def __init_subclass__(cls, **kw):
        super().__init_subclass__(**kw)
        if not 1 <= len(cls.SYNC) <= 2 or cls.MIN_LEN < len(cls.SYNC):
            raise TypeError(f"{cls.__name__}: SYNC must be 1 or 2 bytes, within MIN_LEN")

    def _decode(self, buf, i):
        raise NotImplementedError

    def feed(self, data):
        buf = self._buf
        buf += data
        out = []
        sync, min_len, decode = self.SYNC, self.MIN_LEN, self._decode
        keep = len(sync) - 1  # a trailing part of a header may be kept
        first, last = sync[0], sync[-1]
        i, n = 0, len(buf)
        while n - i >= min_len:
            if buf[i] != first or buf[i + keep] != last:
                j = buf.find(sync, i + 1)  # skip garbage in one step
                j = n - keep if j < 0 else j
                self.bad_bytes += j - i
                i = j
                continue
            r = decode(buf, i)
            if r is None:
                self.bad_frames += 1
                self.bad_bytes += 1
                i += 1  # the real frame may start inside this one
                continue
            size, sample = r
            if size <= 0:
                if size == 0:
                    break  # wait for the rest
                self.bad_bytes += 1
                i += 1
                continue
            if sample is not None:
                out.append(sample)
            self.frames += 1
            i += size
        if self.TRIM_TAIL and buf.find(first, i) < 0:  # keep only what could start a frame
            self.bad_bytes += n - i
            i = n
        del buf[:i]
        return out
