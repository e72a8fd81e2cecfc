"""The model's input frame [N, 15] per 60 Hz tick, from each sensor's latest calibrated sample.

Per sensor, as synthesis makes them (model/synthesis/imu.py): the virtual sensor's world rotation R_MB
(9, row-major), free acceleration in the world (m/s², gravity removed) and angular velocity
in the virtual sensor frame (rad/s): from the gyro where there is one, else from the change
of orientation since the previous tick (a backward difference: a central one, like
synthesis, would cost a frame of latency).
"""
import math

import torch

from ...model.base import mat9
from ...model.base.constants import RATE, G
from ...model.base.rotations import axis_angle_from_matrix

# Plausible ranges per quantity, above any supported sensor's full scale (WitMotion: 16 g and
# 2000 deg/s per axis). A value finite on the wire but beyond these (1e39 as text, 3e38 in binary)
# would overflow float32 and turn the pose into NaN.
QUAT_NORM = (0.5, 1.5)        # a unit quaternion, with room for int16 rounding
ACC_MAX = 64 * G              # m/s^2, |specific force|
GYRO_MAX = math.radians(4000)  # rad/s, |angular rate|


def finite_sample(raw):
    """True when every number of a RawSample is finite and in range: a unit quaternion, |a| and
    |omega| within ACC_MAX and GYRO_MAX. Anything else is dropped (and counted) before it can
    reach a frame; the tick's gap filling holds the sensor's last good sample."""
    if len(raw.quat) != 4 or len(raw.acc) != 3 or (raw.gyro is not None and len(raw.gyro) != 3):
        return False
    values = tuple(raw.quat) + tuple(raw.acc) + tuple(raw.gyro or ())
    if not all(math.isfinite(v) and abs(v) < 1e6 for v in values):
        return False

    def norm(v):
        return math.sqrt(sum(c * c for c in v))
    return (QUAT_NORM[0] <= norm(raw.quat) <= QUAT_NORM[1] and norm(raw.acc) <= ACC_MAX
            and (raw.gyro is None or norm(raw.gyro) <= GYRO_MAX))


class FrameBuilder:
    """Per tick, on Python floats (six sensors' few 3x3 products cost more in torch dispatch than
    in arithmetic), then one tensor: R_MB = H R_IS M, a = H (R_IS a_S - g up), omega = Mᵀ omega_S."""

    def __init__(self, calibration, rate=RATE):
        self.dt = 1.0 / rate
        self.prev = None  # R_MB [N, 3, 3] of the previous tick, for gyro-less sensors
        # Per sensor, as 9-tuples made once: H, M and Mᵀ (the gyro's turn into the body frame).
        self._heading = [tuple(m.reshape(9).tolist()) for m in calibration.heading]
        self._mount = [tuple(m.reshape(9).tolist()) for m in calibration.mount]
        self._mount_t = [mat9.t(m) for m in self._mount]

    def reset(self):
        self.prev = None

    def build(self, samples):
        """samples: one RawSample per sensor (held ones repeat) -> (frame [N, 15], R_MB [N, 3, 3])."""
        rows, has_gyro = [], []
        for s, h, m, mt in zip(samples, self._heading, self._mount, self._mount_t, strict=True):
            r_is = mat9.from_quat(s.quat)
            ax, ay, az = mat9.vec(r_is, s.acc)
            free = mat9.vec(h, (ax, ay, az - G))
            omega = mat9.vec(mt, s.gyro) if s.gyro is not None else (0.0, 0.0, 0.0)
            rows.append(mat9.mul(mat9.mul(h, r_is), m) + free + omega)
            has_gyro.append(s.gyro is not None)
        frame = torch.tensor(rows, dtype=torch.float32)
        rot = frame[:, :9].reshape(-1, 3, 3)
        if not all(has_gyro):   # the change of orientation since the previous tick, where there is no gyro
            from_rot = self._from_orientation(rot)
            keep = torch.tensor(has_gyro)[:, None]
            frame[:, 12:] = torch.where(keep, frame[:, 12:], from_rot)
        self.prev = rot.clone()
        return frame, rot

    def _from_orientation(self, rot):
        if self.prev is None:
            return torch.zeros(rot.shape[0], 3, dtype=rot.dtype)
        return axis_angle_from_matrix(self.prev.transpose(-1, -2) @ rot) / self.dt
