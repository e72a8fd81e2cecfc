"""`bench robustness` (issue 32): each perturbation's model of its effect, checked against a hand-computed
figure, and the bench's path (LiveSession, scoring) on a synthetic rig with no Blender and no network
(DirectPredictor: each sensor drives its segment, so a clean run is exact and a perturbation's cost
is computable by hand). The bench itself, with the bundled model and real clips, is the slow smoke test.
"""
import json
import math
import pathlib
import subprocess
import sys

import pytest
import torch
from dualpose.addon.bench import robustness as rb
from dualpose.addon.core.calibration import Calibration, angle_deg, yaw_of
from dualpose.addon.core.sim import perturb
from dualpose.model.base import fk, retarget, skeleton
from dualpose.model.base.constants import G
from dualpose.model.base.rotations import matrix_from_axis_angle, quat_to_matrix
from dualpose.model.network.direct import DirectPredictor
from dualpose.model.synthesis import placement

SITES = list(skeleton.layout(6))
OMEGA = 3.0   # rad/s: the left forearm's turn about the vertical through the elbow


def _rot(axis, angle):
    return matrix_from_axis_angle(torch.tensor(axis, dtype=torch.float64) * angle)


def _record(seconds=4.0):
    """A rig record of the canonical skeleton itself (one bone per joint, its frame the joint's canonical
    global rotation; rest = the canonical T-pose): the pelvis turning slowly, the left forearm turning at
    OMEGA about the vertical through the elbow, the right knee swinging."""
    t = torch.arange(int(seconds * 60), dtype=torch.float64) / 60
    local = torch.eye(3, dtype=torch.float64).repeat(len(t), len(skeleton.JOINTS), 1, 1)
    local[:, 0] = torch.stack([_rot((0, 0, 1), 0.3 * x) for x in t])
    local[:, skeleton.INDEX["left_elbow"]] = torch.stack([_rot((0, 0, 1), OMEGA * x) for x in t])
    local[:, skeleton.INDEX["right_knee"]] = torch.stack([_rot((1, 0, 0), 0.5 * math.sin(2 * math.pi * x)) for x in t])
    pos, glob = fk.canonical_fk(local, root=torch.stack([torch.zeros_like(t), -0.5 * t, torch.full_like(t, 1.0)], -1))
    world = torch.zeros(len(t), len(skeleton.JOINTS), 4, 4, dtype=torch.float64)
    world[..., :3, :3], world[..., :3, 3], world[..., 3, 3] = glob, pos, 1.0
    rest_head, _ = fk.canonical_fk(torch.eye(3, dtype=torch.float64).repeat(len(skeleton.JOINTS), 1, 1))
    mapped = [True] * len(skeleton.JOINTS)
    rest_rot = torch.eye(3, dtype=torch.float64).repeat(len(skeleton.JOINTS), 1, 1)
    rt = retarget.Retarget(rest_rot, rest_head, mapped)
    sensors = placement.sensor_world_rest(rt, rest_head, SITES)
    bones = [skeleton.INDEX[skeleton.SITE_SEGMENT[s]] for s in SITES]
    offsets = torch.stack([torch.linalg.inv(world_rest(rest_head[b])) @ sensors[k] for k, b in enumerate(bones)])
    return {"world": world, "fps": 60.0, "sensor_bone": bones, "offsets": offsets,
            "joint_bone": list(range(len(skeleton.JOINTS))), "mapped": mapped, "rest_rot": rest_rot,
            "rest_head": rest_head, "drop_leading": 0, "sites": SITES, "source": {"file": "08_01.bvh"}}


def world_rest(head):
    m = torch.eye(4, dtype=torch.float64)
    m[:3, 3] = head
    return m


@pytest.fixture(scope="module")
def record():
    return _record()


@pytest.fixture(scope="module")
def short():
    return _record(2.5)


@pytest.fixture(scope="module")
def clean(record):
    return perturb.synth(record)


