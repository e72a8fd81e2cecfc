"""Live root motion (issue 12): per tick, the fused pelvis position, no bpy.

Mode "world" moves the root (model/translation.RootTracker); "in_place" keeps today's
walk-on-the-spot. A predictor may expose ``root_out = (contact [31, 2], velocity [31, 3])``
for its last push (a checkpoint with the root heads); otherwise, and with pose-only
checkpoints or the direct predictor, the fallback plants the lower foot (velocity zero).
``reset`` puts the root back on the origin; a calibration does the same.
"""
from ...model import translation

MODES = ("world", "in_place")


class RootMotion:
    def __init__(self, mode="world", origin=(0.0, 0.0)):
        self.tracker = translation.RootTracker(origin)
        self.mode = "world"
        self.set_mode(mode)
        self.source = None   # "heads" or "fallback", once a frame was fused

    def set_mode(self, mode):
        if mode not in MODES:
            raise ValueError(f"root motion must be one of {MODES}, not {mode!r}")
        self.mode = mode

    def reset(self, origin=None):
        self.tracker.reset(origin)

    def step(self, local, predictor=None, frames=1):
        """local [J, 3, 3] the shown frame's canonical local rotations -> pelvis position [3]
        (canonical metres, floor z = 0) or None in place. frames: frames since the last step
        (the feet span them already; the velocity term is scaled to them)."""
        if self.mode != "world":
            return None
        out = getattr(predictor, "root_out", None)
        local = local.double()
        feet = translation.feet_relative(local)
        if out is not None:
            contact, velocity = out[0][0], out[1][0]
            self.source = "heads"
        else:
            contact, velocity = translation.fallback(local, feet)
            self.source = "fallback"
        return self.tracker.step(feet, contact, velocity, local[0], translation.foot_weight(self.source), frames)


def describe(predictor):
    """Which estimate live root motion uses with this predictor, in words."""
    model = getattr(predictor, "model", None)
    if model is not None and getattr(model, "has_root", False) and hasattr(predictor, "root_out"):
        return "root motion: the network's contact and velocity heads"
    return "root motion: fallback (the lower foot of the shown pose is planted, velocity zero)"
