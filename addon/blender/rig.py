"""Reading an armature for the pure-torch code: bones, rest pose, channels."""
import functools

import torch
from mathutils import Matrix

from ...model.base.errors import DualPoseError
from ...model.synthesis import bonemap
from . import animdata


def require_armature(obj):
    if obj is None:
        raise DualPoseError("no active object: select an armature")
    if obj.type != "ARMATURE":
        raise DualPoseError(f"'{obj.name}' is a {obj.type.lower()}, not an armature: select an armature")
    return obj


def check_scale(obj):
    scale = obj.matrix_world.to_scale()
    own = obj.scale   # matrix_world lags behind until the depsgraph updates
    if min(abs(s) for s in scale) < 1e-8 or obj.matrix_world.determinant() <= 0 or min(own) <= 0:
        raise DualPoseError(f"'{obj.name}' has zero or negative scale {tuple(round(s, 4) for s in scale)}: "
                            "apply a positive scale (Object > Apply > Scale) first")


def unit_scale(obj):
    return obj.users_scene[0].unit_settings.scale_length if obj.users_scene else 1.0


def bone_tuples(obj):
    """(name, parent, head, tail) in armature space, for bone detection."""
    return tuple((b.name, b.parent.name if b.parent else None, tuple(b.head_local), tuple(b.tail_local))
                 for b in obj.data.bones)


@functools.lru_cache(maxsize=32)
def _detect(bones):
    """bonemap.detect is a pure function of the bones' names, hierarchy and rest geometry:
    a bake or synthesis on the same rig does not detect again."""
    return bonemap.detect(bones)


def joint_map(obj):
    """Canonical joint -> bone, with the user's hand assignments taking precedence."""
    rig = getattr(obj, "dualpose", None)
    manual = {e.joint: e.bone for e in rig.bone_map if e.bone} if rig else {}
    bones = bone_tuples(obj)
    try:
        found = dict(_detect(bones))
    except bonemap.BoneMapError:
        if not manual:
            raise
        found = {}
    found.update({j: b for j, b in manual.items() if b in obj.data.bones})
    return found


def to_tensor(m):
    return torch.tensor([list(row) for row in m], dtype=torch.float64)


def chain_closure(obj, names):
    """The named bones and all their ancestors, parents first (Blender's bone order)."""
    keep = set()
    for n in names:
        b = obj.data.bones[n]
        while b is not None and b.name not in keep:
            keep.add(b.name)
            b = b.parent
    return [b.name for b in obj.data.bones if b.name in keep]


def rest_matrices(obj, order):
    """Armature-space rest matrices [B, 4, 4] and parent indices for bones in `order`."""
    bones = obj.data.bones
    index = {n: i for i, n in enumerate(order)}
    rest = torch.stack([to_tensor(bones[n].matrix_local) for n in order])
    parents = [index[bones[n].parent.name] if bones[n].parent else -1 for n in order]
    return rest, parents


def world_matrix(obj):
    """Object world matrix with the scene unit scale, so translations are in metres."""
    return to_tensor(Matrix.Scale(unit_scale(obj), 4) @ obj.matrix_world)


def frame_range(obj, action):
    start, end = action.frame_range
    return list(range(int(round(start)), int(round(end)) + 1))


_ROTATION = {"QUATERNION": ("rotation_quaternion", 4), "AXIS_ANGLE": ("rotation_axis_angle", 4)}


def basis_channels(obj, action, frames, order):
    """Per-frame channels (rotation [T, B, 3, 3], location [T, B, 3], scale [T, B, 3]) of the bones
    in `order`, from the F-curves, read once.

    Every channel is read into one [T, C] table; rotations convert per rotation
    mode in one batched call, so the cost hardly grows with the bone count.
    """
    from ...model.base import rotations
    curves = {(fc.data_path, fc.array_index): fc for fc in animdata.fcurves(obj, action)}
    t = len(frames)
    columns, layout = [], []
    dtype = torch.float32   # ample for 1e-4 m / 1e-4 rad, and half the memory traffic
    for name in order:
        pb = obj.pose.bones[name]
        prop, size = _ROTATION.get(pb.rotation_mode, ("rotation_euler", 3))
        spans = []
        for attr, width in (("location", 3), (prop, size), ("scale", 3)):
            spans.append(len(columns))
            default = getattr(pb, attr)
            for i in range(width):
                fc = curves.get((f'pose.bones["{name}"].{attr}', i))
                columns.append(animdata.sample(fc, frames) if fc else float(default[i]))
        layout.append((pb.rotation_mode, spans))
    curves_only = [c for c in columns if isinstance(c, torch.Tensor)]
    table = torch.empty(len(columns), t, dtype=dtype)
    if curves_only:   # constants broadcast in one go, curves copy in
        table[[i for i, c in enumerate(columns) if isinstance(c, torch.Tensor)]] = torch.stack(curves_only)
    rest = [i for i, c in enumerate(columns) if not isinstance(c, torch.Tensor)]
    if rest:
        table[rest] = torch.tensor([columns[i] for i in rest], dtype=dtype)[:, None]

    def gather(part, width, bones):
        return table[[layout[b][1][part] + k for b in bones for k in range(width)]].T.reshape(t, len(bones), width)

    every = range(len(order))
    loc, scale = gather(0, 3, every), gather(2, 3, every)
    if not any(path.endswith(".scale") for path, _ in curves) and bool((scale == 1).all()):
        scale = None   # the usual case: skip a multiply per frame and bone
    rot = torch.empty(t, len(order), 3, 3, dtype=dtype)
    for mode in {m for m, _ in layout}:
        idx = [b for b, (m, _) in enumerate(layout) if m == mode]
        vals = gather(1, _ROTATION.get(mode, (None, 3))[1], idx)
        if mode == "QUATERNION":
            rot[:, idx] = rotations.quat_to_matrix(vals)
        elif mode == "AXIS_ANGLE":
            rot[:, idx] = rotations.matrix_from_axis_angle(
                torch.nn.functional.normalize(vals[..., 1:], dim=-1) * vals[..., :1])
        else:
            rot[:, idx] = rotations.euler_to_matrix(vals, mode)
    return rot, loc, scale


def has_constraints_or_drivers(obj):
    """Rigs whose motion the fast path cannot see: use Blender's evaluation instead."""
    if any(pb.constraints for pb in obj.pose.bones) or obj.constraints:
        return True
    ad = obj.animation_data
    return bool(ad and (ad.drivers or len(ad.nla_tracks)))


def check_action(obj, action):
    if action is None:
        raise DualPoseError(f"'{obj.name}' has no animation: assign an action (or import a BVH) first")
    start, end = action.frame_range
    if end - start + 1 < 3:
        raise DualPoseError(f"action '{action.name}' has {int(end - start + 1)} frames; "
                            "IMU synthesis needs at least 3")
