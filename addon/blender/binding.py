"""A rig bound to the canonical skeleton: its bone map and rest frames."""
import torch

from ...model.base import skeleton
from ...model.base.errors import DualPoseError
from ...model.base.retarget import Retarget, implausible, to_local, tpose_like
from . import animdata, rig


class Binding:
    """Canonical joints of one armature: which bone plays each, and its rest frame."""

    def __init__(self, obj):
        self.obj = obj
        self.joint_map = rig.joint_map(obj)
        self.bones = [self.joint_map.get(j) for j in skeleton.JOINTS]
        self.mapped = [b is not None for b in self.bones]
        names = list(dict.fromkeys(b for b in self.bones if b))
        self.reference = rest_matrices(obj, names)
        self.reference_pose = "rest"
        why = self._unusable_rest(names)
        if why:
            self.reference, self.reference_pose = stored_reference(obj, names)
            if self.reference is None:
                action = animdata.action_of(obj)
                if action is None:
                    raise DualPoseError(f"'{obj.name}': the rest pose is not a T-pose ({why}) and the armature has "
                                        "no action to take a reference pose from: assign its action, or pose it in "
                                        "a T-pose and apply that as the rest (Pose > Apply > Apply Pose as Rest Pose)")
                self.reference = first_frame_matrices(obj, names)
                self.reference_pose = f"first frame of '{action.name}' (rest pose not a T-pose: {why})"
                store_reference(obj, self.reference, self.reference_pose)
        self.rest_world = torch.stack([self.reference[b] if b else torch.eye(4, dtype=torch.float64)
                                       for b in self.bones])
        self.rest_rot = torch.stack([_rotation_part(m) for m in self.rest_world])
        self.rest_head = self.rest_world[:, :3, 3]
        self.retarget = Retarget(self.rest_rot, self.rest_head, self.mapped)
        # At the reference every bone sits at its reference rotation: the canonical pose there is C.
        self.check(to_local(self.retarget.C[None]), self.rest_head[None])

    def check(self, local, joints):
        """One line naming the rig when a canonical pose [T, J, 3, 3] (local) over the rig's
        joints [T, J, 3] cannot be a person's (retarget.implausible)."""
        why = implausible(local, joints, self.mapped)
        if why:
            raise DualPoseError(f"'{self.obj.name}' does not map onto a human skeleton: {why} (reference: "
                                f"{self.reference_pose}); check its bone map (DualPose > Bones) and its rest pose")

    def _unusable_rest(self, names):
        """Why the rest pose cannot be the reference (None when it can): the joints' directions
        carry the alignment, so the rest must be a T- or A-pose; else the first frame serves."""
        if degenerate_rest(self.reference, self.joint_map["left_hip"], self.joint_map["left_knee"]):
            return "the thighs do not point down"
        heads = torch.stack([self.reference[b][:3, 3] if b else torch.zeros(3, dtype=torch.float64)
                             for b in self.bones])
        ok, (what, deg) = tpose_like(heads, self.mapped)
        return None if ok else f"{what} {deg:.0f} degrees off"


REFERENCE = "dualpose_reference"   # the armature's reference pose, once taken from its motion


def store_reference(obj, reference, what):
    """Keep the reference on the armature (armature space, saved with the .blend): a bake's new
    action or a live run without one keeps the mapping the first action gave."""
    inv = torch.linalg.inv(rig.world_matrix(obj))
    obj[REFERENCE] = {"pose": what, "bones": {n: (inv @ m).flatten().tolist() for n, m in reference.items()}}


def stored_reference(obj, names):
    """(world matrices, description) of the stored reference, or (None, None) when there is none
    for these bones."""
    stored = obj.get(REFERENCE)
    bones = stored.get("bones") if stored else None
    if not bones or any(n not in bones for n in names):
        return None, None
    world = rig.world_matrix(obj)
    return {n: world @ torch.tensor(list(bones[n]), dtype=torch.float64).view(4, 4) for n in names}, stored["pose"]


def rest_matrices(obj, names):
    """World matrices (metres) of the named bones in the rig's rest pose."""
    world = rig.world_matrix(obj)
    return {n: world @ rig.to_tensor(obj.data.bones[n].matrix_local) for n in names}


def degenerate_rest(rest, hip, knee):
    """True when the rest pose cannot be a reference: the thigh does not point down. Bandai's
    BVH rest has every bone along X and a constant rotation in every channel."""
    thigh = rest[knee][:3, 3] - rest[hip][:3, 3]
    return float(thigh[2]) >= -0.7 * float(thigh.norm())


def first_frame_matrices(obj, names):
    """The reference for a rest that is not a T-pose: the named bones at the action's first frame."""
    from .sampling import sample_fast
    action = animdata.action_of(obj)
    first = sample_fast(obj, action, list(names), rig.frame_range(obj, action)[:1])[0]
    return {n: first[i].double() for i, n in enumerate(names)}   # sampled in float32; the rest is float64


def _rotation_part(m):
    r = m[:3, :3]
    u, _, vh = torch.linalg.svd(r)
    return u @ vh
