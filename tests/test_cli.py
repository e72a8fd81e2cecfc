"""The venv's `dualpose` program: exit codes, --json, and import without bpy."""
import json
import pathlib
import shutil
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
DUALPOSE = pathlib.Path(sys.executable).parent / "dualpose"


def run(*args):
    return subprocess.run([str(DUALPOSE), *args], capture_output=True, text=True, timeout=300)


def test_info_json():
    proc = run("info", "--json")
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout.strip().splitlines()[-1])
    for key in ("blender", "torch", "pyserial", "dualpose"):
        assert info[key], key
    assert info["blender"].startswith(("4.5", "5."))


def test_usage_errors_exit_2():
    assert run("no-such-command").returncode == 2
    proc = run("info", "--no-such-flag")   # one line: the problem and where the usage is
    assert proc.returncode == 2 and proc.stderr.strip().splitlines() == [
        "dualpose: error: unrecognized arguments: --no-such-flag (see dualpose --help)"]


def test_help_exits_0():
    proc = run("--help")
    assert proc.returncode == 0 and "info" in proc.stdout
    assert run("build", "--help").returncode == 0


@pytest.mark.slow   # 2-9 s: the fast tier stays under 3 minutes
def test_build_writes_zip_and_its_repository(extension_zip):
    """The zip is this checkout's extension (its manifest, named by its version), and the
    repository's index describes that very file: its size and its SHA-256."""
    import hashlib
    import tomllib
    import zipfile
    zip_path = pathlib.Path(extension_zip["zip"])
    manifest = tomllib.loads((ROOT / "blender_manifest.toml").read_text())
    assert zip_path.name == f"{manifest['id']}-{manifest['version']}.zip"
    assert extension_zip["bytes"] == zip_path.stat().st_size
    with zipfile.ZipFile(zip_path) as z:
        assert z.testzip() is None
        assert tomllib.loads(z.read("blender_manifest.toml").decode()) == manifest
        assert z.read("addon/data/dualpose.pt") == (ROOT / "addon" / "data" / "dualpose.pt").read_bytes()
    index = json.loads(pathlib.Path(extension_zip["index"]).read_text())
    (entry,) = [e for e in index["data"] if e["id"] == manifest["id"]]
    assert entry["version"] == manifest["version"] and entry["archive_url"].endswith(zip_path.name)
    assert entry["archive_size"] == zip_path.stat().st_size
    assert entry["archive_hash"] == "sha256:" + hashlib.sha256(zip_path.read_bytes()).hexdigest()