def _sensor_positions(record, offsets):
    return (record["world"][:, record["sensor_bone"]] @ offsets)[..., :3, 3]


# --- the body and the straps -------------------------------------------------------------------


def test_moved_along_puts_each_sensor_that_far_along_its_segment(record):
    """Every sensor ends up exactly d further along its segment in the world, its frame unchanged."""
    d = 0.06
    moved = perturb.moved_along(record, d)
    shift = _sensor_positions(record, moved) - _sensor_positions(record, record["offsets"])
    for k, site in enumerate(SITES):
        j = skeleton.INDEX[skeleton.SITE_SEGMENT[site]]
        axis = record["world"][:, j, :3, :3] @ perturb.canonical_direction(j)
        assert torch.allclose(shift[:, k], d * axis, atol=1e-9), site
    assert torch.equal(moved[:, :3, :3], record["offsets"][:, :3, :3])


def test_moved_along_changes_the_acceleration_by_the_lever_arm(record, clean):
    """Synthesis at the moved point: the left forearm turns at OMEGA about the vertical through the
    elbow (and the pelvis under it at 0.3 rad/s, the same axis), so 6 cm further out its sensor reads
    (OMEGA + 0.3)² · 6 cm more centripetal acceleration."""
    k = SITES.index("left_wrist")
    moved = perturb.synth(record, offsets=perturb.moved_along(record, 0.06))
    mid = slice(30, -30)   # away from the ends, where the stencil narrows
    a0 = clean["imu"][mid, k, 9:12].double()
    a1 = moved["imu"][mid, k, 9:12].double()
    extra = (a1 - a0).norm(dim=-1)
    assert extra.mean() == pytest.approx((OMEGA + 0.3) ** 2 * 0.06, rel=0.03)
    assert torch.equal(moved["imu"][..., :9], clean["imu"][..., :9])   # the orientation is the segment's


def test_turned_about_limb_turns_the_point_and_the_frame(record):
    """A 90 deg turn: the sensor keeps its distance from the limb's axis, its outward offset turned by
    90 deg about the axis; the mount is that same turn."""
    offsets, mounts = perturb.turned_about_limb(record, 90.0)
    axes = perturb.segment_axes(record)
    for k, site in enumerate(SITES):
        o = record["offsets"][k, :3, 3]
        n = offsets[k, :3, 3]
        out0 = o - o @ axes[k] * axes[k]
        axis_point = o - skeleton.SITE_PLACEMENT[site][1] * torch.tensor(skeleton.SITE_OUTWARD[site],
                                                                        dtype=torch.float64)
        r0, r1 = o - axis_point, n - axis_point
        assert float(r1.norm()) == pytest.approx(float(r0.norm()), abs=1e-9), site
        assert float(r0 @ r1) == pytest.approx(0.0, abs=1e-9), site        # 90 deg apart
        assert float(angle_deg(mounts[k], torch.eye(3, dtype=torch.float64))) == pytest.approx(90.0, abs=1e-6)
        assert torch.allclose(mounts[k] @ axes[k], axes[k], atol=1e-12)     # about the limb
        assert out0.norm() > 0


def test_body_scale_scales_accelerations_not_rotations(record, clean):
    big = perturb.synth(record, scale=1.15)
    assert torch.allclose(big["imu"][..., 9:12], 1.15 * clean["imu"][..., 9:12], atol=1e-4)
    assert torch.allclose(big["imu"][..., :9], clean["imu"][..., :9], atol=1e-6)
    assert torch.allclose(big["imu"][..., 12:], clean["imu"][..., 12:], atol=1e-5)
    assert torch.allclose(big["rotations"], clean["rotations"], atol=1e-6)


# --- the readings --------------------------------------------------------------------------------


