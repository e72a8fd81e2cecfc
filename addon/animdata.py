"""The one place that talks to Blender's slotted-action API (4.4+ and 5.0).

`action.fcurves` is gone in 5.0; channels live in a channelbag per slot.
Keys are written in bulk (keyframe_points.add + foreach_set).
"""
from array import array

import torch
from bpy_extras import anim_utils


def action_of(obj):
    ad = obj.animation_data
    return ad.action if ad else None


def slot_for(obj, action):
    """The slot that animates obj in action: its assigned slot, else the first one for objects."""
    ad = obj.animation_data
    if ad and ad.action == action and ad.action_slot:
        return ad.action_slot
    for slot in action.slots:
        if slot.target_id_type == "OBJECT":
            return slot
    return None


def fcurves(obj, action=None):
    action = action or action_of(obj)
    if action is None:
        return []
    slot = slot_for(obj, action)
    bag = anim_utils.action_get_channelbag_for_slot(action, slot) if slot else None
    return list(bag.fcurves) if bag else []


def key_values(fcurve):
    """(frames, values) of an F-curve's keys, read in bulk."""
    n = len(fcurve.keyframe_points)
    co = [0.0] * (2 * n)
    fcurve.keyframe_points.foreach_get("co", co)
    return co[0::2], co[1::2]


def sample(fcurve, frames):
    """Values [T] at the integer frames `frames` (consecutive): straight from the keys
    when the curve has one key on every frame of its range, else by evaluating it."""
    n = len(fcurve.keyframe_points)
    if n >= len(frames):
        co = array("f", bytes(8 * n))
        fcurve.keyframe_points.foreach_get("co", co)
        keys = torch.frombuffer(co, dtype=torch.float32).view(n, 2)
        x = keys[:, 0]
        lo = int(round(float(x[0])))
        first = frames[0] - lo
        if first >= 0 and first + len(frames) <= n and float((x[1:] - x[:-1] - 1).abs().max()) < 1e-3 \
                and abs(float(x[0]) - lo) < 1e-3:
            return keys[first:first + len(frames), 1]
    return torch.tensor([fcurve.evaluate(f) for f in frames])


def ensure_fcurve(obj, action, data_path, index, group=None):
    """The F-curve for obj's channel in action (created in obj's slot), grouped like Blender's own keys."""
    ensure = action.fcurve_ensure_for_datablock
    if group and "group_name" in type(action).bl_rna.functions["fcurve_ensure_for_datablock"].parameters:
        return ensure(obj, data_path, index=index, group_name=group)   # 5.0
    fc = ensure(obj, data_path, index=index)
    if group and fc.group is None:   # 4.5: group through the slot's channelbag
        bag = anim_utils.action_get_channelbag_for_slot(action, slot_for(obj, action))
        fc.group = bag.groups.get(group) or bag.groups.new(group)
    return fc


def write_keys(obj, action, data_path, index, frames, values, interpolation="LINEAR", group=None):
    """Replace the keys of one channel on [frames[0], frames[-1]] with the given ones, in bulk.

    Keys outside that range keep their frame, value, interpolation and handles.
    """
    fc = ensure_fcurve(obj, action, data_path, index, group)
    points = fc.keyframe_points
    lo, hi = frames[0] - 1e-4, frames[-1] + 1e-4
    for i in reversed(range(len(points))):   # few keys fall inside the range
        if lo <= points[i].co.x <= hi:
            points.remove(points[i], fast=True)
    kept = len(points)
    saved = {attr: _get(points, attr, width) for attr, width in _ATTRS}
    points.add(len(frames))
    new_co = [c for pair in zip(frames, values, strict=True) for c in pair]
    ids = _interp_ids()
    fill = {"co": new_co, "handle_left": new_co, "handle_right": new_co,
            "interpolation": [ids[interpolation]] * len(frames),
            "handle_left_type": [_handle_id("AUTO_CLAMPED")] * len(frames),
            "handle_right_type": [_handle_id("AUTO_CLAMPED")] * len(frames)}
    for attr, _ in _ATTRS:
        points.foreach_set(attr, saved[attr] + fill[attr])
    fc.update()
    assert len(points) == kept + len(frames)
    return fc


_ATTRS = (("co", 2), ("handle_left", 2), ("handle_right", 2), ("interpolation", 1),
          ("handle_left_type", 1), ("handle_right_type", 1))


def _get(points, attr, width):
    out = [0.0 if width == 2 else 0] * (len(points) * width)
    points.foreach_get(attr, out)
    return out


def _enum_ids(prop):
    from bpy.types import Keyframe
    return {i.identifier: i.value for i in Keyframe.bl_rna.properties[prop].enum_items}


def _interp_ids():
    return _enum_ids("interpolation")


def _handle_id(name):
    return _enum_ids("handle_left_type")[name]
