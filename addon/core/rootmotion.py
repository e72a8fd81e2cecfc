"""Live root motion (issue 12): per tick, the fused pelvis position, no bpy.

Mode "world" moves the root (model/translation.RootTracker); "in_place" keeps today's
walk-on-the-spot. A predictor may expose ``root_out = (contact [31, 2], velocity [31, 3])``
for its last push (a checkpoint with the root heads); otherwise, and with pose-only
checkpoints or the direct predictor, the fallback plants the lower foot (velocity zero).
``reset`` puts the root back on the origin; a calibration does the same. In world mode the
shown pose's planted feet are held where they landed (model/root/footlock.py).
"""
from ...model.base import stillness
from ...model.root import footlock, translation

MODES = ("world", "in_place")


class RootMotion:
    def __init__(self, mode="world", origin=(0.0, 0.0)):
        self.tracker = translation.RootTracker(origin)
        self.lock = footlock.FootLock()
        self.live = footlock.LiveRoot(self.tracker, self.lock)   # the heads' usual tick, traced
        self.mode = "world"
        self.set_mode(mode)
        self.source = None   # "heads" or "fallback", once a frame was fused
        self.rest = stillness.Stillness()   # every sensor at rest: the velocity is zero (ZUPT)

    def observe(self, frame):
        """Each tick's IMU frame [N, 15], shown or not: the at-rest detector's input."""
        self.rest.observe(frame)

    def set_mode(self, mode):
        if mode not in MODES:
            raise ValueError(f"root motion must be one of {MODES}, not {mode!r}")
        self.mode = mode

    def reset(self, origin=None):
        self.tracker.reset(origin)
        self.lock.reset()

    def step(self, local, predictor=None, frames=1):
        """local [J, 3, 3] the frame's canonical local rotations -> (pelvis position [3] in
        canonical metres, floor z = 0, or None in place; the local rotations to show, with the
        planted feet locked in world mode). frames: frames since the last step (the feet span
        them already; the velocity term is scaled to them)."""
        if self.mode != "world":
            return None, local
        out = getattr(predictor, "root_out", None)
        velocity = None if out is None else (out[1][0].new_zeros(3) if self.rest.still else out[1][0])
        if out is not None and self.tracker.position is not None:
            self.source = "heads"
            return self.live.step(local, out[0][0], velocity, translation.foot_weight(self.source), frames)
        pose = local.double()
        feet = translation.feet_relative(pose)
        if out is not None:
            contact = out[0][0]
            self.source = "heads"
        else:
            contact, velocity = translation.fallback(pose, feet)
            self.source = "fallback"
        root = self.tracker.step(feet, contact, velocity, pose[0], translation.foot_weight(self.source), frames)
        if not footlock.needed(self.source):
            return root, local
        return root, self.lock.step(pose, root, contact).to(local.dtype)


def describe(predictor):
    """Which estimate live root motion uses with this predictor, in words."""
    model = getattr(predictor, "model", None)
    if model is not None and getattr(model, "has_root", False) and hasattr(predictor, "root_out"):
        return "root motion: the network's contact and velocity heads"
    return "root motion: fallback (the lower foot of the shown pose is planted, velocity zero)"
