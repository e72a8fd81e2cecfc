"""The one place that talks to Blender's slotted-action API (4.4+ and 5.0).

`action.fcurves` is gone in 5.0; channels live in a channelbag per slot.
Keys are written in bulk (keyframe_points.add + foreach_set).
"""
import bisect
from array import array

from bpy_extras import anim_utils

from ..core.options import BAKE_MODES  # noqa: F401 (re-exported for bake)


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


def sample(fcurve, frames):
    """Values [T] at the integer frames `frames` (consecutive): straight from the keys
    when the curve has one key on every frame of its range, else by evaluating it."""
    n = len(fcurve.keyframe_points)
    if n >= len(frames) and len(frames) > 8:   # a few frames: evaluating beats reading every key
        co = array("f", bytes(8 * n))
        fcurve.keyframe_points.foreach_get("co", co)
        import torch
        keys = torch.frombuffer(co, dtype=torch.float32).view(n, 2)
        x = keys[:, 0]
        lo = int(round(float(x[0])))
        first = frames[0] - lo
        if first >= 0 and first + len(frames) <= n and float((x[1:] - x[:-1] - 1).abs().max()) < 1e-3 \
                and abs(float(x[0]) - lo) < 1e-3:
            return keys[first:first + len(frames), 1]
    import torch  # loaded on use: the UI registers without torch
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


def _coordinates(fc):
    """(keyframe_points, count, flat [frame, value, ...] array), read in one bulk call."""
    points = fc.keyframe_points
    count = len(points)
    co = array("f", bytes(8 * count))
    if count:
        points.foreach_get("co", co)
    return points, count, co


def remove_keys(fc, lo, hi):
    """Delete the keys with lo <= frame <= hi; the others keep every attribute (one bulk rewrite)."""
    points, count, co = _coordinates(fc)
    if not count:
        return
    xs = co[0::2]
    a, b = bisect.bisect_left(xs, lo), bisect.bisect_right(xs, hi)
    if a == b:
        return
    if b - a <= 4:   # a few keys: remove them one by one
        for i in reversed(range(a, b)):
            points.remove(points[i], fast=True)
        return
    kept = {}
    for name, width, code in _KEEP:
        buf = co if name == "co" else array(code, bytes(4 * width * count))
        if name != "co":
            points.foreach_get(name, buf)
        kept[name] = buf[:a * width] + buf[b * width:]
    points.clear()
    points.add(count - (b - a))
    for name, _, _ in _KEEP:
        points.foreach_set(name, kept[name])


