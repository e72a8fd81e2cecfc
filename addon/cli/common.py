"""Small helpers shared by the subcommand modules."""
import math
import pathlib

from ...model.errors import DualPoseError


def add_json_flag(parser):
    parser.add_argument("--json", action="store_true", help="print a JSON summary as the last line")


def existing_file(path):
    p = pathlib.Path(path)
    if not p.is_file():
        raise DualPoseError(f"file not found: {p}")
    return p


def strict_json(value):
    """value with every non-finite float replaced by None (strict JSON parsers reject NaN/Infinity)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    return value
