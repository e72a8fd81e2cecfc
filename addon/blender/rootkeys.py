"""Root translation onto a rig (issue 12): the fused canonical pelvis path -> the root bone's
location channels, or the armature object's where the rig's root bone cannot move
(connected, or every location channel locked).

The canonical path is in metres on the canonical skeleton; the rig's legs may be longer
or shorter, so the travel is scaled by the ratio of the rig's rest pelvis-over-ankle
height to the canonical one (0.89 m), which also converts metres to the scene's units.
The path is anchored: ``target(t) = anchor + scale * (path(t) - path(0))``, with the
anchor the pelvis bone's world head where the keyed stretch begins.
"""
import bpy
import torch
from mathutils import Vector

from ...model.base import skeleton
from . import animdata

STANDING = 0.94   # m: the canonical rest pelvis over the floor (ankle 0.89 + ball 0.05 below it)
CANONICAL_HEIGHT = -(skeleton.OFFSETS[1][2] + skeleton.OFFSETS[4][2] + skeleton.OFFSETS[7][2])  # 0.89 m


class RootKeys:
    def __init__(self, obj, applier):
        self.obj, self.applier = obj, applier
        pb = applier.pose_bones[applier.root]
        self.root_bone = pb
        movable = not pb.bone.use_connect and not all(pb.lock_location)
        self.mode = "bone" if movable else "object"
        names = applier.binding.bones
        pelvis = names[skeleton.INDEX["pelvis"]]
        self.pelvis = obj.pose.bones[pelvis]
        mw = obj.matrix_world
        heads = [mw @ obj.data.bones[names[skeleton.INDEX[j]]].head_local for j in ("left_ankle", "right_ankle")]
        rest_pelvis = mw @ obj.data.bones[pelvis].head_local
        self.rest_pelvis = torch.tensor(tuple(rest_pelvis), dtype=torch.float64)
        height = rest_pelvis.z - (heads[0].z + heads[1].z) / 2
        self.scale = height / CANONICAL_HEIGHT if height > 1e-6 else 1.0

    def targets(self, path, anchor):
        """World pelvis targets [T, 3] for a canonical path [T, 3] (m) anchored at ``anchor``."""
        path = torch.as_tensor(path, dtype=torch.float64)
        a = torch.tensor(tuple(anchor), dtype=torch.float64)
        return a + self.scale * (path - path[0])

    def values(self, targets):
        """(data path, group, [T, 3] channel values) that put the pelvis head on ``targets``."""
        obj = self.obj
        if self.mode == "object":
            # location such that matrix_world @ head = target, for an unparented object:
            # target = loc + R S head_arm  ->  loc = target - (matrix_world @ head - location)
            base = torch.tensor(tuple(obj.matrix_world @ self.pelvis.head - obj.matrix_world.translation),
                                dtype=torch.float64)
            return "location", "Object Transforms", targets - base
        inv = obj.matrix_world.inverted()
        rest = self.root_bone.bone.matrix_local.to_3x3()
        # With zero root location the pelvis head sits at its rest head (the applier keeps the
        # in-between bones' rotation identity and a bone's rotation never moves its own head).
        head0 = obj.data.bones[self.pelvis.name].head_local
        rest_t = torch.tensor([list(r) for r in rest.inverted()], dtype=torch.float64)
        arm = torch.stack([torch.tensor(tuple(inv @ Vector(t.tolist()) - head0), dtype=torch.float64)
                           for t in targets])
        path = f'pose.bones["{bpy.utils.escape_identifier(self.root_bone.name)}"].location'
        return path, self.root_bone.name, (rest_t @ arm.unsqueeze(-1)).squeeze(-1)

    def key(self, action, targets, frames, interpolation="LINEAR"):
        """Writes the location keys (bulk); returns the channel count."""
        path, group, vals = self.values(targets)
        for i in range(3):
            animdata.write_keys(self.obj, action, path, i, list(frames), vals[:, i].tolist(), interpolation,
                                group=group)
        return 3

    def live_targets(self, root):
        """World pelvis targets [..., 3] of the live tracker's positions [..., 3] (canonical m,
        origin (0, 0), floor z = 0): the origin at the rig's rest pelvis standing on its floor."""
        root = torch.as_tensor(root, dtype=torch.float64)
        return self.rest_pelvis + self.scale * (root - torch.tensor([0.0, 0.0, STANDING], dtype=torch.float64))

    def apply_live(self, root):
        """Live: put the pelvis where the tracker's position says, now."""
        self.apply(self.live_targets(root))

    def apply(self, target):
        """Live: put the pelvis on one world target now (no keys)."""
        _, _, vals = self.values(torch.as_tensor(target, dtype=torch.float64).reshape(1, 3))
        if self.mode == "object":
            self.obj.location = vals[0].tolist()
        else:
            self.root_bone.location = vals[0].tolist()


def future_path(local, contact, vel, start, source="heads"):
    """(fused canonical pelvis path [31, 3] started at ``start`` [3], the local rotations to key
    with the planted feet locked [31, J, 3, 3]) of one window's outputs (frame 0: now: local
    [31, J, 3, 3], contact [31, 2], velocity [31, 3])."""
    from ...model.root import footlock
    path, shown = footlock.fuse_and_lock(local, contact, vel, source)
    return path - path[0] + start.double(), shown


def range_outputs(model, windows):
    """(local [W, J, 3, 3] with the planted feet locked, fused path [W, 3], source) of every
    window's current frame, through the output filter without its lag (model/output/zerophase.py: the
    whole take is known, nothing need be causal)."""
    from ...model.base import stillness
    from ...model.root import footlock, translation
    local, contact, vel, source = translation.current_outputs(model, windows, zero_phase=True)
    vel = stillness.zero_at_rest(windows, vel)   # every sensor at rest: the root stays put
    path, shown = footlock.fuse_and_lock(local, contact, vel, source)
    return shown, path, source


def key_path(obj, action, applier, path, anchor, frames, interpolation="LINEAR", skip=0):
    """Key a canonical path [T, 3] (m), anchored with path[0] at a world point (scene units),
    at ``frames`` (for path[skip:]). Returns (channels written, "bone" or "object")."""
    rk = RootKeys(obj, applier)
    return rk.key(action, rk.targets(path, anchor)[skip:], frames, interpolation), rk.mode
