"""Root translation (issue 12): labels on a hand-made clip, the fusion on hand-made contact
sequences, the metrics on hand-computed paths, heads behind the config key, old clips."""
import math

import pytest
import torch
from dualpose.model.base import config, dataset, skeleton
from dualpose.model.base.errors import DualPoseError
from dualpose.model.base.rotations import matrix_from_axis_angle
from dualpose.model.network.posemodel import PoseModel
from dualpose.model.root import contacts, rootmetrics, translation

FPS = 60.0


def _feet_clip(left, right):
    """Joints [T, 22, 3]: every joint at the pelvis except the ankles/balls, given per frame."""
    t = left.shape[0]
    j = torch.zeros(t, 22, 3, dtype=torch.float64)
    j[:, :, 2] = 0.9
    for (ankle, ball), p in zip(contacts.FEET, (left, right), strict=True):
        j[:, skeleton.INDEX[ankle]] = p
        j[:, skeleton.INDEX[ball]] = p + torch.tensor([0.0, -0.15, -0.05], dtype=torch.float64)
    return j


def test_contact_labels_on_a_hand_made_clip():
    t = 120
    # Left foot planted at ankle height 0.1 m. Right foot: 40 frames planted, 40 frames
    # swinging forward at 1 m/s on the floor (fast: no contact), 40 frames held still 0.3 m up.
    left = torch.tensor([0.1, 0.0, 0.1], dtype=torch.float64).repeat(t, 1)
    right = torch.tensor([-0.2, 0.0, 0.1], dtype=torch.float64).repeat(t, 1)
    right[40:80, 1] = -torch.arange(1, 41, dtype=torch.float64) / FPS   # 1 m/s
    right[80:, 1] = right[79, 1]
    right[80:, 2] = 0.4
    c = contacts.contact_labels(_feet_clip(left, right), FPS)
    assert c[:, 0].eq(1).all()
    assert c[2:38, 1].eq(1).all()          # planted
    assert c[42:78, 1].eq(0).all()         # 1 m/s > SPEED = 0.4 m/s
    assert c[82:, 1].eq(0).all()           # still, but 0.3 m > HEIGHT = 0.08 m above the floor
    # The thresholds themselves: 0.3 m/s is slow enough, 0.05 m up is low enough.
    right2 = torch.tensor([-0.2, 0.0, 0.15], dtype=torch.float64).repeat(t, 1)
    right2[:, 1] = -torch.arange(t, dtype=torch.float64) * 0.3 / FPS
    assert contacts.contact_labels(_feet_clip(left, right2), FPS)[5:-5, 1].eq(1).all()


def test_contact_labels_bridge_marker_noise_not_a_step(monkeypatch):
    t = 120
    left = torch.tensor([0.1, 0.0, 0.1], dtype=torch.float64).repeat(t, 1)
    right = left.clone()
    right[:, 0] = -0.2
    # A planted left foot whose marker jumps 2 cm for one frame (central difference: 0.6 m/s
    # on the two frames around it, > SPEED) stays in contact throughout.
    left[60, 1] += 0.02
    # The right foot lifts 0.2 m for 6 frames (100 ms, longer than GAP): contact breaks.
    right[57:63, 2] = 0.3
    c = contacts.contact_labels(_feet_clip(left, right), FPS)
    assert c[:, 0].eq(1).all()
    assert c[57:63, 1].eq(0).all() and c[:56, 1].eq(1).all() and c[64:, 1].eq(1).all()
    monkeypatch.setattr(contacts, "GAP", 0.0)   # without the fill, the spike breaks the stance
    assert contacts.contact_labels(_feet_clip(left, right), FPS)[59:62, 0].eq(0).any()
    flags = torch.ones(24, 1)
    flags[8:12] = 0          # 4 frames between contacts: filled (r = 2)
    flags[14:19] = 0         # 5 frames: kept
    flags[22:] = 0           # 2 frames open at the clip's end: kept
    out = contacts.fill_gaps(flags, 2)
    assert out[:14].eq(1).all() and out[14:19].eq(0).all() and out[19:22].eq(1).all() and out[22:].eq(0).all()


