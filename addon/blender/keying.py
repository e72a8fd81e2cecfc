"""Canonical local rotations -> any humanoid armature's pose bones (main thread only).

Canonical local -> global Q (retarget.to_global) -> the mapped bones' world rotations
(Retarget.bone_rotations) -> armature space -> pose-bone basis rotations
(drive.basis_rotations, parents first). Only pose channels are written (rotation in the
bone's own rotation_mode, and the root bone's location); the rest pose is never touched.
``record_action`` bakes a take's poses into a new action in bulk (animdata.write_keys).
"""
import bpy
import torch
from mathutils import Matrix

from ...model.base import mat9, retarget, skeleton
from ...model.base.errors import DualPoseError
from ...model.synthesis import drive
from . import animdata, rig
from .binding import Binding


def _orthonormal(m):
    u, _, vh = torch.linalg.svd(m)
    return u @ vh


class Applier:
    """Precomputes one armature's binding; ``apply(local)`` poses it.

    drive.basis_rotations walks every bone each call; live needs it per tick, so the constant
    parts are folded once. For a bone b playing joint j whose nearest posed ancestor bone
    plays joint a (untargeted bones in between keep an identity basis):
        basis_b = (K_b rel_b)ᵀ · D_aᵀ Q_aᵀ · Q_j D_j,   D_j = C_jᵀ R_j (Retarget's rest frames)
    K_b: the rest chain from a's bone to b's parent. The world rotation cancels between a and
    j, except for the root, whose "ancestor" is the world (Q = I, D = W, the object's rotation).
    ``basis()`` (batched, used to record actions) stays on drive.basis_rotations.
    """

    def __init__(self, obj, binding=None):
        self.obj = obj
        self.binding = binding or Binding(obj)
        mapped = [b for b in self.binding.bones if b]
        self.order = rig.chain_closure(obj, mapped)
        self.rest, self.parents = rig.rest_matrices(obj, self.order)
        index = {n: i for i, n in enumerate(self.order)}
        by_bone = {}
        for j, b in enumerate(self.binding.bones):
            if b:
                by_bone[index[b]] = j  # a bone shared by two joints (short spines) takes the deeper
        self.targets = sorted(by_bone.items())
        self.pose_bones = [obj.pose.bones[n] for n in self.order]
        self.root = next(i for i, p in enumerate(self.parents) if p < 0)
        world = _orthonormal(rig.world_matrix(obj)[:3, :3])
        self.world_rot_t = world.T  # world -> armature space rotation
        self._fold(by_bone, world)
        self.posed = [self.pose_bones[b] for b, _ in self.targets]
        for b, pb in enumerate(self.pose_bones):  # the fold assumes identity in-between bones
            if b not in by_bone:
                set_rotation(pb, Matrix.Identity(3))

    def _fold(self, by_bone, world):
        rt = self.binding.retarget
        rel = drive.relative_rest(self.rest, self.parents)[:, :3, :3]
        d = rt.C.transpose(-1, -2) @ rt.rest_rot  # D_j
        j_count = d.shape[0]
        d_ext = torch.cat((d, world.unsqueeze(0)))  # index J: the world, for the root
        left, anc = [], []
        for b, _ in self.targets:
            k = torch.eye(3, dtype=torch.float64)
            p = self.parents[b]
            while p >= 0 and p not in by_bone:
                k = rel[p] @ k
                p = self.parents[p]
            a = by_bone[p] if p >= 0 else j_count
            left.append((k @ rel[b]).T @ d_ext[a].T)
            anc.append(a)
        # The fold per posed bone as 9-tuples (left, ancestor joint, joint, right): ``prepare``
        # runs it on every live tick.
        joints = [j for _, j in self.targets]
        self._fold9 = [(tuple(lf.reshape(9).tolist()), a, j, tuple(d[j].reshape(9).tolist()))
                       for lf, a, j in zip(left, anc, joints, strict=True)]

    def basis(self, local):
        """local [T, J, 3, 3] canonical local rotations -> basis rotations [T, B, 3, 3] of every
        bone in ``self.order``."""
        local = local.to(torch.float64)
        glob = retarget.to_global(local)
        bone_world = self.binding.retarget.bone_rotations(glob)
        arm = self.world_rot_t @ bone_world
        targets = {b: arm[:, j] for b, j in self.targets}
        return drive.basis_rotations(self.rest, self.parents, targets)

    def prepare(self, local):
        """The basis rotations ``apply`` writes (the fold above), as nested lists: no bpy, so the
        live worker computes them and the main thread only writes them. On Python floats: some
        80 products of 3x3 matrices, where torch would spend more on dispatch than on arithmetic."""
        rows = [tuple(m) for m in local.reshape(-1, 9).tolist()]
        glob = [rows[0]]
        for j in range(1, len(rows)):
            glob.append(mat9.mul(glob[skeleton.PARENTS[j]], rows[j]))
        glob.append(mat9.EYE)   # index J: the world, for the root
        out = []
        for left, a, j, right in self._fold9:
            m = mat9.mul(mat9.mul(mat9.mul(left, mat9.t(glob[a])), glob[j]), right)
            out.append([list(m[0:3]), list(m[3:6]), list(m[6:9])])
        return out

    def apply(self, local, prepared=None):
        """Pose the armature from local [J, 3, 3], or from what ``prepare(local)`` gave; the root
        keeps its rest location."""
        for pb, m in zip(self.posed, self.prepare(local) if prepared is None else prepared, strict=True):
            set_rotation(pb, Matrix(m))
        self.pose_bones[self.root].location = (0.0, 0.0, 0.0)

    def reset(self):
        """Back to the rest pose (channels only)."""
        for pb in self.pose_bones:
            set_rotation(pb, Matrix.Identity(3))
            pb.location = (0.0, 0.0, 0.0)


