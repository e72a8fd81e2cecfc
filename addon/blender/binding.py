"""A rig bound to the canonical skeleton: its bone map and rest frames."""
import torch

from ...model import skeleton
from ...model.retarget import Retarget
from . import animdata, rig


class Binding:
    """Canonical joints of one armature: which bone plays each, and its rest frame."""

    def __init__(self, obj):
        self.obj = obj
        self.joint_map = rig.joint_map(obj)
        self.bones = [self.joint_map.get(j) for j in skeleton.JOINTS]
        self.mapped = [b is not None for b in self.bones]
        self.reference = reference_matrices(obj, list(dict.fromkeys(b for b in self.bones if b)),
                                            self.joint_map["left_hip"], self.joint_map["left_knee"])
        self.rest_world = torch.stack([self.reference[b] if b else torch.eye(4, dtype=torch.float64)
                                       for b in self.bones])
        self.rest_rot = torch.stack([_rotation_part(m) for m in self.rest_world])
        self.rest_head = self.rest_world[:, :3, 3]
        self.retarget = Retarget(self.rest_rot, self.rest_head, self.mapped)


def reference_matrices(obj, names, hip, knee):
    """World matrices (metres) of the named bones in the rig's reference pose.

    That is the rest pose, unless the rest pose is degenerate, as in Bandai's BVH, whose
    rest has every bone along X and a constant rotation in every channel: a thigh that
    does not point down. Then the first frame of the action (standing) is the reference.
    """
    world = rig.world_matrix(obj)
    rest = {n: world @ rig.to_tensor(obj.data.bones[n].matrix_local) for n in names}
    action = animdata.action_of(obj)
    thigh = rest[knee][:3, 3] - rest[hip][:3, 3]
    if action is None or float(thigh[2]) < -0.7 * float(thigh.norm()):
        return rest
    from .sampling import sample_fast
    first = sample_fast(obj, action, list(names), rig.frame_range(obj, action)[:1])[0]
    return {n: first[i] for i, n in enumerate(names)}


def _rotation_part(m):
    r = m[:3, :3]
    u, _, vh = torch.linalg.svd(r)
    return u @ vh
