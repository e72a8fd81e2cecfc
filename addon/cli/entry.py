"""The venv's `dualpose` program: bpy as a module, the extension from this checkout.

The launcher (.ci/link-checkout writes it) imports bpy before this package loads."""
import os
import sys


def main():
    from ... import register, unregister
    register()
    try:
        from . import main as cli_main
        code = cli_main(sys.argv[1:])
    finally:
        unregister()
    # bpy's module teardown at interpreter exit can crash; our work is done and flushed.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