def test_held_pose_tilts_the_segments_by_the_degrees_asked():
    ident = perturb.pose_targets(SITES, perturb.held_pose_locals())
    assert torch.allclose(ident, torch.eye(3, dtype=torch.float64).expand(6, 3, 3), atol=1e-12)
    arms = perturb.pose_targets(SITES, perturb.held_pose_locals(arms_down_deg=20))
    for site, x in (("left_wrist", 1.0), ("right_wrist", -1.0)):   # the forearm's direction, below horizontal
        d = arms[SITES.index(site)] @ torch.tensor((x, 0.0, 0.0), dtype=torch.float64)
        assert math.degrees(math.asin(-float(d[2]))) == pytest.approx(20.0, abs=1e-9)
    lean = perturb.pose_targets(SITES, perturb.held_pose_locals(lean_deg=10))
    up = lean[SITES.index("pelvis")] @ torch.tensor((0.0, 0.0, 1.0), dtype=torch.float64)
    assert math.degrees(math.atan2(-float(up[1]), float(up[2]))) == pytest.approx(10.0, abs=1e-9)   # forwards
    assert torch.allclose(lean[SITES.index("left_ankle")], torch.eye(3, dtype=torch.float64), atol=1e-12)
    feet = perturb.pose_targets(SITES, perturb.held_pose_locals(feet_apart_deg=10))
    shank = feet[SITES.index("left_ankle")] @ torch.tensor((0.0, 0.0, -1.0), dtype=torch.float64)
    assert math.degrees(math.asin(float(shank[0]))) == pytest.approx(10.0, abs=1e-9)      # left foot to +X


def test_calibration_believing_the_tpose_carries_the_arms_error():
    """Calibrated on a hold with the arms 20 deg low, believed a T-pose: a real T-pose then reads the
    forearms 20 deg off, the other segments exact."""
    held = perturb.hold_stream(SITES, 2.0, perturb.held_pose_locals(arms_down_deg=20))
    cal = Calibration.from_hold(SITES, [held.quat[:, k] for k in range(6)], [held.acc[:, k] for k in range(6)])
    tpose = perturb.hold_stream(SITES, 0.1)
    got = cal.orientation(quat_to_matrix(tpose.quat[0]))
    err = angle_deg(got, torch.eye(3, dtype=torch.float64).expand(6, 3, 3))
    for k, site in enumerate(SITES):
        assert float(err[k]) == pytest.approx(20.0 if "wrist" in site else 0.0, abs=1e-6), site


def test_drift_turns_each_heading_by_rate_times_time(clean):
    st = perturb.clip_stream(clean["imu"]).cat(perturb.clip_stream(clean["imu"]))
    st.device[:] = torch.linspace(0, 300, st.rows, dtype=torch.float64)[:, None]   # five minutes of clock
    dr = perturb.drift(st, 5.0)
    turn = yaw_of(quat_to_matrix(dr.quat[-1]) @ quat_to_matrix(st.quat[-1]).transpose(-1, -2))
    assert torch.allclose(torch.rad2deg(turn), torch.tensor([25.0, -25.0] * 3, dtype=torch.float64), atol=1e-6)
    assert torch.equal(dr.acc, st.acc) and torch.equal(dr.gyro, st.gyro)   # the sensor frame does not drift


def test_acc_scale_and_gyro_bias():
    st = perturb.hold_stream(SITES, 0.5)
    assert perturb.acc_scale(st, 1.03).acc.norm(dim=-1).sub(1.03 * G).abs().max() < 1e-9
    b = perturb.gyro_bias(st, 0.02).gyro
    assert torch.allclose(b.norm(dim=-1), torch.full((st.rows, 6), 0.02, dtype=torch.float64))


def test_lose_drops_that_sites_samples_for_the_duration(clean):
    st = perturb.lose(perturb.clip_stream(clean["imu"]), 2, 1.0, 0.5)
    gone = ~st.present
    assert int(gone.sum()) == 30 and gone[:, 2].sum() == 30 and not gone[:, [0, 1, 3, 4, 5]].any()
    t = st.clip_time[gone[:, 2], 2]
    assert float(t.min()) == pytest.approx(1.0) and float(t.max()) == pytest.approx(1.0 + 29 / 60)


