"""Real mocap imports in headless Blender."""
import bpy


def test_cmu_bvh_imports(scene, mocap):
    path = mocap / "cmu_cgspeed_mb" / "02_01.bvh"
    bpy.ops.import_anim.bvh(filepath=str(path), update_scene_fps=True, update_scene_duration=True)
    arm = bpy.context.active_object
    assert arm.type == "ARMATURE"
    assert len(arm.data.bones) == 31
    frames = _header_frames(path)
    start, end = arm.animation_data.action.frame_range
    assert (int(start), int(end)) == (1, frames)
    assert scene.render.fps == 120


def _header_frames(path):
    with open(path) as f:
        for line in f:
            if line.startswith("Frames:"):
                return int(line.split()[1])
    raise AssertionError("no Frames: line")
