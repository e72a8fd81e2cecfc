"""WitMotion standard protocol (WT901 and similar): incremental parser and encoders.

Frame: 11 bytes, ``0x55, TYPE, 4 x int16 LE, SUM`` with SUM = (sum of bytes 0..9) & 0xFF.

Axes: the sensor frame is Z up; the quaternion (w first) rotates sensor to world, and the
angle packet holds ZYX Euler angles (roll about x, pitch about y, yaw about z) with
R = Rz(yaw) Ry(pitch) Rx(roll). The accelerometer reports specific force (+1 g up at rest).
"""
import math
import struct
from dataclasses import dataclass

from ....model.base.constants import G
from .framing import BAD, NOT_A_FRAME, FrameParser

HEADER = 0x55
FRAME_LEN = 11
ACC, GYRO, ANGLE, QUAT = 0x51, 0x52, 0x53, 0x59
YAW_ZERO_COMMAND = bytes.fromhex("FFAA010400")

ACC_SCALE = 16.0 / 32768.0  # g per LSB
GYRO_SCALE = 2000.0 / 32768.0  # deg/s per LSB
ANGLE_SCALE = 180.0 / 32768.0  # deg per LSB
QUAT_SCALE = 1.0 / 32768.0

# Angle packets, with no quaternion ever seen, before angles drive the samples (a device
# set to send no quaternions); once a quaternion is seen, quaternions close the groups.
ANGLE_ONLY_AFTER = 3

_INT4 = struct.Struct("<4h")


@dataclass
class WitSample:
    """One group of packets. quat is w first; acc in g (specific force); gyro in deg/s;
    angle is (roll, pitch, yaw) in degrees. Fields missing from the group are None,
    except quat, which is derived from angle when no quaternion packet was sent."""
    quat: tuple
    acc: tuple = None
    gyro: tuple = None
    angle: tuple = None
    temperature: float = None

    @property
    def acc_ms2(self):
        return None if self.acc is None else tuple(a * G for a in self.acc)

    @property
    def gyro_rads(self):
        return None if self.gyro is None else tuple(math.radians(g) for g in self.gyro)


# --- angle <-> quaternion (plain math, ZYX: R = Rz(yaw) Ry(pitch) Rx(roll)) -----------------

def euler_zyx_to_quat(roll, pitch, yaw):
    """Degrees in, w-first unit quaternion out (w >= 0)."""
    r, p, y = (math.radians(a) * 0.5 for a in (roll, pitch, yaw))
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    q = (cr * cp * cy + sr * sp * sy,
         sr * cp * cy - cr * sp * sy,
         cr * sp * cy + sr * cp * sy,
         cr * cp * sy - sr * sp * cy)
    return q if q[0] >= 0 else tuple(-c for c in q)


def quat_to_euler_zyx(q):
    """w-first quaternion in, (roll, pitch, yaw) degrees out."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
    w, x, y, z = w / n, x / n, y / n, z / n
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return tuple(math.degrees(a) for a in (roll, pitch, yaw))


# --- encoders (emulator and tests) ---------------------------------------------------------

def _i16(v):
    return max(-32768, min(32767, int(round(v))))


def encode_frame(ptype, values, checksum_ok=True):
    """One 11-byte frame from four raw int16 values."""
    body = bytes((HEADER, ptype)) + _INT4.pack(*(_i16(v) for v in values))
    s = sum(body) & 0xFF
    return body + bytes((s if checksum_ok else (s + 1) & 0xFF,))


def encode_acc(acc_g, temperature_c=25.0):
    return encode_frame(ACC, [a / ACC_SCALE for a in acc_g] + [temperature_c * 100])


def encode_gyro(gyro_dps, voltage_raw=0):
    return encode_frame(GYRO, [g / GYRO_SCALE for g in gyro_dps] + [voltage_raw])


def encode_angle(angle_deg, version_raw=0):
    return encode_frame(ANGLE, [a / ANGLE_SCALE for a in angle_deg] + [version_raw])


def encode_quat(q, checksum_ok=True):
    return encode_frame(QUAT, [c / QUAT_SCALE for c in q], checksum_ok)


def encode_sample(quat, acc_g=(0.0, 0.0, 1.0), gyro_dps=(0.0, 0.0, 0.0), temperature_c=25.0,
                  checksum_ok=True):
    """acc, gyro, angle then quaternion: the order a WT901 sends; the quaternion closes the
    group, and ``checksum_ok=False`` spoils its checksum."""
    return (encode_acc(acc_g, temperature_c) + encode_gyro(gyro_dps)
            + encode_angle(quat_to_euler_zyx(quat)) + encode_quat(quat, checksum_ok))


# --- parser ----------------------------------------------------------------------------------

class WitMotionParser(FrameParser):
    """Incremental parser. ``feed(data)`` returns completed WitSamples and never raises.

    A sample is emitted when a quaternion packet closes a group; a device that sends no
    quaternions (ANGLE_ONLY_AFTER angle packets, no quaternion yet) is driven by angle packets.

    Counters: frames (good), bad_frames (header and type fine, checksum wrong),
    bad_bytes (bytes dropped while resyncing), other (valid frames of types not decoded).
    """

    SYNC = bytes((HEADER,))
    MIN_LEN = FRAME_LEN
    TRIM_TAIL = True

    def __init__(self):
        super().__init__()
        self._group = {}
        self._seen_quat = False
        self._angles = 0
        self.other = 0

    def _decode(self, buf, i):
        ptype = buf[i + 1]
        if not 0x50 <= ptype <= 0x5F:
            return NOT_A_FRAME
        if sum(buf[i:i + 10]) & 0xFF != buf[i + 10]:
            return BAD
        return FRAME_LEN, self._packet(ptype, _INT4.unpack_from(buf, i + 2))

    def _packet(self, ptype, v):
        g = self._group
        if ptype == ACC:
            g["acc"] = tuple(a * ACC_SCALE for a in v[:3])
            g["temperature"] = v[3] / 100.0
        elif ptype == GYRO:
            g["gyro"] = tuple(a * GYRO_SCALE for a in v[:3])
        elif ptype == ANGLE:
            g["angle"] = tuple(a * ANGLE_SCALE for a in v[:3])
            # A device that sends no quaternions: several angle packets and never a quaternion.
            if not self._seen_quat:
                self._angles += 1
                if self._angles >= ANGLE_ONLY_AFTER:
                    return self._emit(euler_zyx_to_quat(*g["angle"]))
        elif ptype == QUAT:
            self._seen_quat = True
            return self._emit(tuple(c * QUAT_SCALE for c in v))
        else:
            self.other += 1
        return None

    def _emit(self, quat):
        g, self._group = self._group, {}
        return WitSample(quat=quat, **g)
