"""The venv's `dualpose` program: bpy as a module, the extension from this checkout."""
import os
import sys


def main():
    import bpy  # noqa: F401  (loads Blender before the extension registers)

    from .. import register, unregister
    register()
    try:
        from .cli import main as cli_main
        code = cli_main(sys.argv[1:])
    finally:
        unregister()
    # bpy's module teardown at interpreter exit can crash; our work is done and flushed.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
