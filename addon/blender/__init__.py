"""The Blender layer: the only code that imports bpy, mathutils, bmesh, gpu or blf.

Armature reading, slotted actions, sensor Empties, synthesis, mocap import, the
avatar, keying, bake, preview and live timers; sources.py holds the one BVH ->
clip, the one .blend armature lookup and the one checkpoint loader.
"""
