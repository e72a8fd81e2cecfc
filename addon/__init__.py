"""Blender glue: registers properties, operators, panels and the CLI command."""
import bpy

from . import panel, preferences, torch_env

_register_classes, _unregister_classes = bpy.utils.register_classes_factory(
    preferences.CLASSES + panel.CLASSES)
_cli_handle = None


def _cli(argv):
    from . import cli
    return cli.main(argv)


def register():
    global _cli_handle
    _register_classes()
    torch_env.add_user_site()
    _cli_handle = bpy.utils.register_cli_command("dualpose", _cli)


def unregister():
    global _cli_handle
    if _cli_handle is not None:
        bpy.utils.unregister_cli_command(_cli_handle)
        _cli_handle = None
    _unregister_classes()
