"""The DualPose hub format: many IMUs on one serial line, binary or CSV.

Binary frame (little-endian; 41 bytes, or 53 with gyro)::

    0-1    0xD5 0x50     sync
    2      version       1
    3      sensor id     uint8
    4-5    seq           uint16, +1 per frame of this sensor (wraps)
    6-9    t_us          uint32, device clock in microseconds (wraps)
    10-25  qw qx qy qz   4 x float32, unit quaternion, sensor to world
    26-37  ax ay az      3 x float32, m/s^2, specific force in the sensor frame (+g up at rest)
    38     flags         bit 0: gyro present; other bits 0
    39-50  gx gy gz      3 x float32, rad/s, sensor frame (only if flags bit 0)
    last 2 crc           CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) of bytes 2..end-2, LE

float32 over int16 because a microcontroller already holds floats and the line has room:
53 bytes x 6 sensors x 60 Hz = 19 kB/s, which fits 230400 baud (or any USB CDC link).

CSV line (for hobby sketches)::

    id,seq,t_us,qw,qx,qy,qz,ax,ay,az[,gx,gy,gz]*XX\\n

Same fields and units; XX is two hex digits, the XOR of every character before '*'
(as in NMEA). '\\r\\n' is accepted; blank lines and lines starting with '#' are ignored.
"""
import binascii
import math
import struct
from dataclasses import dataclass

from .framing import BAD, WAIT, FrameParser

SYNC = b"\xd5\x50"
VERSION = 1
FLAG_GYRO = 0x01
_HEAD = struct.Struct("<BBHI4f3fB")  # version .. flags
_GYRO = struct.Struct("<3f")
_CRC = struct.Struct("<H")
LEN_NO_GYRO = 2 + _HEAD.size + 2
LEN_GYRO = LEN_NO_GYRO + _GYRO.size
MAX_CSV_LINE = 256


@dataclass
class HubSample:
    """quat w first (sensor to world); acc m/s^2 specific force; gyro rad/s or None."""
    sensor_id: int
    seq: int
    t_us: int
    quat: tuple
    acc: tuple
    gyro: tuple = None


def crc16_ccitt_false(data, crc=0xFFFF):
    """CRC-16/CCITT-FALSE: binascii's CRC-CCITT (poly 0x1021, no reflection) started at 0xFFFF."""
    return binascii.crc_hqx(data, crc)


def _finite(values):
    return all(math.isfinite(v) for v in values)


# --- binary ----------------------------------------------------------------------------------

def encode_binary(s, checksum_ok=True):
    flags = FLAG_GYRO if s.gyro is not None else 0
    body = _HEAD.pack(VERSION, s.sensor_id & 0xFF, s.seq & 0xFFFF, s.t_us & 0xFFFFFFFF,
                      *s.quat, *s.acc, flags)
    if s.gyro is not None:
        body += _GYRO.pack(*s.gyro)
    crc = crc16_ccitt_false(body) ^ (0 if checksum_ok else 1)
    return SYNC + body + _CRC.pack(crc)


class HubBinaryParser(FrameParser):
    """Incremental parser; ``feed(data)`` returns HubSamples and never raises.

    Counters: frames, bad_frames (sync found, version/flags/CRC/values wrong), bad_bytes.
    """

    SYNC = SYNC
    MIN_LEN = LEN_NO_GYRO

    def _decode(self, buf, i):
        flags = buf[i + 2 + _HEAD.size - 1]
        if buf[i + 2] != VERSION or flags & ~FLAG_GYRO:
            return BAD
        size = LEN_GYRO if flags else LEN_NO_GYRO
        if len(buf) - i < size:
            return WAIT
        end = i + size - 2
        if crc16_ccitt_false(buf[i + 2:end]) != _CRC.unpack_from(buf, end)[0]:
            return BAD
        v = _HEAD.unpack_from(buf, i + 2)
        gyro = _GYRO.unpack_from(buf, i + 2 + _HEAD.size) if flags else None
        if not _finite(v[4:11] + (gyro or ())):
            return BAD
        return size, HubSample(v[1], v[2], v[3], v[4:8], v[8:11], gyro)


# --- CSV -------------------------------------------------------------------------------------

def _xor(text):
    x = 0
    for ch in text.encode("ascii"):
        x ^= ch
    return x


def encode_csv(s, digits=6, checksum_ok=True):
    fields = [str(s.sensor_id & 0xFF), str(s.seq & 0xFFFF), str(s.t_us & 0xFFFFFFFF)]
    fields += [f"{v:.{digits}f}" for v in tuple(s.quat) + tuple(s.acc) + tuple(s.gyro or ())]
    text = ",".join(fields)
    return f"{text}*{_xor(text) ^ (0 if checksum_ok else 1):02X}\n".encode("ascii")


def parse_csv_line(line):
    """One line (bytes, without the newline) -> HubSample, or None if it is not valid."""
    try:
        text = line.decode("ascii").rstrip("\r")
        body, star, check = text.rpartition("*")
        if not star or len(check) != 2 or int(check, 16) != _xor(body):
            return None
        f = body.split(",")
        if len(f) not in (10, 13):
            return None
        sid, seq, t_us = int(f[0]), int(f[1]), int(f[2])
        vals = tuple(float(x) for x in f[3:])
    except ValueError:  # UnicodeDecodeError is a ValueError too
        return None
    if not (0 <= sid <= 0xFF and 0 <= seq <= 0xFFFF and 0 <= t_us <= 0xFFFFFFFF and _finite(vals)):
        return None
    return HubSample(sid, seq, t_us, vals[0:4], vals[4:7], vals[7:10] if len(vals) == 10 else None)


class HubCsvParser:
    """Incremental line parser; ``feed(data)`` returns HubSamples and never raises.

    Counters: frames, bad_frames (bad lines), bad_bytes (bytes in bad or overlong lines).
    """

    def __init__(self):
        self._buf = bytearray()
        self._skipping = False  # inside an overlong line: drop until the next newline
        self.frames = self.bad_frames = self.bad_bytes = 0

    def feed(self, data):
        buf = self._buf
        buf += data
        out = []
        start = 0
        while True:
            nl = buf.find(b"\n", start)
            if nl < 0:
                break
            line = bytes(buf[start:nl])
            start = nl + 1
            if self._skipping:
                self._skipping = False
                self.bad_bytes += len(line) + 1
                continue
            stripped = line.strip()
            if not stripped or stripped.startswith(b"#"):
                continue
            sample = parse_csv_line(line) if len(line) <= MAX_CSV_LINE else None
            if sample is None:
                self.bad_frames += 1
                self.bad_bytes += len(line) + 1
            else:
                out.append(sample)
                self.frames += 1
        del buf[:start]
        if len(buf) > MAX_CSV_LINE:  # no newline in sight: garbage, drop it
            self.bad_bytes += len(buf)
            if not self._skipping:
                self.bad_frames += 1
            self._skipping = True
            del buf[:]
        return out