def test_root_velocity_is_in_the_heading_frame():
    # Walking along +X at 1.2 m/s while facing +X: the character's forward is -Y in its own
    # frame (canonical rest faces -Y), so the heading frame reads (0, -1.2, 0).
    t = 10
    pos = torch.zeros(t, 3, dtype=torch.float64)
    pos[:, 0] = torch.arange(t, dtype=torch.float64) * 1.2 / FPS
    a = math.pi / 2   # yaw +90 deg turns -Y (forward) onto +X
    rz = torch.tensor([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]],
                      dtype=torch.float64)
    v = contacts.root_velocity(pos, rz.expand(t, 3, 3), FPS)
    assert torch.allclose(v, torch.tensor([0.0, -1.2, 0.0], dtype=torch.float64).expand(t, 3), atol=1e-9)
    assert torch.allclose(contacts.world_velocity(v, rz.expand(t, 3, 3))[:, 0], torch.full((t,), 1.2,
                          dtype=torch.float64))


def _feet_rel(left, right):
    """[2, 2, 3] foot points relative to the pelvis: ankle and a ball 5 cm lower."""
    down = torch.tensor([0.0, 0.0, -0.05], dtype=torch.float64)
    return torch.stack([torch.stack((p, p + down)) for p in (left, right)])


def test_fusion_contact_foot_does_not_slide():
    """Stance: the left foot (contact 1) slides back relative to the pelvis by 2 cm a frame; the
    root must move forward by exactly that, so the foot's world position stays put."""
    tr = translation.RootTracker(origin=(0.0, 0.0), floor=0.0, foot=1.0)
    eye = torch.eye(3, dtype=torch.float64)
    world_feet = []
    for t in range(30):
        left = torch.tensor([0.1, 0.3 - 0.02 * t, -0.85], dtype=torch.float64)
        right = torch.tensor([-0.1, -0.3 + 0.02 * t, -0.75], dtype=torch.float64)   # swinging, lifted
        p = tr.step(_feet_rel(left, right), torch.tensor([1.0, 0.0]), torch.tensor([5.0, 5.0, 0.0]), eye)
        world_feet.append(p + left)
    w = torch.stack(world_feet)
    assert (w - w[0]).norm(dim=-1).max() < 1e-9        # the planted ankle never moves
    assert abs(float(w[0, 2]) - 0.05) < 1e-9           # its ball (5 cm lower) stands on the floor
    # The default weight (FOOT) mixes the foot term with the regressed velocity, by hand:
    tr = translation.RootTracker(origin=(0.0, 0.0), floor=0.0)
    left0, left1 = (torch.tensor([0.1, 0.3 - 0.02 * t, -0.85], dtype=torch.float64) for t in (0, 1))
    right = torch.tensor([-0.1, -0.3, -0.75], dtype=torch.float64)
    # m/s in the heading frame (identity heading): the feet's way (+Y in the world), half as fast
    vel = torch.tensor([0.0, 0.6, 0.0])
    world = float(contacts.world_velocity(vel.double(), eye)[1])
    assert abs(world - 0.6) < 1e-6
    p0 = tr.step(_feet_rel(left0, right), torch.tensor([1.0, 0.0]), vel, eye)
    p1 = tr.step(_feet_rel(left1, right), torch.tensor([1.0, 0.0]), vel, eye)
    w = translation.FOOT
    want_y = w * 0.02 + (1 - w) * world / 60
    assert abs(float(p1[1] - p0[1]) - want_y) < 1e-9 and 0 < w < 1


