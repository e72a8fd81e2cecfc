"""Issue 33, items 8, 13, 14 and 16: Blender's extension policy (the network permission and
online access before Install PyTorch downloads), live's port map read from the model's own
layout, the calibration message naming the real hold, and `replay --bvh` quiet without --verbose."""
import math
import pathlib
import subprocess
import sys
import tomllib

import bpy
import pytest
import torch
from cli_helpers import cli
from dualpose.addon.core import calibration, portmap, session, torch_env
from dualpose.addon.core.protocols import Packet, RawSample
from dualpose.model.base import skeleton
from dualpose.model.base.errors import DualPoseError
from dualpose.model.base.rotations import euler_to_matrix, matrix_to_quat
from dualpose.model.network import checkpoint, networks
from dualpose.model.network.direct import DirectPredictor
from dualpose.model.network.posemodel import PoseModel

ROOT = pathlib.Path(__file__).resolve().parents[1]
DUALPOSE = pathlib.Path(sys.executable).parent / "dualpose"

pytestmark = pytest.mark.usefixtures("registered")


# --- item 8: the network permission, and online access before any download ----------------------

def test_manifest_declares_network_and_blenders_tool_validates_it(capsys):
    manifest = tomllib.loads((ROOT / "blender_manifest.toml").read_text())
    reason = manifest["permissions"].get("network", "")
    assert "PyTorch" in reason, manifest["permissions"]
    rc, out, err = cli(capsys, "validate", "--json")   # Blender's own blender_ext.py, strict
    assert rc == 0, err


@pytest.fixture
def online(monkeypatch):
    """Set Allow Online Access (bpy.app.online_access follows it when no --online-mode /
    --offline-mode overrides it); pip replaced by a harmless child that leaves a mark."""
    system = bpy.context.preferences.system
    assert not bpy.app.online_access_override
    monkeypatch.setattr(system, "use_online_access", system.use_online_access)   # restored afterwards
    started = []

    def command(target):
        mark = pathlib.Path(target) / "pip-ran"
        started.append(mark)
        return [sys.executable, "-c", f"open({str(mark)!r}, 'w').close()"]

    monkeypatch.setattr(torch_env, "pip_install_command", command)

    def set_to(value):
        system.use_online_access = value
        assert bpy.app.online_access is value
        return started
    return set_to


def test_install_torch_runs_pip_only_while_online_access_is_on(online):
    import time
    started = online(False)
    with pytest.raises(RuntimeError) as info:
        bpy.ops.dualpose.install_torch()
    message = str(info.value)
    assert "online access is off" in message and "Allow Online Access" in message and "--online-mode" in message
    assert len(message.strip().splitlines()) == 1 and not started   # nothing ran
    online(True)
    assert bpy.ops.dualpose.install_torch() == {"RUNNING_MODAL"}
    assert len(started) == 1
    end = time.monotonic() + 60
    while not started[0].exists() and time.monotonic() < end:
        time.sleep(0.05)
    assert started[0].exists()


def test_offline_mode_on_the_command_line_is_named():
    with pytest.raises(DualPoseError, match="started with --offline-mode"):
        torch_env.check_online(False, overridden=True)
    torch_env.check_online(True, overridden=True)   # --online-mode


# --- item 13: the port map reads the model's sites ---------------------------------------------

@pytest.fixture(scope="module")
def model8(tmp_path_factory):
    """An untrained 8-sensor checkpoint, saved as training saves one."""
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("m8") / "m8.pt"
    return checkpoint.save(path, PoseModel(networks.model_config(arch="seq", layers=1, sensors=8),
                                           skeleton.layout(8)))


def test_live_binds_eight_ports_to_an_eight_sensor_model(model8):
    """Found: `--model m8.pt` with 8 ports said "8 port(s) for 6 sites"."""
    from dualpose.addon.cli import parse
    ports = [f"/dev/ttyDP{i}" for i in range(8)]
    args = parse(["live", "--model", str(model8)] + [a for p in ports for a in ("--port", p)])
    assert not isinstance(args, int), "usage error"
    assert args.sites == list(skeleton.layout(8))
    assert args.bound == {p: k for k, p in enumerate(ports)}


