"""The built zip installs into an isolated user repository, enables, and
disables/re-enables without leaving anything behind."""
import pathlib

import bpy
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
MODULE = "bl_ext.user_default.dualpose"


def blender_ext():
    return pathlib.Path(bpy.utils.system_resource("SCRIPTS")) / "addons_core/bl_pkg/cli/blender_ext.py"


@pytest.fixture(scope="module")
def zip_path(extension_zip):
    return pathlib.Path(extension_zip["zip"])


def test_zip_leaves_out_dev_files(zip_path):
    import zipfile
    names = zipfile.ZipFile(zip_path).namelist()
    assert "blender_manifest.toml" in names and "addon/__init__.py" in names
    assert any(n.startswith("wheels/pyserial-") for n in names)
    for banned in ("tests/", "docs/", ".ci/", ".venv/", "dist/"):
        assert not any(n.startswith(banned) for n in names), banned


def _state():
    timers = bpy.app.timers.is_registered
    handlers = {name: len(getattr(bpy.app.handlers, name)) for name in dir(bpy.app.handlers)
                if not name.startswith("_") and isinstance(getattr(bpy.app.handlers, name), list)}
    classes = {name for name in dir(bpy.types) if name.startswith(("DUALPOSE", "DualPose"))}
    return timers, handlers, classes


def test_install_enable_disable(scene, zip_path):
    _, handlers_before, classes_before = _state()
    assert not classes_before
    result = bpy.ops.extensions.package_install_files(
        filepath=str(zip_path), repo="user_default", enable_on_install=True)
    assert result == {"FINISHED"}
    try:
        assert MODULE in bpy.context.preferences.addons
        prefs = bpy.context.preferences.addons[MODULE].preferences
        assert prefs.bl_rna.identifier == "DualPosePreferences"
        assert prefs.device == "cpu"   # the first of the devices torch offers here; cpu is always one
        assert hasattr(bpy.types, "DUALPOSE_PT_main")
        assert bpy.types.DUALPOSE_PT_main.bl_category == "DualPose"
        assert hasattr(bpy.ops.dualpose, "install_torch")
        _, handlers_on, classes_on = _state()

        bpy.ops.preferences.addon_disable(module=MODULE)
        _, handlers_off, classes_off = _state()
        assert not classes_off, classes_off
        assert handlers_off == handlers_before

        bpy.ops.preferences.addon_enable(module=MODULE)
        _, handlers_again, classes_again = _state()
        assert classes_again == classes_on
        assert handlers_again == handlers_on
    finally:
        if MODULE in bpy.context.preferences.addons:
            bpy.ops.preferences.addon_disable(module=MODULE)
        bpy.ops.extensions.package_uninstall(repo_index=_user_repo_index(), pkg_id="dualpose")


def _user_repo_index():
    repos = bpy.context.preferences.extensions.repos
    return next(i for i, r in enumerate(repos) if r.module == "user_default")


QUIT_SCRIPT = """
import sys
import bpy
result = bpy.ops.extensions.package_install_files(filepath=sys.argv[1], repo="user_default",
                                                   enable_on_install=True)
assert result == {"FINISHED"} and "bl_ext.user_default.dualpose" in bpy.context.preferences.addons
print("ENABLED", flush=True)
# Quit as Blender does: its exit disables every add-on, calling our unregister().
"""


@pytest.mark.slow   # 3-6 s: the fast tier stays under 3 minutes
def test_quitting_blender_after_enabling_is_clean(zip_path, tmp_path):
    """Found: quitting imported torch in unregister() and raised `can't register atexit after
    shutdown`. A fresh Blender (its own user folders) installs, enables and quits."""
    import os
    import subprocess
    import sys
    env = dict(os.environ, HOME=str(tmp_path))
    for key in ("CONFIG", "SCRIPTS", "DATAFILES", "EXTENSIONS", "RESOURCES"):
        env[f"BLENDER_USER_{key}"] = str(tmp_path / key.lower())
    proc = subprocess.run([sys.executable, "-c", QUIT_SCRIPT, str(zip_path)], capture_output=True, text=True,
                          timeout=300, env=env)
    assert "ENABLED" in proc.stdout, proc.stderr[-3000:]
    assert proc.returncode == 0 and "Traceback" not in proc.stderr and "atexit" not in proc.stderr, \
        proc.stderr[-3000:]


REPO_SCRIPT = """
import sys
import bpy
prefs = bpy.context.preferences
prefs.system.use_online_access = True   # a file:// repository: nothing leaves the machine
repo = prefs.extensions.repos.new(name="Studio", module="studio", remote_url=sys.argv[1])
repo.use_remote_url = True
index = list(prefs.extensions.repos).index(repo)
assert bpy.ops.extensions.repo_sync(repo_directory=repo.directory, repo_index=index) == {"FINISHED"}
assert bpy.ops.extensions.package_install(repo_directory=repo.directory, repo_index=index, pkg_id="dualpose",
                                          enable_on_install=True) == {"FINISHED"}
assert "bl_ext.studio.dualpose" in prefs.addons and hasattr(bpy.types, "DUALPOSE_PT_main")
assert hasattr(bpy.ops.dualpose, "install_torch")
print("INSTALLED FROM", sys.argv[1], flush=True)
"""


@pytest.mark.slow   # 3-6 s: the fast tier stays under 3 minutes
def test_build_writes_a_repository_a_fresh_blender_installs_from(extension_zip, tmp_path):
    """`dualpose build` writes the zip and Blender's own index.json in one folder; a fresh
    Blender adds it as a remote repository (file://), syncs, installs and enables DualPose."""
    import json
    import os
    import subprocess
    import sys
    repo = pathlib.Path(extension_zip["repository"])
    index = json.loads((repo / "index.json").read_text())
    assert [p["id"] for p in index["data"]] == ["dualpose"]
    assert (repo / pathlib.Path(extension_zip["zip"]).name).is_file()
    env = dict(os.environ, HOME=str(tmp_path))
    for key in ("CONFIG", "SCRIPTS", "DATAFILES", "EXTENSIONS", "RESOURCES"):
        env[f"BLENDER_USER_{key}"] = str(tmp_path / key.lower())
    url = (repo / "index.json").as_uri()
    proc = subprocess.run([sys.executable, "-c", REPO_SCRIPT, url], capture_output=True, text=True, timeout=300,
                          env=env)
    assert proc.returncode == 0 and f"INSTALLED FROM {url}" in proc.stdout, (proc.stdout + proc.stderr)[-3000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