def set_rotation(pb, m):
    mode = pb.rotation_mode
    if mode == "QUATERNION":
        pb.rotation_quaternion = m.to_quaternion()
    elif mode == "AXIS_ANGLE":
        axis, angle = m.to_quaternion().to_axis_angle()
        pb.rotation_axis_angle = (angle, *axis)
    else:
        pb.rotation_euler = m.to_euler(mode, pb.rotation_euler)


def rotation_channels(pb, mats):
    """(data path suffix, per-channel value lists) for a bone's rotation over mats [T] (Matrix)."""
    mode = pb.rotation_mode
    if mode == "QUATERNION":
        out, prev = [], None
        for m in mats:
            q = m.to_quaternion()
            if prev is not None and prev.dot(q) < 0:  # keep the short way between keys
                q.negate()
            out.append(tuple(q))
            prev = q
        return "rotation_quaternion", list(zip(*out, strict=True))
    if mode == "AXIS_ANGLE":
        vals = []
        for m in mats:
            axis, angle = m.to_quaternion().to_axis_angle()
            vals.append((angle, *axis))
        return "rotation_axis_angle", list(zip(*vals, strict=True))
    out, prev = [], pb.rotation_euler.copy()
    for m in mats:
        prev = m.to_euler(mode, prev)  # compatible with the previous key: no flips
        out.append(tuple(prev))
    return "rotation_euler", list(zip(*out, strict=True))


def key_pose(obj, action, applier, local, frames, root_loc=None, interpolation="LINEAR", replace_after=None):
    """Key local [n, J, 3, 3] at scene `frames` on every bone of the applier's chain, in bulk."""
    basis = applier.basis(local)
    if not bool(torch.isfinite(basis).all()) or (root_loc is not None and not bool(torch.isfinite(root_loc).all())):
        raise DualPoseError("the pose to key is not finite (NaN/inf; a diverged model or bad IMU data): "
                            "no key written; retrain the model or check the take")
    from . import rigify
    if rigify.is_rigify(obj):   # DEF bones are driven by the rig: key its controls
        return rigify.key_controls(obj, action, applier, basis, frames, interpolation)
    channels = 0
    curves = {(fc.data_path, fc.array_index): fc for fc in animdata.fcurves(obj, action)} \
        if replace_after is not None else {}
    for b, pb in enumerate(applier.pose_bones):
        mats = [Matrix(m) for m in basis[:, b].tolist()]
        suffix, values = rotation_channels(pb, mats)
        path = f'pose.bones["{bpy.utils.escape_identifier(pb.name)}"].{suffix}'
        for i, vals in enumerate(values):
            if replace_after is not None:
                _clear_after(curves, path, i, replace_after)
            animdata.write_keys(obj, action, path, i, frames, list(vals), interpolation, group=pb.name)
            channels += 1
    if root_loc is not None:
        pb = applier.pose_bones[applier.root]
        path = f'pose.bones["{bpy.utils.escape_identifier(pb.name)}"].location'
        for i in range(3):
            if replace_after is not None:
                _clear_after(curves, path, i, replace_after)
            animdata.write_keys(obj, action, path, i, frames, root_loc[:, i].tolist(), interpolation, group=pb.name)
            channels += 1
    return channels


def key_pose_one_by_one(applier, local, frames):
    """The same rotation keys as key_pose, through keyframe_insert one bone and frame at a time:
    the baseline `bench bake` measures the bulk writer against."""
    basis = applier.basis(local)
    for t, frame in enumerate(frames):
        for b, pb in enumerate(applier.pose_bones):
            set_rotation(pb, Matrix(basis[t, b].tolist()))
            pb.keyframe_insert(rotation_channels(pb, [Matrix.Identity(3)])[0], frame=frame)


def _clear_after(curves, path, index, frame):
    fc = curves.get((path, index))
    if fc is not None and len(fc.keyframe_points) and fc.keyframe_points[-1].co.x > frame + 1e-4:
        animdata.remove_keys(fc, frame + 1e-4, float("inf"))
        fc.update()


def record_action(obj, take, name=None, start_frame=None):
    """A new action on obj from a take's shown poses, keyed in bulk; returns it.

    Ticks map to scene frames by time (scene fps over the take's 60 Hz), from
    ``start_frame`` (default: the scene's current frame). Where the take recorded the root
    path (live root motion "world"), the root is keyed on it as live showed it (rootkeys).
    """
    from ...model.base.rotations import quat_to_matrix
    posed = take["posed"]
    if not bool(posed.any()):
        raise ValueError("the take has no shown poses to record")
    quat = take["pose"][posed]
    times = take["time"][posed]
    scene = obj.users_scene[0] if obj.users_scene else bpy.context.scene
    fps = scene.render.fps / scene.render.fps_base
    start = scene.frame_current if start_frame is None else start_frame
    frames = [start + (t - float(times[0])) * fps for t in times.tolist()]
    frames = _distinct(frames)
    applier = Applier(obj)
    action = bpy.data.actions.new(name or f"{obj.name} live")
    ad = obj.animation_data or obj.animation_data_create()
    ad.action = action
    key_pose(obj, action, applier, quat_to_matrix(quat.to(torch.float64)), frames)
    root = take.get("root")
    if root is not None and bool(torch.isfinite(root[posed]).all()):
        from .rootkeys import RootKeys
        keys = RootKeys(obj, applier)
        keys.key(action, keys.live_targets(root[posed]), frames)
    return action


def _distinct(frames):
    """Key frames strictly increasing (two ticks in one scene frame would stack keys)."""
    out = []
    for f in frames:
        out.append(f if not out or f > out[-1] + 1e-3 else out[-1] + 1e-3)
    return out
