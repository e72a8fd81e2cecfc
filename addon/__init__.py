"""register()/unregister() of the extension: properties, operators, panels and the CLI command.

Submodules load inside register(), so the bpy-free `addon.core` imports without Blender.
"""
import sys

_cli_handle = None
_unregister_classes = None


def _cli(argv):
    from . import cli
    return cli.main(argv)


def register():
    global _cli_handle, _unregister_classes
    import bpy

    from .core import paths, torch_env
    from .ui import live_panel, ops_live, ops_model, ops_sensors, panel, preferences, props
    # Parents before children: the sub-panels need DUALPOSE_PT_main first.
    register_classes, _unregister_classes = bpy.utils.register_classes_factory(
        props.CLASSES + ops_model.CLASSES + preferences.CLASSES + ops_sensors.CLASSES + panel.CLASSES
        + ops_live.CLASSES + live_panel.CLASSES)
    register_classes()
    props.register()
    paths.set_user_root(_user_root())
    torch_env.add_user_site()
    _cli_handle = bpy.utils.register_cli_command("dualpose", _cli)


def _user_root():
    """The extension's user folder; a Blender data folder when run from a checkout."""
    import pathlib

    import bpy
    root_package = __package__.rpartition(".")[0]
    if root_package.startswith("bl_ext."):
        return pathlib.Path(bpy.utils.extension_path_user(root_package, create=True))
    return pathlib.Path(bpy.utils.user_resource("DATAFILES", path="dualpose"))


def unregister():
    global _cli_handle, _unregister_classes
    import bpy

    if _cli_handle is not None:
        bpy.utils.unregister_cli_command(_cli_handle)
        _cli_handle = None
    # Undo only what ran: a live loop exists only if its module loaded, and importing it here
    # would load torch at Blender's shutdown (atexit registration then fails).
    loop = sys.modules.get(f"{__package__}.core.loop")
    if loop is not None:
        loop.stop_current()  # no reader thread or timer outlives the add-on
    props = sys.modules.get(f"{__package__}.ui.props")
    if props is not None:
        props.unregister()
    if _unregister_classes is not None:
        _unregister_classes()
        _unregister_classes = None
