"""The default avatar: an armature of the canonical skeleton with a simple skinned body.

Bones are named after model/skeleton.JOINTS, heads at the canonical rest positions
(OFFSETS summed from the pelvis), T-pose facing -Y, feet on the floor. The body is one
capsule-ish cylinder per bone (a sphere for the head), each vertex weighted fully to its
bone, deformed by an Armature modifier. Live mode drives it when no rig is given; the demo
reuses it.
"""
import bmesh
import bpy
from mathutils import Matrix, Vector

from ...model.base import skeleton

FLOOR_CLEARANCE = 0.06  # ankle joint to sole, metres
LEAF_LENGTH = {"head": 0.22, "left_foot": 0.08, "right_foot": 0.08, "left_wrist": 0.18, "right_wrist": 0.18}
RADIUS = {"pelvis": 0.13, "spine1": 0.13, "spine2": 0.14, "spine3": 0.15, "neck": 0.05, "head": 0.1,
          "left_collar": 0.05, "right_collar": 0.05, "left_shoulder": 0.05, "right_shoulder": 0.05,
          "left_elbow": 0.04, "right_elbow": 0.04, "left_wrist": 0.035, "right_wrist": 0.035,
          "left_hip": 0.075, "right_hip": 0.075, "left_knee": 0.055, "right_knee": 0.055,
          "left_ankle": 0.045, "right_ankle": 0.045, "left_foot": 0.035, "right_foot": 0.035}


def joint_positions():
    """Canonical rest joint positions (armature space, metres), lifted so the soles touch z = 0."""
    pos = []
    for j, off in enumerate(skeleton.OFFSETS):
        p = skeleton.PARENTS[j]
        pos.append(Vector(off) if p < 0 else pos[p] + Vector(off))
    lift = -min(p.z for p in pos) + FLOOR_CLEARANCE
    return [p + Vector((0.0, 0.0, lift)) for p in pos]


def _tail(name, pos):
    child = skeleton.SEGMENT_CHILD.get(name)
    if child:
        return pos[skeleton.INDEX[child]]
    return pos[skeleton.INDEX[name]] + Vector(skeleton.LEAF_DIRECTIONS[name]) * LEAF_LENGTH[name]


def build_avatar(name="DualPose Avatar", collection=None, mesh=True):
    """Armature object (T-pose, facing -Y) plus, with mesh=True, its skinned body as a child."""
    collection = collection or bpy.context.scene.collection
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    collection.objects.link(obj)
    pos = joint_positions()
    view_layer = bpy.context.view_layer
    previous = view_layer.objects.active
    view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        edit = []
        for j, joint in enumerate(skeleton.JOINTS):
            eb = data.edit_bones.new(joint)
            eb.head, eb.tail = pos[j], _tail(joint, pos)
            eb.roll = 0.0
            p = skeleton.PARENTS[j]
            if p >= 0:
                eb.parent = edit[p]
                eb.use_connect = False
            edit.append(eb)
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
        view_layer.objects.active = previous if previous is not None else obj
    for pb in obj.pose.bones:
        pb.rotation_mode = "QUATERNION"
    data.display_type = "STICK"
    if mesh:
        _body(obj, pos, collection)
    return obj


def _body(arm, pos, collection):
    me = bpy.data.meshes.new(arm.name + " Body")
    bm = bmesh.new()
    deform = bm.verts.layers.deform.verify()
    for g, joint in enumerate(skeleton.JOINTS):
        head, tail = pos[g], _tail(joint, pos)
        r = RADIUS[joint]
        if joint == "head":
            made = bmesh.ops.create_uvsphere(bm, u_segments=16, v_segments=8, radius=r,
                                              matrix=Matrix.Translation((head + tail) / 2))
        else:
            axis = tail - head
            rot = Vector((0.0, 0.0, 1.0)).rotation_difference(axis.normalized()).to_matrix().to_4x4()
            made = bmesh.ops.create_cone(bm, cap_ends=True, segments=12, radius1=r, radius2=r * 0.85,
                                         depth=axis.length, matrix=Matrix.Translation((head + tail) / 2) @ rot)
        for v in made["verts"]:
            v[deform][g] = 1.0
    bm.to_mesh(me)
    bm.free()
    body = bpy.data.objects.new(me.name, me)
    collection.objects.link(body)
    for joint in skeleton.JOINTS:
        body.vertex_groups.new(name=joint)
    body.parent = arm
    mod = body.modifiers.new("Armature", "ARMATURE")
    mod.object = arm
    return body