def hold_after(fc, frame):
    """Drop every key after `frame`, keeping the curve's value there: a key at `frame` holds it
    (the keys up to `frame` keep all their attributes; rewritten in bulk)."""
    points, count, co = _coordinates(fc)
    if not count:
        return
    xs = co[0::2]
    keep = bisect.bisect_right(xs, frame + 1e-4)
    if keep == count:
        return
    held = keep == 0 or abs(xs[keep - 1] - frame) > 1e-4
    value = fc.evaluate(frame)
    old = {}
    for name, width, code in _KEEP:
        buf = array(code, bytes(4 * width * count))
        points.foreach_get(name, buf)
        old[name] = buf[:keep * width]
    if held:   # a new key at the frame, like the one before it
        old["co"] += array("f", (frame, value))
        old["handle_left"] += array("f", (frame, value))
        old["handle_right"] += array("f", (frame, value))
        interp = old["interpolation"]
        old["interpolation"] += array("i", [interp[-1] if len(interp) else _interp_ids()["LINEAR"]])
        old["handle_left_type"] += array("i", [_handle_id("AUTO_CLAMPED")])
        old["handle_right_type"] += array("i", [_handle_id("AUTO_CLAMPED")])
        old["easing"] += array("i", [_easing_id("AUTO")])
    points.clear()
    points.add(len(old["co"]) // 2)
    for name, _, _ in _KEEP:
        points.foreach_set(name, old[name])
    fc.update()


def _range(points, count, frames):
    """(lo, hi): the keys with frames[0] <= frame <= frames[-1] (within 1e-4). Dense keys one frame
    apart (mocap, earlier bakes) are found in a few reads; anything else by binary search."""
    eps = 1e-4
    if count:
        lo = int(round(frames[0] - points[0].co.x))
        hi = lo + len(frames)
        if 0 <= lo and hi <= count and abs(points[lo].co.x - frames[0]) < eps \
                and abs(points[hi - 1].co.x - frames[-1]) < eps \
                and (lo == 0 or points[lo - 1].co.x < frames[0] - eps) \
                and (hi == count or points[hi].co.x > frames[-1] + eps):
            return lo, hi
    return _search(points, frames[0] - eps, True), _search(points, frames[-1] + eps, False)


def _search(points, x, left):
    """bisect_left (left) or bisect_right over the keys' frames, reading O(log n) keys."""
    a, b = 0, len(points)
    while a < b:
        m = (a + b) // 2
        km = points[m].co.x
        if km < x if left else km <= x:
            a = m + 1
        else:
            b = m
    return a


# Per-key attributes carried over for the keys that stay: (name, values per key, array type).
_KEEP = (("co", 2, "f"), ("handle_left", 2, "f"), ("handle_right", 2, "f"), ("interpolation", 1, "i"),
         ("handle_left_type", 1, "i"), ("handle_right_type", 1, "i"), ("easing", 1, "i"))


def write_keys(obj, action, data_path, index, frames, values, interpolation="LINEAR", group=None):
    """Replace the keys of one channel on [frames[0], frames[-1]] with the given ones, in bulk.

    Keys outside that range keep their frame, value, handles, interpolation and
    easing exactly (auto handles next to the new keys are recomputed by Blender).
    Keys stay sorted, so the result is: keys before, new keys, keys after, spliced
    as flat arrays and written with one foreach_set per attribute.
    """
    fc = ensure_fcurve(obj, action, data_path, index, group)
    points = fc.keyframe_points
    count, n = len(points), len(frames)
    lo, hi = _range(points, count, frames)
    if hi - lo == n or lo == count:
        # The common bakes touch only their own keys: re-baking a dense range (same key count:
        # frames, values and interpolation change) or appending after the last key (new-action
        # after the held frame). A few per-key writes beat rewriting every key's attributes;
        # the one O(keys) step left is Blender's handle update.
        append = lo == count
        if append:
            points.add(n)
        # Handles shape only Bezier segments. When none touches the range (the new keys, the key
        # before and the key after are not Bezier), the new keys get their handles on their point
        # and Blender's O(all keys) handle recompute is skipped: it is most of a bake's write time.
        recalc = interpolation == "BEZIER" or any(
            points[k].interpolation == "BEZIER" for k in (lo - 1, lo + n) if 0 <= k < len(points))
        for i, (f, v) in enumerate(zip(frames, values, strict=True)):
            p = points[lo + i]
            co = p.co
            if append or abs(co.x - f) > 1e-6:
                p.co = (f, v)
            else:
                co.y = v
            if append:
                p.handle_left_type = p.handle_right_type = "AUTO_CLAMPED"
                p.easing = "AUTO"
            if append or not recalc:
                p.handle_left = p.handle_right = (f, v)
            if p.interpolation != interpolation:
                p.interpolation = interpolation
        if recalc:
            fc.update()
        return fc

    def read(name, width, code):
        buf = array(code, bytes(4 * width * count))
        points.foreach_get(name, buf)
        return buf

    old = {"co": read("co", 2, "f")}
    # Same number of keys in the range (re-baking a dense action): only frames, values and
    # interpolation change. Otherwise every attribute is spliced.
    names = ("co", "interpolation") if hi - lo == n else [k[0] for k in _KEEP]
    old.update({name: read(name, w, code) for name, w, code in _KEEP if name in names and name != "co"})
    co = array("f", [c for pair in zip(frames, values, strict=True) for c in pair])
    new = {"co": co, "handle_left": co, "handle_right": co,
           "interpolation": array("i", [_interp_ids()[interpolation]]) * n,
           "handle_left_type": array("i", [_handle_id("AUTO_CLAMPED")]) * n,
           "handle_right_type": array("i", [_handle_id("AUTO_CLAMPED")]) * n,
           "easing": array("i", [_easing_id("AUTO")]) * n}
    if hi - lo != n:   # the key count changes: rebuild the array once
        points.clear()
        points.add(count - (hi - lo) + n)
    for name, width, _ in _KEEP:
        if name in names:
            points.foreach_set(name, old[name][:lo * width] + new[name] + old[name][hi * width:])
    fc.update()
    return fc


_ENUMS = {}


def _enum(prop, name):
    if (prop, name) not in _ENUMS:
        from bpy.types import Keyframe
        _ENUMS[prop, name] = Keyframe.bl_rna.properties[prop].enum_items[name].value
    return _ENUMS[prop, name]


def _handle_id(name):
    return _enum("handle_left_type", name)


def _easing_id(name):
    return _enum("easing", name)


_IDS = {}


def _interp_ids():
    if not _IDS:
        from bpy.types import Keyframe
        _IDS.update({i.identifier: i.value for i in Keyframe.bl_rna.properties["interpolation"].enum_items})
    return _IDS
