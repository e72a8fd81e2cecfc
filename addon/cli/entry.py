"""The venv's `dualpose` program: bpy as a module, the extension from this checkout.

The arguments parse first, with neither bpy nor torch loaded: --help and a usage error answer
in a fraction of a second; Blender loads only for a command that will run and needs it."""
import os
import sys


def _exit(code):
    # bpy's module teardown at interpreter exit can crash; our work is done and flushed.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def main():
    from . import parse, run
    args = parse(sys.argv[1:])
    if isinstance(args, int):
        _exit(args)
    if not getattr(args, "blender", True):   # `info`: no Blender to load
        _exit(run(args))
    import bpy  # noqa: F401  (Blender first: bpy_extras and the add-on's modules need it loaded)

    from ... import register, unregister
    register()
    try:
        code = run(args)
    finally:
        unregister()
    _exit(code)