def test_fusion_flight_keeps_its_velocity_and_blends():
    tr = translation.RootTracker(origin=(1.0, 2.0), floor=0.0, foot=1.0)
    eye = torch.eye(3, dtype=torch.float64)
    feet = _feet_rel(torch.tensor([0.1, 0.0, -0.8], dtype=torch.float64),
                     torch.tensor([-0.1, 0.0, -0.8], dtype=torch.float64))
    p0 = tr.step(feet, torch.zeros(2), torch.zeros(3), eye)
    assert torch.allclose(p0, torch.tensor([1.0, 2.0, 0.85], dtype=torch.float64))
    v = torch.tensor([0.0, -3.0, 0.6], dtype=torch.float64)   # heading frame: forward 3 m/s, up 0.6 m/s
    yaw = math.pi   # facing +Y: heading-frame -Y is world +Y
    rz = torch.tensor([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]],
                      dtype=torch.float64)
    for _ in range(60):   # one second of flight, no contact
        p = tr.step(feet, torch.zeros(2), v, rz)
    assert torch.allclose(p, torch.tensor([1.0, 5.0, 1.45], dtype=torch.float64), atol=1e-9)
    # Half-way contact probability: the blend weight is the smoothstep of (0.7-0.5)/0.4 = 0.5 -> 0.5.
    before = p.clone()
    p = tr.step(feet, torch.tensor([0.7, 0.0]), v, rz)
    assert abs(float(p[1] - before[1]) - 0.5 * 3.0 / 60) < 1e-6   # 0.7 given in float32
    # Never below the floor: a strong downward velocity stops with the lowest foot on it.
    for _ in range(120):
        p = tr.step(feet, torch.zeros(2), torch.tensor([0.0, 0.0, -5.0]), eye)
    assert abs(float(p[2]) - 0.85) < 1e-9


def test_fallback_contacts_plant_the_lower_foot():
    c = contacts.fallback_contacts(torch.tensor([[-0.9, -0.8], [-0.8, -0.9], [-0.85, -0.85]]))
    assert c[0, 0] == 1 and c[0, 1] < 0.01
    assert c[1, 1] == 1 and c[1, 0] < 0.01
    assert torch.allclose(c[2], torch.ones(2))


def test_segment_errors_hand_computed():
    # The truth walks 1 m/s along +X; the estimate walks 0.5 m/s along +Y with a heading 90 deg
    # off, so aligned by heading it walks along +X at half speed: error 1 m after 2 s.
    t = 241
    s = torch.arange(t, dtype=torch.float64) / FPS
    true = torch.stack((s, torch.zeros(t), torch.zeros(t)), -1)
    est = torch.stack((torch.zeros(t), 0.5 * s, torch.zeros(t)), -1)
    eye = torch.eye(3, dtype=torch.float64).expand(t, 3, 3)
    rz = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64).expand(t, 3, 3)
    err, still = rootmetrics.segment_errors(est, true, rz, eye)
    assert len(err) == len(range(0, t - 120, rootmetrics.STRIDE))
    assert torch.allclose(err, torch.ones_like(err)) and torch.allclose(still, 2 * torch.ones_like(still))


@pytest.mark.parametrize("mode", [True, "imu"])
def test_heads_behind_the_config_key(mode):
    sites = skeleton.layout(6)
    pose_only = PoseModel(config.model_config(layers=1), sites)
    assert not pose_only.has_root and not any("root_head" in k for k in pose_only.state_dict())
    with_root = PoseModel(config.model_config(layers=1, root=mode), sites)
    assert any(k.startswith("net.root_head.conv") for k in with_root.state_dict()) == (mode == "imu")
    x = torch.randn(3, 50, 6, 15)
    pose, contact, vel = with_root.forward_root(x)
    assert pose.shape == (3, 31, 22, 6) and contact.shape == (3, 31, 2) and vel.shape == (3, 31, 3)
    assert torch.equal(pose, with_root(x)) and ((contact > 0) & (contact < 1)).all()
    # A pose-only model runs through the same call with the fallback.
    local, c, v, source = translation.root_outputs(pose_only.eval(), x)
    assert source == "fallback" and v.abs().max() == 0 and c.shape == (3, 31, 2)


def test_root_loss_and_mirror():
    p = torch.full((2, 31, 2), 0.5)
    v = torch.zeros(2, 31, 3)
    c = torch.ones(2, 31, 2)
    tv = torch.ones(2, 31, 3)
    total, bce, mse = translation.root_loss(p, v, c, tv)
    assert abs(float(bce) - math.log(2)) < 1e-5 and abs(float(mse) - 3.0) < 1e-6
    nan = torch.full_like(c, float("nan"))
    assert float(translation.root_loss(p, v, nan, tv)[0]) == 0.0   # hand-made clips carry no labels
    mc, mv = translation.mirror_labels(torch.tensor([[1.0, 0.0]]), torch.tensor([[0.3, -1.0, 0.1]]))
    assert mc.tolist() == [[0.0, 1.0]] and torch.allclose(mv, torch.tensor([[-0.3, -1.0, 0.1]]))


