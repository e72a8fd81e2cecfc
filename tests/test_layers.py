"""The layering rule, checked on the whole tree: only addon/blender, addon/ui, addon/cli (and
the extension's register()) may import Blender's modules."""
import pathlib
import subprocess
import sys

import pytest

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


@pytest.mark.slow   # 9 s: the fast tier stays under 3 minutes
def test_pure_modules_import_with_blender_blocked():
    names = pure_modules()
    assert "dualpose.addon.core.session" in names and "dualpose.model.network.networks" in names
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


# model/'s packages, lowest first: each may import only the packages before it (and itself).
MODEL_STAGES = ("base", "output", "root", "synthesis", "network", "training")


def model_imports():
    """{(importing package, imported package): [where]} over every import in model/, lazy ones
    included, read from the source (relative and absolute forms alike)."""
    import ast
    edges = {}
    for path in sorted((ROOT / "model").rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        package = ["dualpose", *parts[:-1]]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                base = package[:len(package) - node.level + 1] if node.level else []
                targets = [base + (node.module.split(".") if node.module else [])]
            elif isinstance(node, ast.Import):
                targets = [a.name.split(".") for a in node.names]
            else:
                continue
            for target in targets:
                if target[:2] == ["dualpose", "model"] and len(parts) > 2:
                    inner = target[2] if len(target) > 2 else None
                    if inner is None:   # from dualpose.model import <package>
                        inner = [a.name for a in node.names]
                    for pkg in [inner] if isinstance(inner, str) else inner:
                        edges.setdefault((parts[1], pkg), []).append(f"{path.relative_to(ROOT)}:{node.lineno}")
    return edges


def test_model_packages_import_only_the_stages_below():
    """No circle between model/'s packages: base < output < root < synthesis < network < training,
    and each imports only earlier ones. Every module sits in one of those packages."""
    flat = [p.name for p in (ROOT / "model").glob("*.py") if p.name != "__init__.py"]
    assert not flat, f"modules outside the stage packages: {flat}"
    assert {p.name for p in (ROOT / "model").iterdir() if p.is_dir() and p.name != "__pycache__"} == set(MODEL_STAGES)
    edges = model_imports()
    assert ("network", "output") in edges and ("training", "root") in edges   # the reader sees imports
    wrong = {f"{a} imports {b}": where[:3] for (a, b), where in edges.items()
             if b not in MODEL_STAGES or MODEL_STAGES.index(b) > MODEL_STAGES.index(a)}
    assert not wrong, wrong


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
