"""Rigify rigs: bake onto the FK controls, not the DEF bones.

A generated Rigify rig's DEF bones copy the transforms of tweak bones (which follow the ORG
bones, which follow the FK or IK controls): keys on DEF bones are overridden and never show.
So the pose each DEF bone should take is given to its FK control instead (the control's
armature-space rotation set through Blender, parents first, so that Rigify's mechanism bones
between controls are evaluated), the limbs are switched to FK (IK_FK = 1) on the baked frames,
and the controls' rotation channels are keyed in bulk.
"""
import bpy
from mathutils import Matrix

FK_LIMB = ("upper_arm", "forearm", "hand", "thigh", "shin", "foot", "toe")
SWITCH = {"upper_arm": "upper_arm_parent", "thigh": "thigh_parent"}   # the bones holding IK_FK


def is_rigify(obj):
    return bool(obj.data.get("rig_id")) and any(b.name.startswith("DEF-") for b in obj.data.bones)


def control_for(obj, def_name):
    """The FK control playing DEF bone ``def_name``, or None."""
    name = def_name[4:] if def_name.startswith("DEF-") else def_name
    base, dot, side = name.partition(".")
    candidates = []
    if base in FK_LIMB:
        candidates.append(f"{base}_fk{dot}{side}")
    if base == "shoulder":
        candidates.append(name)
    if base == "spine":   # DEF-spine, DEF-spine.001.. -> spine_fk, spine_fk.001.. (neck/head by name)
        suffix = f".{side}" if side else ""
        candidates += {"": ["hips"], ".004": ["neck"], ".005": ["neck"], ".006": ["head"]}.get(suffix, [])
        candidates.append(f"spine_fk{suffix}")
    return next((c for c in candidates if c in obj.pose.bones), None)


def _depth(pb):
    d = 0
    while pb.parent is not None:
        pb, d = pb.parent, d + 1
    return d


def key_controls(obj, action, applier, basis, frames, interpolation="LINEAR", write=None):
    """basis [T, B, 3, 3]: the DEF chain's basis rotations (applier.order) -> keys on the FK controls.
    Returns the number of channels keyed."""
    from . import animdata
    from .keying import rotation_channels
    names = applier.order
    targets = [(names[b], control_for(obj, names[b])) for b, _ in applier.targets]
    targets = sorted({c: d for d, c in targets if c}.items(), key=lambda cd: _depth(obj.pose.bones[cd[0]]))
    if not targets:
        return 0
    scene = obj.users_scene[0]
    layer = bpy.context.view_layer
    current = scene.frame_current
    mats = {c: [] for c, _ in targets}
    try:
        for t, frame in enumerate(frames):
            scene.frame_set(int(frame), subframe=float(frame) - int(frame))
            want = {d: _posed_matrix(obj, applier, basis[t], d) for _, d in targets}
            for ctrl, d in targets:
                pc = obj.pose.bones[ctrl]
                m = want[d] @ (obj.data.bones[d].matrix_local.inverted() @ obj.data.bones[ctrl].matrix_local)
                loc = pc.matrix.to_translation()
                m = m.to_3x3().normalized().to_4x4()
                m.translation = loc
                pc.matrix = m
                layer.update()
                mats[ctrl].append(pc.matrix_basis.to_3x3())
    finally:
        scene.frame_set(current)
    channels = 0
    for ctrl, _ in targets:
        pc = obj.pose.bones[ctrl]
        suffix, values = rotation_channels(pc, mats[ctrl])
        path = f'pose.bones["{bpy.utils.escape_identifier(ctrl)}"].{suffix}'
        for i, vals in enumerate(values):
            animdata.write_keys(obj, action, path, i, frames, list(vals), interpolation, group=ctrl)
            channels += 1
    for limb, holder in SWITCH.items():   # the limbs in FK on the baked frames, so the keys show
        for side in (".L", ".R"):
            pb = obj.pose.bones.get(holder + side)
            if pb is not None and "IK_FK" in pb and obj.pose.bones.get(f"{limb}_fk{side}"):
                path = f'pose.bones["{holder}{side}"]["IK_FK"]'
                animdata.write_keys(obj, action, path, 0, frames, [1.0] * len(frames), "CONSTANT", group=holder + side)
                channels += 1
    return channels


def _posed_matrix(obj, applier, basis_t, name):
    """Armature-space matrix of DEF bone ``name`` under the chain's basis rotations (rest chain, no constraints)."""
    chain, b = [], applier.order.index(name)
    while b >= 0:
        chain.append(b)
        b = applier.parents[b]
    m = Matrix.Identity(4)
    for b in reversed(chain):
        bone = obj.data.bones[applier.order[b]]
        rel = bone.matrix_local if bone.parent is None or applier.parents[b] < 0 else \
            bone.parent.matrix_local.inverted() @ bone.matrix_local
        m = m @ rel @ Matrix(basis_t[b].tolist()).to_4x4()
    return m
