"""Blender glue: registers properties, operators, panels and the CLI command.

Submodules load inside register(), so the bpy-free `addon.devices` imports
without Blender.
"""
_cli_handle = None
_unregister_classes = None


def _cli(argv):
    from . import cli
    return cli.main(argv)


def register():
    global _cli_handle, _unregister_classes
    import bpy

    from . import operators, panel, preferences, props, torch_env
    register_classes, _unregister_classes = bpy.utils.register_classes_factory(
        props.CLASSES + preferences.CLASSES + operators.CLASSES + panel.CLASSES)
    register_classes()
    props.register()
    torch_env.add_user_site()
    _cli_handle = bpy.utils.register_cli_command("dualpose", _cli)


def unregister():
    global _cli_handle, _unregister_classes
    import bpy

    from . import props
    if _cli_handle is not None:
        bpy.utils.unregister_cli_command(_cli_handle)
        _cli_handle = None
    props.unregister()
    if _unregister_classes is not None:
        _unregister_classes()
        _unregister_classes = None
