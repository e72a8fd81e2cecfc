"""Small helpers shared by the subcommand modules."""
import pathlib

from ...model.errors import DualPoseError


def add_json_flag(parser):
    parser.add_argument("--json", action="store_true", help="print a JSON summary as the last line")


def existing_file(path):
    p = pathlib.Path(path)
    if not p.is_file():
        raise DualPoseError(f"file not found: {p}")
    return p