def test_a_wrong_port_count_names_the_models_sites_before_torch_loads(model8):
    """Six ports for the 8-sensor model: one usage line naming its 8 sites, with torch and bpy
    unimportable (the check reads the checkpoint's sites without them)."""
    code = ("import runpy, sys\nsys.modules['torch'] = sys.modules['bpy'] = None\n"
            "sys.argv = [sys.argv[0]] + sys.argv[1:]\n"
            f"runpy.run_path({str(DUALPOSE)!r}, run_name='__main__')\n")
    argv = ["live", "--model", str(model8)] + ["--port", "/dev/null"] * 6
    proc = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=60)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr[-2000:]
    assert "6 port(s) for 8 sites" in lines[0] and "left_upper_arm" in lines[0], lines[0]


@pytest.mark.parametrize("legacy", [False, True])
def test_an_eight_sensor_model_drives_live_over_eight_ports(capsys, model8, tmp_path, legacy):
    """The whole run, in-process, over 8 emulated WitMotion ports. legacy: a checkpoint in torch's
    old (non-zip) format, whose sites the usage check cannot read: the run reads them instead."""
    import json

    from dualpose.addon.core.devices.emulator import Emulator
    from dualpose.addon.core.sim import emulate
    path = model8
    if legacy:
        path = tmp_path / "legacy.pt"
        torch.save(torch.load(model8, weights_only=True), path, _use_new_zipfile_serialization=False)
        assert portmap.model_sites(path) is None
    sites = list(skeleton.layout(8))
    emu = Emulator([emulate.pose_readings(sites, "tpose")], "witmotion", per_sensor_ports=True, loop=True)
    ports = emu.open()
    emu.start()
    try:
        rc, out, err = cli(capsys, "live", "--model", path, "--calibrate", "none", "--seconds", "0.5", "--json",
                           *[a for p in ports for a in ("--port", p)])
    finally:
        emu.stop()
    assert rc == 0, err[-2000:]
    assert list(json.loads(out.strip().splitlines()[-1])["frames_received"]) == sites


def test_model_sites_of_a_file_that_is_no_checkpoint_is_none(tmp_path):
    (tmp_path / "x.pt").write_bytes(b"not a zip")
    assert portmap.model_sites(tmp_path / "x.pt") is None   # the full load names the problem later
    assert portmap.model_sites(tmp_path / "missing.pt") is None


# --- item 14: the calibration message names the hold that was asked for -------------------------

def _sample(z_deg):
    q = matrix_to_quat(euler_to_matrix(torch.tensor([0.0, 0.0, math.radians(z_deg)], dtype=torch.float64)))
    return RawSample(tuple(q.tolist()), (0.0, 0.0, calibration.G), (0.0, 0.0, 0.0))


@pytest.mark.parametrize("hold", [1.25, 0.5])
def test_a_moving_hold_names_its_real_length(hold):
    """Found: "hold the pose still for the whole 2 s" whatever --hold was."""
    sites = list(skeleton.layout(6))
    s = session.LiveSession(DirectPredictor(sites), sites)
    s.calibrate(0.0, "tpose", hold, 0.0, "none")
    for k in range(int(hold * 60) + 3):   # the pelvis turns 1 degree a tick: far past the limit
        t = k / 60
        s.step(t, [Packet(i, _sample(k if i == 0 else 0.0), t) for i in range(6)])
    assert s.failure and "pelvis sensor turned" in s.failure, s.failure
    assert f"for the whole {hold:g} s" in s.failure, s.failure


# --- item 16: replay --bvh keeps Blender's importer quiet unless --verbose ----------------------

@pytest.mark.slow
def test_replay_bvh_prints_the_importers_lines_only_with_verbose(mocap):
    """Over the real CLI: the importer writes at C level, so the process's own stdout and stderr.
    With --verbose the lines come (on stderr): the check can see them."""
    bvh = mocap / "cmu_cgspeed_mb" / "02_01.bvh"
    for verbose in (False, True):
        argv = [str(DUALPOSE), "replay", "--bvh", str(bvh), "--seconds", "0.2"] + (["--verbose"] * verbose)
        proc = subprocess.run(argv, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-2000:]
        out = proc.stdout.splitlines()
        assert len(out) == 1 and out[0].startswith("/dev/pts/"), proc.stdout[-2000:]   # hub-bin: its one port
        chatter = [line for line in proc.stderr.splitlines() if "parsing bvh" in line or "zero length" in line]
        assert bool(chatter) is verbose, (verbose, proc.stderr[-2000:])
        assert "replayed" in proc.stderr