@pytest.mark.parametrize("rate", (50, 100))
def test_at_rate_samples_the_motion_at_the_rate_with_jitter_and_to_rate_gives_60(clean, rate):
    """A stream turning at a known rate: sampled at 50/100 Hz by each sensor's clock, arriving up to 4 ms
    late, its quaternions read the turn at their own device time; the host resampler gives 60 Hz."""
    n = clean["imu"].shape[0]
    t = torch.arange(n, dtype=torch.float64) / 60
    imu = clean["imu"].double().clone()
    imu[..., :9] = torch.stack([_rot((0, 0, 1), 2.0 * x) for x in t])[:, None].expand(n, 6, 3, 3).reshape(n, 6, 9)
    st = perturb.at_rate(perturb.clip_stream(imu), rate, jitter_ms=2.0, seed=3)
    gaps = st.device[1:-1] - st.device[:-2]
    assert torch.allclose(gaps, torch.full_like(gaps, 1 / rate), atol=1e-9)
    late = st.time - st.device
    assert float(late.min()) >= 0 and float(late.max()) <= 4e-3 and float(late.std()) > 5e-4
    yaw = yaw_of(quat_to_matrix(st.quat))
    want = torch.atan2(torch.sin(2.0 * st.device), torch.cos(2.0 * st.device))
    assert (yaw - want).abs().max() < 1e-6
    back = perturb.to_rate(st)
    assert torch.allclose(back.device[1:, 0] - back.device[:-1, 0], torch.full((back.rows - 1,), 1 / 60,
                                                                               dtype=torch.float64))
    yaw = yaw_of(quat_to_matrix(back.quat))
    assert (yaw - torch.atan2(torch.sin(2.0 * back.device), torch.cos(2.0 * back.device))).abs().max() < 1e-6


# --- through the live session --------------------------------------------------------------------


def _program(record):
    clip = perturb.synth(record)
    return rb.Program([clip], SITES)


def test_live_path_clean_is_exact_and_the_arms_error_lands_on_the_wrists(short):
    """DirectPredictor drives each sensor's segment: the clean run reconstructs the truth (the legs aside,
    which the foot lock moves), and a 20 deg arm error in the calibration pose costs the wrists exactly the
    chord of 20 deg on a 25 cm forearm."""
    prog = _program(short)
    pred = DirectPredictor(SITES)
    poses, session = rb.run_session(prog.stream(), pred, SITES)
    assert session.calibrated and session.failure is None
    rep, _ = rb.score(prog, poses)
    assert rep["finite"] and rep["scored_frames"] > 80
    for j in ("left_wrist", "right_wrist", "left_elbow", "head"):
        assert rep["joints_mm"][j] < 1.0, j
    poses, _ = rb.run_session(prog.stream(hold_local=perturb.held_pose_locals(arms_down_deg=20)), pred, SITES)
    bad, _ = rb.score(prog, poses)
    chord = 2 * 0.25 * math.sin(math.radians(10)) * 1000
    assert bad["joints_mm"]["left_wrist"] == pytest.approx(chord, abs=1.0)
    assert bad["joints_mm"]["right_wrist"] == pytest.approx(chord, abs=1.0)
    assert bad["joints_mm"]["left_elbow"] < 1.0 and bad["joints_mm"]["head"] < 1.0


def test_live_path_lost_sensor_is_held_for_the_duration(short):
    """The lost site's samples stop for 1 s: the tick assembler holds it (gaps: 60 sensor-ticks), it goes
    stale once, and the session fills from the forecast, then runs the network on the other five (its
    own estimate standing in for the lost one; tests/test_lost_sensor.py); the others keep arriving."""
    prog = _program(short)
    st = perturb.lose(prog.stream(), SITES.index("left_ankle"), 0.5, 1.0)
    _, session = rb.run_session(st, DirectPredictor(SITES), SITES)
    d = session.details()
    assert abs(d["gaps"] - 60) <= 2
    end = float(st.time.max())
    stale = [m for m in session.messages if m[1] == "stale" and m[0] < end]   # at the end every sensor goes quiet
    assert len(stale) == 1 and "left_ankle" in stale[0][2]
    assert d["unfilled"] > 0 and d["filled"] > 0 and d["driven"] == d["unfilled"]


