"""A stand-in for the network: each sensor's calibrated rotation becomes its segment's.

Orientation only (the virtual sensor's world rotation *is* its segment's canonical global
rotation, by construction of synthesis); joints with no sensor follow their parent. It has
the StreamingPredictor interface, so tests can check the whole live path exactly, and
a live session without a checkpoint still moves the avatar's sensor-bearing segments.
"""
import torch

from ..base import skeleton
from ..base.constants import FUTURE
from ..base.dataset import ROT
from ..base.retarget import to_local
from ..base.rotations import sixd_from_matrix


class DirectPredictor:
    def __init__(self, sites, future=FUTURE):
        self.driver = {skeleton.INDEX[skeleton.SITE_SEGMENT[s]]: k for k, s in enumerate(sites)}
        self.future = future
        self.frames = 1

    def reset(self):
        pass

    def append(self, frame):
        """A frame whose pose will not be shown (a backlog): nothing to keep."""

    def push(self, frame):
        """frame [N, 15] -> [1 + future, J, 6] 6D local rotations (the future repeats the present)."""
        rot = frame[:, ROT].reshape(-1, 3, 3)
        glob = []
        for j, parent in enumerate(skeleton.PARENTS):
            if j in self.driver:
                glob.append(rot[self.driver[j]])
            else:
                glob.append(glob[parent] if parent >= 0 else torch.eye(3, dtype=rot.dtype))
        six = sixd_from_matrix(to_local(torch.stack(glob)))
        return six.unsqueeze(0).expand(1 + self.future, -1, -1)
