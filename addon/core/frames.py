"""The model's input frame [N, 15] per 60 Hz tick, from each sensor's latest calibrated sample.

Per sensor, as synthesis makes them (model/synthesis/imu.py): the virtual sensor's world rotation R_MB
(9, row-major), free acceleration in the world (m/s², gravity removed) and angular velocity
in the virtual sensor frame (rad/s): from the gyro where there is one, else from the change
of orientation since the previous tick (a backward difference: a central one, like
synthesis, would cost a frame of latency).
"""
import math

import torch

from ...model.base.constants import RATE, G
from ...model.base.rotations import axis_angle_from_matrix, quat_to_matrix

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
    def __init__(self, calibration, rate=RATE):
        self.calibration = calibration
        self.dt = 1.0 / rate
        self.prev = None  # R_MB of the previous tick, for gyro-less sensors

    def reset(self):
        self.prev = None

    def build(self, samples):
        """samples: one RawSample per sensor (held ones repeat) -> (frame [N, 15], R_MB [N, 3, 3])."""
        cal = self.calibration
        quat = torch.tensor([s.quat for s in samples], dtype=torch.float32)
        acc = torch.tensor([s.acc for s in samples], dtype=torch.float32)
        has_gyro = [s.gyro is not None for s in samples]
        r_is = quat_to_matrix(quat)
        rot = cal.orientation(r_is)
        free = cal.free_acc(r_is, acc)
        if all(has_gyro):
            omega = cal.body_gyro(torch.tensor([s.gyro for s in samples], dtype=torch.float32))
        else:
            omega = self._from_orientation(rot)
            if any(has_gyro):
                gyro = torch.tensor([s.gyro or (0.0, 0.0, 0.0) for s in samples], dtype=torch.float32)
                omega = torch.where(torch.tensor(has_gyro)[:, None], cal.body_gyro(gyro), omega)
        self.prev = rot
        return torch.cat((rot.reshape(-1, 9), free, omega), -1), rot

    def _from_orientation(self, rot):
        if self.prev is None:
            return torch.zeros(rot.shape[0], 3, dtype=rot.dtype)
        return axis_angle_from_matrix(self.prev.transpose(-1, -2) @ rot) / self.dt
