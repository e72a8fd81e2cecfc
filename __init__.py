"""DualPose: animate avatars from six IMUs (a Blender extension).

`register`/`unregister` import the Blender glue lazily, so `dualpose.model`
imports where only torch is installed.
"""


def register():
    from . import addon
    addon.register()


def unregister():
    from . import addon
    addon.unregister()
