"""A rig bound to the canonical skeleton: its bone map and rest frames."""
import torch

from ..model import skeleton
from ..model.retarget import Retarget
from . import rig


class Binding:
    """Canonical joints of one armature: which bone plays each, and its rest frame."""

    def __init__(self, obj):
        self.obj = obj
        self.joint_map = rig.joint_map(obj)
        self.bones = [self.joint_map.get(j) for j in skeleton.JOINTS]
        self.mapped = [b is not None for b in self.bones]
        world = rig.world_matrix(obj)
        rest_world = [world @ rig.to_tensor(obj.data.bones[b].matrix_local) if b else torch.eye(4, dtype=torch.float64)
                      for b in self.bones]
        self.rest_world = torch.stack(rest_world)
        self.rest_rot = torch.stack([_rotation_part(m) for m in self.rest_world])
        self.rest_head = self.rest_world[:, :3, 3]
        self.retarget = Retarget(self.rest_rot, self.rest_head, self.mapped)

    def site_bone(self, site):
        return self.bones[skeleton.INDEX[skeleton.SITE_SEGMENT[site]]]


def _rotation_part(m):
    r = m[:3, :3]
    u, _, vh = torch.linalg.svd(r)
    return u @ vh
