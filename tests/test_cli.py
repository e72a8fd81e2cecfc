"""The venv's `dualpose` program: exit codes, --json, and import without bpy."""
import json
import pathlib
import subprocess
import sys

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
    proc = run("info", "--no-such-flag")
    assert proc.returncode == 2 and "usage" in proc.stderr


def test_help_exits_0():
    proc = run("--help")
    assert proc.returncode == 0 and "info" in proc.stdout
    assert run("build", "--help").returncode == 0


def test_build_writes_zip(tmp_path):
    proc = run("build", "--out", str(tmp_path), "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert pathlib.Path(summary["zip"]).is_file() and summary["bytes"] > 10_000


def test_validate():
    assert run("validate").returncode == 0


def test_model_imports_without_bpy(tmp_path):
    # A meta-path hook makes `import bpy` fail, as on a GPU box with only torch.
    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('bpy', 'mathutils'):\n"
        "            raise ImportError('no bpy here')\n"
        "sys.meta_path.insert(0, Block())\n"
        "import dualpose, dualpose.model.skeleton, dualpose.model.rotations\n"
        "try:\n"
        "    import bpy\n"
        "except ImportError:\n"
        "    print('ok')\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "ok"