def test_old_clips_name_the_fix(tmp_path):
    path = tmp_path / "old.pt"
    torch.save({"format_version": 1, "imu": torch.zeros(3, 6, 15)}, path)
    with pytest.raises(DualPoseError, match=r"format_version 1 .*re-run `dualpose synth`"):
        dataset.load_clip(path)


def test_joint_positions_equal_full_fk():
    from dualpose.model.base import fk
    from dualpose.model.base.rotations import matrix_from_axis_angle
    local = matrix_from_axis_angle(torch.randn(5, len(skeleton.JOINTS), 3, dtype=torch.float64))
    joints = [skeleton.INDEX[j] for j in ("left_ankle", "right_foot", "head", "pelvis")]
    full = fk.canonical_fk(local)[0][:, joints]
    assert torch.allclose(fk.joint_positions(local, joints), full, atol=1e-12)


def test_root_branch_reads_the_window_not_the_trunk():
    """root="imu": the branch's output does not move when only the trunk's weights change, and
    the folded inference model (live, bake) gives the plain module's contacts and velocity."""
    from dualpose.model.network.fastnet import FastPoseModel
    torch.manual_seed(1)
    model = PoseModel(config.model_config(layers=1, root="imu"), skeleton.layout(6)).eval()
    for p in model.net.root_head.fc2.parameters():
        p.data.normal_()   # a branch that answers (it starts at zero)
    x = torch.randn(2, 50, 6, 15)
    with torch.no_grad():
        _, contact, vel = model.forward_root(x)
        for p in model.net.blocks.parameters():
            p.data.mul_(1.5)
        _, contact2, vel2 = model.forward_root(x)
        fast = FastPoseModel(model)
        fast(x[:1])
    assert torch.equal(contact, contact2) and torch.equal(vel, vel2)
    assert vel.abs().max() > 0.1
    assert torch.allclose(fast.root_out[0], contact[0], atol=1e-5)
    assert torch.allclose(fast.root_out[1], vel[0], atol=1e-5)
    with pytest.raises(ValueError, match="root must be one of"):
        config.model_config(root="trunk-and-imu")


def _standing(knee_bend=0.3):
    """Canonical locals [J, 3, 3]: upright, both knees bent by knee_bend rad about X."""
    from dualpose.model.base.rotations import matrix_from_axis_angle
    local = torch.eye(3, dtype=torch.float64).repeat(22, 1, 1)
    x = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    for hip, knee in (("left_hip", "left_knee"), ("right_hip", "right_knee")):
        local[skeleton.INDEX[hip]] = matrix_from_axis_angle(-knee_bend / 2 * x)
        local[skeleton.INDEX[knee]] = matrix_from_axis_angle(knee_bend * x)
    return local


def _ankles(local, root):
    from dualpose.model.base import fk
    pos, glob = fk.canonical_fk(local, root)
    return pos[[skeleton.INDEX["left_ankle"], skeleton.INDEX["right_ankle"]]], glob


