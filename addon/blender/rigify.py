"""Rigify rigs: bake onto the controls, not the DEF bones.

A generated Rigify rig's DEF bones copy the transforms of tweak bones (which follow the ORG
bones, which follow the FK or IK controls): keys on DEF bones are overridden and never show.
So the pose each DEF bone should take is given to the control that drives it instead (the
control's armature-space matrix set through Blender, parents first, so that Rigify's mechanism
bones between controls are evaluated), and the controls' channels are keyed in bulk.

Each limb keeps the mode it is in at the first baked frame (its ``IK_FK``: 1 FK, 0 IK):
- FK: the FK controls' rotations;
- IK: the IK end control (hand_ik / foot_ik: location and rotation, onto the predicted hand or
  foot) and the IK chain's base control (upper_arm_ik / thigh_ik: its rotation, which sets the
  plane the elbow or knee bends in).
The mode itself is never keyed, so the frames before the bake keep the user's.
"""
import bpy
from mathutils import Matrix

# Per limb: its FK bones, the bone holding IK_FK, its IK controls -> the DEF bone each plays
# (role "end": the end control, whose location is keyed too; "base": the chain's base, which
# also swivels the chain about the shoulder/hip-to-end axis), and the DEF bone of its elbow/knee.
LIMBS = {"upper_arm": (("upper_arm", "forearm", "hand"), "upper_arm_parent",
                       (("upper_arm_ik", "DEF-upper_arm", "base"), ("hand_ik", "DEF-hand", "end")), "DEF-forearm"),
         "thigh": (("thigh", "shin", "foot", "toe"), "thigh_parent",
                   (("thigh_ik", "DEF-thigh", "base"), ("foot_ik", "DEF-foot", "end")), "DEF-shin")}


def is_rigify(obj):
    return bool(obj.data.get("rig_id")) and any(b.name.startswith("DEF-") for b in obj.data.bones)


def in_ik(obj):
    """{(limb, side)} of the limbs whose IK_FK is below 0.5 now (IK mode)."""
    out = set()
    for limb, (_, holder, _, _) in LIMBS.items():
        for side in (".L", ".R"):
            pb = obj.pose.bones.get(holder + side)
            if pb is not None and "IK_FK" in pb and float(pb["IK_FK"]) < 0.5:
                out.add((limb, side))
    return out


def _limb_of(base):
    return next((limb for limb, (bones, *_) in LIMBS.items() if base in bones), None)


def control_for(obj, def_name, ik=frozenset()):
    """The FK control playing DEF bone ``def_name``, or None (also for the bones of a limb in
    ``ik``, whose IK controls play them: ik_targets)."""
    name = def_name[4:] if def_name.startswith("DEF-") else def_name
    base, dot, side = name.partition(".")
    if (_limb_of(base), f"{dot}{side}") in ik:
        return None
    candidates = []
    if _limb_of(base):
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


def ik_targets(obj, ik, order):
    """{IK control: (DEF bone, role, (upper, mid, end) DEF bones)} of the limbs in ``ik``."""
    out = {}
    for limb, side in sorted(ik):
        (_, upper, _), (_, end, _) = LIMBS[limb][2]
        chain = (upper + side, LIMBS[limb][3] + side, end + side)
        if all(b in order for b in chain):
            out.update({ctrl + side: (bone + side, role, chain) for ctrl, bone, role in LIMBS[limb][2]
                        if ctrl + side in obj.pose.bones})
    return out


def _swivel(obj, pc, chain, knee, layer):
    """Turn the IK base control ``pc`` about the upper-to-end axis until the elbow/knee (DEF
    ``chain[1]``'s head) lies in the plane of the wanted one, ``knee`` (armature space)."""
    bones = obj.pose.bones
    hip, end = bones[chain[0]].head, bones[chain[2]].head
    axis = (end - hip).normalized()
    got, want = bones[chain[1]].head - hip, knee - hip
    got, want = got - axis * got.dot(axis), want - axis * want.dot(axis)
    if got.length < 1e-6 or want.length < 1e-6:
        return
    angle = got.angle(want)
    if got.cross(want).dot(axis) < 0:
        angle = -angle
    pc.matrix = Matrix.Translation(hip) @ Matrix.Rotation(angle, 4, axis) @ Matrix.Translation(-hip) @ pc.matrix
    layer.update()


def key_controls(obj, action, applier, basis, frames, interpolation="LINEAR"):
    """basis [T, B, 3, 3]: the DEF chain's basis rotations (applier.order) -> keys on the controls
    (FK, or IK for the limbs in IK mode). Returns the number of channels keyed."""
    from . import animdata
    from .keying import rotation_channels
    names = applier.order
    scene = obj.users_scene[0]
    current = scene.frame_current
    scene.frame_set(int(frames[0]), subframe=float(frames[0]) - int(frames[0]))
    ik = in_ik(obj)
    fk = [(names[b], control_for(obj, names[b], ik)) for b, _ in applier.targets]
    targets = {c: (d, None, None) for d, c in fk if c}
    targets.update(ik_targets(obj, ik, names))
    # FK controls parents first, then the IK end controls (placed from the posed shoulder or hip), then
    # the IK chain bases (their swivel reads where the end went).
    rank = {None: 0, "end": 1, "base": 2}
    targets = sorted(targets.items(), key=lambda cd: (rank[cd[1][1]], _depth(obj.pose.bones[cd[0]])))
    if not targets:
        scene.frame_set(current)
        return 0
    layer = bpy.context.view_layer
    mats = {c: [] for c, _ in targets}
    try:
        for t, frame in enumerate(frames):
            scene.frame_set(int(frame), subframe=float(frame) - int(frame))
            bones = {d for _, (d, _, chain) in targets for d in (d, *(chain or ()))}
            want = {d: _posed_matrix(obj, applier, basis[t], d) for d in bones}
            for ctrl, (d, role, chain) in targets:
                pc = obj.pose.bones[ctrl]
                if role:
                    # The network gives rotations; where the shoulder or hip is, the rig decides
                    # (its pelvis turns about the torso pivot). The hand or foot goes where the
                    # predicted limb puts it from there.
                    shift = obj.pose.bones[chain[0]].head - want[chain[0]].translation
                m = want[d] @ (obj.data.bones[d].matrix_local.inverted() @ obj.data.bones[ctrl].matrix_local)
                loc = m.translation + shift if role == "end" else pc.matrix.to_translation()
                m = m.to_3x3().normalized().to_4x4()
                m.translation = loc
                pc.matrix = m
                layer.update()
                if role == "base":   # twice: the IK re-solves after each turn
                    knee = want[chain[1]].translation + shift
                    _swivel(obj, pc, chain, knee, layer)
                    _swivel(obj, pc, chain, knee, layer)
                mats[ctrl].append(pc.matrix_basis.copy())
    finally:
        scene.frame_set(current)
    channels = 0
    for ctrl, (_, role, _) in targets:
        pc = obj.pose.bones[ctrl]
        prefix = f'pose.bones["{bpy.utils.escape_identifier(ctrl)}"].'
        suffix, values = rotation_channels(pc, [m.to_3x3() for m in mats[ctrl]])
        keyed = [(suffix, i, vals) for i, vals in enumerate(values)]
        if role == "end":
            moves = zip(*(tuple(m.translation) for m in mats[ctrl]), strict=True)
            keyed += [("location", i, vals) for i, vals in enumerate(moves)]
        for prop, i, vals in keyed:
            animdata.write_keys(obj, action, prefix + prop, i, frames, list(vals), interpolation, group=ctrl)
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
