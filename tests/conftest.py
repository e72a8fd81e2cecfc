"""Headless test harness: real bpy, isolated user folders, real mocap data."""
import os
import pathlib
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parents[1]

# Blender's user folders must point into a temporary home before bpy loads.
_HOME = pathlib.Path(tempfile.mkdtemp(prefix="dualpose-home-"))
os.environ["HOME"] = str(_HOME)
for key, sub in (("BLENDER_USER_CONFIG", "config"), ("BLENDER_USER_SCRIPTS", "scripts"),
                 ("BLENDER_USER_DATAFILES", "datafiles"), ("BLENDER_USER_EXTENSIONS", "extensions"),
                 ("BLENDER_USER_RESOURCES", "resources")):
    os.environ[key] = str(_HOME / sub)
    (_HOME / sub).mkdir(parents=True, exist_ok=True)

import pytest  # noqa: E402


def mocap_root():
    env = os.environ.get("DUALPOSE_MOCAP")
    return pathlib.Path(env) if env else ROOT.parent / "shared" / "mocap"


@pytest.fixture(scope="session")
def mocap():
    """The shared mocap folder; a failure instead of a skip when CI=true."""
    root = mocap_root()
    if not root.is_dir():
        msg = f"mocap data not found at {root}; set DUALPOSE_MOCAP"
        if os.environ.get("CI") == "true":
            pytest.fail(msg)
        pytest.skip(msg)
    return root


@pytest.fixture(scope="module")
def registered():
    """The extension registered for a module's tests (as Blender does at start-up)."""
    import dualpose
    dualpose.register()
    yield
    dualpose.unregister()


@pytest.fixture(scope="session")
def extension_zip(tmp_path_factory):
    """The extension zip, built once per run by `dualpose build` (Blender's own tool)."""
    import json
    import subprocess
    out = tmp_path_factory.mktemp("dist")
    dualpose_bin = pathlib.Path(sys.executable).parent / "dualpose"
    proc = subprocess.run([str(dualpose_bin), "build", "--out", str(out), "--json"], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="session")
def cmu_clip(mocap):
    """One synthesized CMU clip (cgspeed 02_01, a walk, six sensors), shared by the whole run."""
    import bpy
    import dualpose
    ours = "dualpose" not in bpy.types.Object.bl_rna.properties   # a module may have registered already
    if ours:
        dualpose.register()
    try:
        from dualpose.addon.blender import sources
        clip = sources.clip_from_bvh(mocap / "cmu_cgspeed_mb" / "02_01.bvh", 6)
    finally:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        if ours:
            dualpose.unregister()
    return clip


@pytest.fixture
def scene():
    """A factory-settings, empty scene for each test."""
    import bpy
    bpy.ops.wm.read_factory_settings(use_empty=True)
    yield bpy.context.scene
    bpy.ops.wm.read_factory_settings(use_empty=True)


@pytest.fixture(scope="session")
def python():
    return sys.executable
