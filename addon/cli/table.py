"""`dualpose table`: reproduce Table 1 and the sensor-scarcity study, with SVG charts."""
import pathlib
import sys

from ..core import torch_env
from .common import add_json_flag


def add_parser(sub):
    p = sub.add_parser("table", help="train and evaluate BiRNN, Seq 1/3/6, DA 1/3/6 (Table 1) and the scarcity study")
    p.add_argument("--data", nargs="+", default=["runs/data/cmu12"], metavar="DIR",
                   help="dataset folders synthesized with --layout 12 (default: runs/data/cmu12)")
    p.add_argument("--out", default="runs/table", help="folder for checkpoints and results")
    p.add_argument("--png", metavar="FILE",
                   help="SVG chart of Table 1, and the scarcity chart next to it (*-scarcity.svg); "
                        "a name not ending in .svg (table1.png) is written as the .svg beside it")
    p.add_argument("--quick", action="store_true", help="tiny training runs (for tests)")
    p.add_argument("--no-scarcity", action="store_true", help="skip the BiRNN 8/10/12-sensor runs")
    add_json_flag(p)
    p.set_defaults(run=run)


def run(args):
    torch_env.require_torch()
    import json

    from ...model.training import table

    def progress(i, n, name):
        sys.stderr.write(f"table: model {i + 1}/{n} ({name})\n")
        sys.stderr.flush()

    result = table.run(args.data, args.out, quick=args.quick, scarcity=not args.no_scarcity, progress=progress)
    print(table.format_table(result))
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.json").write_text(json.dumps(result, indent=2))
    if args.png:
        from ..formats import charts
        result["png"] = [str(p) for p in charts.table_charts(result, args.png)]   # key kept: the JSON shape
        if not args.json:
            print("charts: " + ", ".join(result["png"]))
    return result