def test_foot_lock_holds_a_planted_foot_while_the_root_moves():
    """The root glides 0.5 cm a frame for 20 frames; the left foot is planted (contact 1), the
    right one in the air (contact 0): the left ankle stays put, the right one follows the body,
    and the leg keeps its bone lengths (rotations only) and the foot its global rotation."""
    from dualpose.model.root import footlock
    lock = footlock.FootLock()
    local = _standing()
    start, _ = _ankles(local, torch.zeros(3, dtype=torch.float64))
    for t in range(20):
        root = torch.tensor([0.0, -0.005 * t, 0.0], dtype=torch.float64)
        shown = lock.step(local, root, torch.tensor([1.0, 0.0]))
        ankles, glob = _ankles(shown, root)
        assert (ankles[0] - start[0]).norm() < 1e-6                   # planted: never moves
        assert torch.allclose(ankles[1], start[1] + root, atol=1e-9)  # in the air: as predicted
        assert torch.allclose(shown[skeleton.INDEX["right_knee"]], local[skeleton.INDEX["right_knee"]])
        _, want = _ankles(local, root)
        a = skeleton.INDEX["left_ankle"]
        assert torch.allclose(glob[a], want[a], atol=1e-9)            # the foot keeps its orientation
        r = shown[1:] @ shown[1:].transpose(-1, -2)
        assert torch.allclose(r, torch.eye(3, dtype=torch.float64).expand_as(r), atol=1e-9)
    # Contact released: the pose is the network's again; a new contact plants where the foot is.
    root = torch.tensor([0.0, -0.2, 0.0], dtype=torch.float64)
    assert torch.allclose(lock.step(local, root, torch.zeros(2)), local)
    lock.step(local, root, torch.tensor([1.0, 1.0]))
    ankles, _ = _ankles(lock.step(local, root + 0.005, torch.tensor([1.0, 1.0])), root + 0.005)
    assert torch.allclose(ankles, start + root, atol=1e-6)   # (0.01 up is beyond the legs' reach)


def test_foot_lock_blends_with_the_contact_probability_and_clamps_to_reach():
    from dualpose.model.root import footlock
    local = _standing()
    start, _ = _ankles(local, torch.zeros(3, dtype=torch.float64))
    lock = footlock.FootLock()
    lock.step(local, torch.zeros(3, dtype=torch.float64), torch.tensor([0.9, 0.0]))   # planted at start
    root = torch.tensor([0.0, -0.04, 0.0], dtype=torch.float64)
    # probability 0.7: s = smoothstep((0.7 - 0.5) / 0.4) = 0.5 -> half-way between the two
    ankles, _ = _ankles(lock.step(local, root, torch.tensor([0.7, 0.0])), root)
    assert torch.allclose(ankles[0], start[0] + 0.5 * root, atol=1e-6)
    # out of reach (the body 2 m away): the leg points straight at the target
    far = torch.tensor([0.0, -2.0, 0.0], dtype=torch.float64)
    shown = lock.step(local, far, torch.tensor([1.0, 0.0]))
    from dualpose.model.base import fk
    pos, _ = fk.canonical_fk(shown, far)
    hip, knee, ankle = (pos[skeleton.INDEX[j]] for j in ("left_hip", "left_knee", "left_ankle"))
    want = (start[0] - hip) / (start[0] - hip).norm()
    assert torch.allclose((ankle - hip) / (ankle - hip).norm(), want, atol=1e-4)
    assert torch.allclose((knee - hip) / (knee - hip).norm(), want, atol=1e-2)   # nearly straight


def test_fusion_turns_the_velocity_halfway_onto_the_feet_direction():
    """Planted feet carry the pelvis along +Y, the regressed velocity points 30 degrees off it:
    after a few TURN windows the velocity's step points TURN_SHARE of the way onto the feet's
    travel (halfway: 15 degrees off), its speed kept."""
    tr = translation.RootTracker(origin=(0.0, 0.0), floor=0.0, foot=0.0)   # velocity only
    eye = torch.eye(3, dtype=torch.float64)
    a = math.radians(30)
    vel = torch.tensor([math.sin(a), math.cos(a), 0.0]) * 1.2
    ps = []
    for t in range(int(5 * translation.TURN * FPS)):
        left = torch.tensor([0.1, 0.3 - 0.02 * t, -0.85], dtype=torch.float64)   # feet -Y: the pelvis moves +Y
        right = torch.tensor([-0.1, 0.3 - 0.02 * t, -0.85], dtype=torch.float64)
        ps.append(tr.step(_feet_rel(left, right), torch.tensor([1.0, 1.0]), vel, eye))
    step = ps[-1] - ps[-2]
    heading = contacts.world_velocity(vel.double(), eye) / FPS

    def off_feet(v):   # degrees from the feet's travel (+Y)
        return math.degrees(math.atan2(float(v[0]), float(v[1])))
    assert abs(float(step[:2].norm() - heading[:2].norm())) < 1e-9            # speed kept
    assert abs(abs(off_feet(heading)) - 30.0) < 1e-4
    assert abs(off_feet(step) - 0.5 * off_feet(heading)) < 1.0   # halfway: 15 degrees off each, by hand


