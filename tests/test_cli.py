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
    proc = run("info", "--no-such-flag")   # one line: the problem and where the usage is
    assert proc.returncode == 2 and proc.stderr.strip().splitlines() == [
        "dualpose: error: unrecognized arguments: --no-such-flag (see dualpose --help)"]


def test_help_exits_0():
    proc = run("--help")
    assert proc.returncode == 0 and "info" in proc.stdout
    assert run("build", "--help").returncode == 0


def test_build_writes_zip(extension_zip):
    assert pathlib.Path(extension_zip["zip"]).is_file() and extension_zip["bytes"] > 10_000


def test_validate():
    assert run("validate").returncode == 0




BLOCK_TORCH = (
    "import sys\n"
    "class Block:\n"
    "    def find_spec(self, name, path=None, target=None):\n"
    "        if name.split('.')[0] == 'torch':\n"
    "            raise ImportError('no torch here')\n"
    "sys.meta_path.insert(0, Block())\n"
)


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