@pytest.mark.slow   # 6-15 s: the fast tier stays under 3 minutes
def test_validate_passes_this_checkout_and_fails_a_broken_manifest(tmp_path):
    proc = run("validate")
    assert proc.returncode == 0 and f'Success parsing TOML in "{ROOT}"' in proc.stdout, proc.stdout + proc.stderr
    # The same command on a copy whose version is no semantic version: exit 1, one line naming it.
    lines = (ROOT / "blender_manifest.toml").read_text().splitlines()
    assert sum(ln.startswith("version = ") for ln in lines) == 1
    broken = ['version = "zero"' if ln.startswith("version = ") else ln for ln in lines]
    (tmp_path / "blender_manifest.toml").write_text("\n".join(broken) + "\n")
    shutil.copytree(ROOT / "wheels", tmp_path / "wheels")
    code = ("import pathlib, sys\n"
            "from dualpose.addon.core import paths\n"
            f"paths.extension_root = lambda: pathlib.Path({str(tmp_path)!r})\n"
            "sys.argv = ['dualpose', 'validate']\n"
            "from dualpose.addon.cli.entry import main\n"
            "main()\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 1 and len(lines) == 1, proc.stdout + proc.stderr
    assert "error" in lines[0] and '"version"' in lines[0] and "'zero'" in lines[0], lines[0]




BLOCK_TORCH = (
    "import sys\n"
    "class Block:\n"
    "    def find_spec(self, name, path=None, target=None):\n"
    "        if name.split('.')[0] == 'torch':\n"
    "            raise ImportError('no torch here')\n"
    "sys.meta_path.insert(0, Block())\n"
)


@pytest.mark.slow   # 2-9 s: the fast tier stays under 3 minutes
def test_without_torch_the_extension_registers_and_commands_name_the_fix(tmp_path):
    code = BLOCK_TORCH + (
        "import os, bpy, dualpose\n"
        "dualpose.register()\n"
        "from dualpose.addon import cli\n"
            "from dualpose.addon.core import torch_env\n"
        "torch_env.torch_version = lambda: None\n"   # the venv has torch on disk; pretend it has not
        "import json\n"
        "assert hasattr(bpy.types, 'DUALPOSE_PT_main') and hasattr(bpy.ops.dualpose, 'install_torch')\n"
        "code = cli.main(['train', '--data', 'x', '--out', 'y.pt'])\n"
        "print('EXIT', code)\n"
        "os._exit(0)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert "EXIT 1" in proc.stdout, proc.stdout + proc.stderr[-2000:]
    assert "needs PyTorch" in proc.stderr and "Install PyTorch" in proc.stderr


# --- start-up: the arguments parse before Blender or torch loads (issue 23, item 8) -------------

BLOCK_HEAVY = (
    "import sys, time\n"
    "T0 = time.perf_counter()\n"
    "import importlib.util\n"
    "class Block:\n"   # found (as on disk) but never executed: finding is fine, loading is not
    "    def find_spec(self, name, path=None, target=None):\n"
    "        if name.split('.')[0] in ('bpy', 'torch', 'bpy_extras', 'mathutils', 'numpy'):\n"
    "            return importlib.util.spec_from_loader(name, self)\n"
    "    def create_module(self, spec):\n"
    "        raise ImportError('loaded ' + spec.name)\n"
    "sys.meta_path.insert(0, Block())\n"
    "sys.argv = [sys.argv[0]] + sys.argv[1:]\n"
    "import runpy\n"
    "runpy.run_path({launcher!r}, run_name='__main__')\n"
)


def _light(*args):
    """The venv's dualpose program with bpy and torch unimportable: what runs must not need them."""
    code = BLOCK_HEAVY.format(launcher=str(DUALPOSE))
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("argv, rc", [
    (("--help",), 0), (("bake", "--help"), 0), (("info", "--no-such-flag"), 2), (("no-such-command",), 2),
    (("bake", "--bvh", "x.bvh", "--out", "o.blend"), 2), (("live",), 2), (("info", "--json"), 0),
])
def test_help_usage_errors_and_info_load_neither_bpy_nor_torch(argv, rc):
    proc = _light(*argv)
    assert proc.returncode == rc, proc.stderr[-2000:]
    assert "loaded " not in proc.stderr and "Traceback" not in proc.stderr, proc.stderr[-2000:]


@pytest.mark.slow   # wall-clock budgets: the fast tier decides nothing by the clock
def test_help_and_info_answer_fast():
    """The budget: --help and usage errors <= 0.5 s, info <= 2 s (a loaded machine gets 2x)."""
    import time
    for argv, budget in ((("--help",), 0.5), (("bake", "--bvh", "x", "--out", "o.blend"), 0.5),
                         (("live",), 0.5), (("info", "--json"), 2.0)):
        best = float("inf")
        for _ in range(3):   # the best of three: the host's other work is not ours
            t0 = time.perf_counter()
            run(*argv)
            best = min(best, time.perf_counter() - t0)
        assert best <= 2 * budget, (argv, best)


@pytest.mark.slow   # 6-15 s: the fast tier stays under 3 minutes
def test_info_devices_match_torch():
    """info's devices, found without importing torch, are the ones torch itself reports."""
    proc = run("info", "--json")
    info = json.loads(proc.stdout.strip().splitlines()[-1])
    code = ("import torch, json; d = ['cpu'] + (['cuda'] if torch.cuda.is_available() else [])"
            " + (['mps'] if torch.backends.mps.is_available() else []); print(json.dumps(d))")
    truth = json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                      timeout=300).stdout)
    assert info["devices"] == truth


# --- usage errors exit 2 before any work (issue 23, item 7) -------------------------------------

@pytest.mark.parametrize("argv, words", [
    (("bake", "--bvh", "x.bvh", "--out", "o.blend"), ["--frame", "--range"]),
    (("bake", "--bvh", "x.bvh", "--take", "t.take", "--out", "o.blend"), ["--take needs --range"]),
    (("live",), ["no port given"]),
    (("replay", "--bvh", "x.bvh", "--protocol", "witmotion", "--ports", "1"), ["--ports 6"]),
    (("live", "--port", "a", "--ids", "x"), ["--ids"]),
])
def test_usage_rules_exit_2_at_once(argv, words):
    # No Blender, no torch: loading either fails the command (so the rule is checked before any
    # work); how fast that is, is test_help_and_info_answer_fast's budget (slow tier).
    proc = _light(*argv)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr[-2000:]
    assert all(w in lines[0] for w in words) and "loaded " not in proc.stderr, lines[0]


def test_training_defaults_have_one_source():
    """The CLI's and the UI's training defaults are the Recipe's own (issue 33, item 21)."""
    import bpy  # noqa: F401  (the UI's property groups)
    from dualpose.addon.cli import parse
    from dualpose.addon.ui import props
    from dualpose.model.training.recipe import Recipe
    args = parse(["train", "--data", "clips", "--out", "m.pt"])
    assert Recipe.from_args(args) == Recipe()
    settings = props.DualPoseSettings.__annotations__
    assert settings["epochs"].keywords["default"] == Recipe.epochs
    assert settings["layers"].keywords["default"] == str(Recipe.layers)
    assert settings["arch"].keywords["default"] == Recipe.arch
    assert Recipe().root == "imu"   # the model config's own value for the IMU root branch
