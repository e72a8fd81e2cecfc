"""BNO08x UART-RVC (robot vacuum cleaner mode): incremental parser and encoder.

Frame: 19 bytes at 115200 baud, 100 Hz::

    0-1   0xAA 0xAA      header
    2     index          uint8, +1 per frame (wraps)
    3-8   yaw, pitch, roll   int16 LE, 0.01 deg
    9-14  ax, ay, az     int16 LE, mg (accelerometer with gravity: specific force)
    15-17 MI, MR, reserved
    18    checksum       sum(bytes 2..17) & 0xFF

Axes: yaw about z, pitch about y, roll about x, applied as R = Rz(yaw) Ry(pitch) Rx(roll)
(the same ZYX order as WitMotion), so the w-first quaternion is sensor to world.
"""
import struct
from dataclasses import dataclass

from ....model.base.constants import G
from .framing import BAD, FrameParser
from .witmotion import euler_zyx_to_quat, quat_to_euler_zyx

HEADER = b"\xaa\xaa"
FRAME_LEN = 19
_BODY = struct.Struct("<B6h3B")


@dataclass
class RvcSample:
    """index uint8; ypr = (yaw, pitch, roll) deg; acc in g; quat w first from ypr."""
    index: int
    ypr: tuple
    acc: tuple
    quat: tuple

    @property
    def acc_ms2(self):
        return tuple(a * G for a in self.acc)


def _i16(v):
    return max(-32768, min(32767, int(round(v))))


def encode_frame(index, ypr_deg, acc_g, spare=(0, 0, 0), checksum_ok=True):
    """One 19-byte frame. ``spare`` fills MI, MR and the reserved byte."""
    body = _BODY.pack(index & 0xFF, *(_i16(a * 100) for a in ypr_deg),
                      *(_i16(a * 1000) for a in acc_g), *spare)
    s = sum(body) & 0xFF
    return HEADER + body + bytes((s if checksum_ok else (s + 1) & 0xFF,))


def encode_sample(index, quat, acc_g=(0.0, 0.0, 1.0), **kw):
    roll, pitch, yaw = quat_to_euler_zyx(quat)
    return encode_frame(index, (yaw, pitch, roll), acc_g, **kw)


class RvcParser(FrameParser):
    """Incremental parser; ``feed(data)`` returns RvcSamples and never raises.

    Counters: frames, bad_frames (checksum wrong), bad_bytes (dropped while resyncing).
    """

    SYNC = HEADER
    MIN_LEN = FRAME_LEN

    def _decode(self, buf, i):
        if sum(buf[i + 2:i + 18]) & 0xFF != buf[i + 18]:
            return BAD
        v = _BODY.unpack_from(buf, i + 2)
        yaw, pitch, roll = (a / 100.0 for a in v[1:4])
        return FRAME_LEN, RvcSample(index=v[0], ypr=(yaw, pitch, roll),
                                    acc=tuple(a / 1000.0 for a in v[4:7]),
                                    quat=euler_zyx_to_quat(roll, pitch, yaw))
