"""The layering rule, checked on the whole tree: only addon/blender, addon/ui, addon/cli (and
the extension's register()) may import Blender's modules."""
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
BLENDER_MODULES = ("bpy", "bpy_extras", "mathutils", "bmesh", "gpu", "blf")
BLENDER_LAYERS = ("addon/blender", "addon/ui", "addon/cli")
# The extension's register() imports bpy inside the function it is called from.
ALLOWED = {"addon/__init__.py"}


def pure_files():
    """(relative path, file) of every module outside the Blender layers."""
    for path in sorted((ROOT / "addon").rglob("*.py")) + sorted((ROOT / "model").rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if not rel.startswith(BLENDER_LAYERS) and rel not in ALLOWED:
            yield rel, path


def pure_modules():
    names = []
    for _, path in pure_files():
        parts = path.relative_to(ROOT).with_suffix("").parts
        names.append(".".join(("dualpose",) + (parts[:-1] if parts[-1] == "__init__" else parts)))
    return names


def test_pure_modules_import_with_blender_blocked():
    names = pure_modules()
    assert "dualpose.addon.core.session" in names and "dualpose.model.networks" in names
    code = (
        "import importlib, sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        f"        if name.split('.')[0] in {BLENDER_MODULES!r}:\n"
        "            raise ImportError('Blender is blocked: ' + name)\n"
        "sys.meta_path.insert(0, Block())\n"
        f"for name in {names!r}:\n"
        "    importlib.import_module(name)\n"
        "print('ok', len(sys.modules))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.startswith("ok")


def test_blender_imports_only_in_the_blender_layers():
    """A source scan, so that a lazy `import bpy` inside a function is caught too."""
    offenders = []
    for rel, path in pure_files():
        for line in path.read_text().splitlines():
            words = line.strip().split()
            if len(words) >= 2 and words[0] in ("import", "from") and words[1].split(".")[0] in BLENDER_MODULES:
                offenders.append(f"{rel}: {line.strip()}")
    assert not offenders, offenders


def test_no_paths_of_one_machine():
    """Found: .ci/run fell back to an absolute mocap path of one machine. Tracked text files name
    no absolute home, root or work folder (CI has ../shared beside the clone)."""
    import re
    import subprocess
    root = pathlib.Path(__file__).resolve().parents[1]
    files = subprocess.run(["git", "ls-files"], cwd=root, capture_output=True, text=True, check=True).stdout.split()
    pattern = re.compile(r"(?<![\w.~])/(work|root|home|Users)/")
    found = []
    for name in files:
        path = root / name
        if path.suffix in (".pt", ".png", ".zip", ".whl") or not path.is_file():
            continue
        text = path.read_bytes().decode("utf-8", errors="ignore")
        found += [f"{name}:{n}" for n, line in enumerate(text.splitlines(), 1) if pattern.search(line)]
    assert not found, found