def test_live_path_yaw_reset_takes_the_drift_out(short):
    """Heading drift fast enough to see in a short clip (5 deg/s, alternating signs): the forearms' error grows
    with it; a yaw reset (a T-pose hold, the session's yaw-only calibration) in the middle brings the
    frames after it back near the clean figure, and the drift-free run needs no reset."""
    prog = _program(short)
    pred = DirectPredictor(SITES)
    wrist = skeleton.INDEX["left_wrist"]

    def after(stream, resets=(), clip_resets=()):
        poses, session = rb.run_session(stream, pred, SITES, resets)
        _, per = rb.score(prog, poses, clip_resets)
        late = per["time"] >= 1.4
        return float(per["error"][late, wrist].mean()), session
    st = prog.stream(resets=[1.2])
    drifting, _ = after(perturb.drift(prog.stream(), 300.0))
    reset, session = after(perturb.drift(st, 300.0), rb.reset_times(st, [1.2]), [1.2])
    assert any(m[2] == "yaw reset" for m in session.messages)
    assert drifting > 40.0 and reset < drifting / 3


@pytest.mark.parametrize("rate, host, per_s", ((100, False, None), (50, False, 50), (50, True, 60), (100, True, 60)))
def test_live_path_tick_rate_from_jittered_sensors(record, rate, host, per_s):
    """50 Hz sensors through the live ticks give 50 ticks a second (the live path does not upsample);
    100 Hz ones are decimated 2 samples in 5 (and, six sensors at their own phases, the ticks come
    faster than 60 a second with held samples: docs/benchmarks.md, robustness); the host resampler
    (`to_rate`) gives 60 from either."""
    prog = _program(record)
    st = perturb.at_rate(prog.stream(), rate, jitter_ms=2.0, seed=1)
    if host:
        st = perturb.to_rate(st)
    poses, session = rb.run_session(st, DirectPredictor(SITES), SITES)
    span = float(st.time[-1].max() - st.time[0].min())
    d = session.details()
    if per_s is None:
        assert d["resampled"] / st.present.sum().item() == pytest.approx(0.4, abs=0.03)
        assert 60 < session.ticks.index / span < 75
    else:
        assert session.ticks.index / span == pytest.approx(per_s, rel=0.03)
        assert d["resampled"] == 0
    rep, _ = rb.score(prog, poses)
    assert rep["finite"] and rep["joints_mm"]["left_wrist"] < 20.0


@pytest.mark.slow
def test_bench_robustness_quick_smoke(mocap, tmp_path):
    """The CLI end to end on real clips and the bundled model: every kind of row, finite, the clean run
    within the bundled model's range, a 20 deg arm error costing reconstruction, the table printed."""
    exe = pathlib.Path(sys.executable).parent / "dualpose"
    proc = subprocess.run([str(exe), "bench", "robustness", "--quick", "--drift-seconds", "12", "--json"],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])["robustness"]
    names = [r["name"] for r in out["rows"]]
    assert names[0] == "clean" and any(n.startswith("drift 5") for n in names) and any("lost" in n for n in names)
    assert out["all_finite"]
    rows = {r["name"]: r for r in out["rows"]}
    assert 20.0 < rows["clean"]["reconstruction_mm"] < 150.0
    assert rows["calibration: arms 20 deg low"]["cost_mm"] > 0.5
    lost = next(r for r in out["rows"] if "lost" in r["name"])
    assert lost["loss_frames"] > 0 and lost["limb_growth_mm"] > 0
