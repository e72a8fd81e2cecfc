"""Choices shared by the command line and the UI, bpy-free so `dualpose --help` loads no Blender."""

BAKE_MODES = ("new-action", "insert", "replace")  # how a bake meets the keys already there
