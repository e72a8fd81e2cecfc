"""The training child: `python -m dualpose.addon.cli.train_child ARGS` (the UI's Train Model
runs it in a child process, addon/core/train_job.py; torchrun runs it for DDP). It takes
`dualpose train`'s options, loads torch and never bpy, and prints one JSON line per update
and a last {"done": true, ...} line."""
import argparse
import json
import sys

from .options import add_train_arguments


def _line_progress(epoch, step, steps, train_loss, val_loss):
    """One JSON line per update, which the Blender operator parses."""
    print(json.dumps({"epoch": epoch, "step": step, "steps": steps, "train": train_loss, "val": val_loss}),
          flush=True)


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m dualpose.addon.cli.train_child")
    add_train_arguments(p)
    args = p.parse_args(argv)
    from ...model.base.errors import DualPoseError
    from ...model.training import train
    try:
        summary = train.run(args, progress=_line_progress)
    except DualPoseError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(json.dumps({"done": True, **{k: v for k, v in summary.items() if k != "history"}}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
