"""A zero-velocity update (ZUPT, as inertial navigation does it): while every sensor reads a
body at rest, the root does not move, whatever the velocity head says.

Found: on a clip of one standing pose held for 10 s the regressed velocity walked the root
1.07 m (bake --range) though the IMU read exactly nothing. At rest every sensor's gravity-free
acceleration and angular rate stay small for a while; a walk never has that (the shanks turn at
rad/s, the pelvis bobs at m/s^2), so a rest of HOLD frames on all sensors zeroes the velocity."""
import torch

from .dataset import ACC, GYRO

REST_ACC, REST_GYRO = 0.5, 0.3   # m/s^2 (gravity-free, a calibration's residual tilt included), rad/s
HOLD = 30              # frames at 60 Hz (0.5 s) every sensor must be at rest


def at_rest(imu):
    """imu [..., N, 15] -> [...] bool: every sensor's acceleration and angular rate below the bounds."""
    acc = imu[..., ACC].norm(dim=-1).amax(-1)
    gyro = imu[..., GYRO].norm(dim=-1).amax(-1)
    return (acc < REST_ACC) & (gyro < REST_GYRO)


def still_windows(windows, hold=HOLD):
    """windows [W, S, N, 15] -> [W] bool: the last ``hold`` frames of each window all at rest."""
    return at_rest(windows[:, -hold:]).all(-1)


def zero_at_rest(windows, velocity):
    """velocity [W, 3] of windows [W, S, N, 15], zero where the window ends at rest."""
    return torch.where(still_windows(windows)[:, None], torch.zeros_like(velocity), velocity)


class Stillness:
    """The live tick's detector: ``observe`` each frame [N, 15]; ``still`` once HOLD in a row rest."""

    def __init__(self, hold=HOLD):
        self.hold, self.run = hold, 0

    def reset(self):
        self.run = 0

    def observe(self, frame):
        # squared magnitudes against squared bounds: a few small ops on the worker's tick
        sq = frame[:, ACC.start:GYRO.stop].reshape(-1, 2, 3).square().sum(-1)
        rest = bool(((sq[:, 0] < REST_ACC * REST_ACC) & (sq[:, 1] < REST_GYRO * REST_GYRO)).all())
        self.run = self.run + 1 if rest else 0

    @property
    def still(self):
        return self.run >= self.hold
