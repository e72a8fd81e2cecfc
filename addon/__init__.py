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

    from . import model_operators, operators, panel, preferences, props, torch_env
    from .live import operators as live_ops
    from .live import panel as live_panel
    from .live import settings as live_settings
    # Parents before children: the sub-panels need DUALPOSE_PT_main first.
    register_classes, _unregister_classes = bpy.utils.register_classes_factory(
        props.CLASSES + model_operators.CLASSES + preferences.CLASSES + operators.CLASSES + panel.CLASSES
        + live_settings.CLASSES + live_ops.CLASSES + live_panel.CLASSES)
    register_classes()
    props.register()
    model_operators.register()
    live_settings.register()
    torch_env.add_user_site()
    _cli_handle = bpy.utils.register_cli_command("dualpose", _cli)


def unregister():
    global _cli_handle, _unregister_classes
    import bpy

    from . import model_operators, props
    from .live import settings as live_settings
    if _cli_handle is not None:
        bpy.utils.unregister_cli_command(_cli_handle)
        _cli_handle = None
    live_settings.unregister()
    model_operators.unregister()
    props.unregister()
    if _unregister_classes is not None:
        _unregister_classes()
        _unregister_classes = None