def test_foot_lock_rotations_equal_the_quaternion_path():
    from dualpose.model.base.rotations import matrix_from_axis_angle
    from dualpose.model.root import footlock
    torch.manual_seed(0)
    axis = torch.nn.functional.normalize(torch.randn(5, 3, dtype=torch.float64), dim=-1)
    angle = torch.linspace(-3.0, 3.0, 5, dtype=torch.float64)
    assert torch.allclose(footlock._rotation(axis, angle), matrix_from_axis_angle(axis * angle[:, None]), atol=1e-12)


def test_live_kernels_run_traced_and_equal_their_eager_form():
    """The tracker's step and the foot lock's legs run as traced graphs (tracing.traced_once);
    over a random clip that plants, lifts and re-plants both feet the traced graphs give the
    eager functions' values (no value-dependent branch was frozen by the trace)."""
    from dualpose.model.root import footlock
    tr, lock = translation.RootTracker(), footlock.FootLock()
    assert isinstance(tr._advance, torch.jit.ScriptFunction) and isinstance(lock.legs, torch.jit.ScriptFunction)
    eager_tr, eager_lock = translation.RootTracker(), footlock.FootLock()
    eager_tr._advance, eager_lock.legs = translation.advance, footlock.lock_legs
    g = torch.Generator().manual_seed(4)
    t = torch.arange(240, dtype=torch.float64) / FPS
    contact = torch.stack((torch.sin(2 * math.pi * t), -torch.sin(2 * math.pi * t)), -1).clamp(0, 1)
    contact[100:130] = 0.0   # a flight phase: both feet lifted
    for k in range(240):
        local = matrix_from_axis_angle(0.2 * torch.randn(len(skeleton.PARENTS), 3, generator=g, dtype=torch.float64))
        feet = translation.feet_relative(local)
        vel = torch.randn(3, generator=g, dtype=torch.float64)
        a = tr.step(feet, contact[k], vel, local[0], frames=1 + k % 3)
        b = eager_tr.step(feet, contact[k], vel, local[0], frames=1 + k % 3)
        assert torch.allclose(a, b, atol=1e-12), k
        assert torch.allclose(lock.step(local, a, contact[k]), eager_lock.step(local, b, contact[k]), atol=1e-12), k


def test_the_fused_live_tick_equals_the_tracker_then_the_lock():
    """footlock.LiveRoot (live's tick with the network's heads: one traced graph) gives what
    RootTracker.step on the pose's feet followed by FootLock.step gives, frame by frame, through
    stance, flight, re-planting and backlogs of 1-3 frames; its state carries on in the tracker."""
    from dualpose.model.root import footlock
    live = footlock.LiveRoot(translation.RootTracker(), footlock.FootLock())
    tr, lock = translation.RootTracker(), footlock.FootLock()
    g = torch.Generator().manual_seed(5)
    t = torch.arange(200, dtype=torch.float64) / FPS
    contact = torch.stack((torch.sin(2 * math.pi * t), -torch.sin(2 * math.pi * t)), -1).clamp(0, 1).float()
    contact[80:110] = 0.0
    for k in range(200):
        local = matrix_from_axis_angle(0.2 * torch.randn(len(skeleton.PARENTS), 3, generator=g, dtype=torch.float64))
        local = local.float()
        vel = torch.randn(3, generator=g)
        feet = translation.feet_relative(local.double())
        want = tr.step(feet, contact[k], vel, local[0].double(), frames=1 + k % 3)
        shown_want = lock.step(local.double(), want, contact[k]).float()
        if k == 0:
            live.tracker.step(feet, contact[k], vel, local[0].double())
            continue
        got, shown = live.step(local, contact[k], vel, translation.FOOT, frames=1 + k % 3)
        assert torch.allclose(got, want, atol=1e-10), k
        assert torch.allclose(shown, shown_want, atol=1e-6), k
    assert torch.allclose(live.tracker.position, tr.position, atol=1e-10)
