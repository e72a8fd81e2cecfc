"""The one error type users see: its message names the problem and the fix."""


class DualPoseError(Exception):
    pass
