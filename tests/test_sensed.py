"""The sensed-segment post-step and the causal output filter, against hand-built poses."""
import math

import torch
from dualpose.model.base import retarget, skeleton
from dualpose.model.base.rotations import matrix_from_axis_angle, sixd_from_matrix
from dualpose.model.output import hinge, sensed
from dualpose.model.output.smoothing import OutputFilter, anchor, step

SITES = list(skeleton.layout(6))


def _random_local(b, t, seed):
    g = torch.Generator().manual_seed(seed)
    return matrix_from_axis_angle(torch.randn(b, t, 22, 3, generator=g, dtype=torch.float64) * 0.6)


def _impose(pred, measured, mode, spread=False):
    """The production step (sensed.impose_sixd, as PoseModel._output runs it) on local rotations
    pred [B, T, J, 3, 3], the sensed segments' world rotations measured [B, N, 3, 3] put in a raw
    window's last frame -> (corrected locals [B, T, J, 3, 3], the 6D in, the 6D out)."""
    from dualpose.model.base.rotations import matrix_from_sixd
    window = torch.zeros(pred.shape[0], 50, len(SITES), 15, dtype=pred.dtype)
    window[:, -1, :, :9] = measured.reshape(pred.shape[0], len(SITES), 9)
    six = sixd_from_matrix(pred)
    out = sensed.impose_sixd(six, window, SITES, mode, spread)
    return matrix_from_sixd(out), six, out


def test_sensed_segments_take_the_measured_rotation_and_the_rest_keep_their_locals():
    pred, true = _random_local(2, 4, 0), _random_local(2, 4, 1)
    joints = sensed.sensed_joints(SITES)
    measured = retarget.to_global(true[:, 0])[:, joints]
    fixed, six, out = _impose(pred, measured, "current")
    glob = retarget.to_global(fixed[:, 0])
    assert torch.allclose(glob[:, joints], measured, atol=1e-9)      # every sensed segment as measured
    unsensed = [j for j in range(22) if j not in joints]
    assert torch.equal(out[:, 0, unsensed], six[:, 0, unsensed])     # hands follow forearms
    assert torch.equal(out[:, 1:], six[:, 1:])                       # no carry: the future is untouched


def test_fractions_scale_the_angle_about_the_same_axis():
    from dualpose.model.base.rotations import axis_angle_from_matrix, fractions
    # By hand: Rz(60)^0.5 = Rz(30), ^1 = itself, ^0 = I.
    got = fractions(_about(2, math.radians(60)), torch.tensor([0.5, 1.0, 0.0], dtype=torch.float64))
    for m, deg in zip(got, (30, 60, 0), strict=True):
        assert torch.allclose(m, _about(2, math.radians(deg)), atol=1e-12)
    # Against the quaternion route for random rotations below a half turn.
    g = torch.Generator().manual_seed(3)
    r = torch.randn(64, 3, generator=g, dtype=torch.float64)
    r = r / r.norm(dim=-1, keepdim=True) * torch.rand(64, 1, generator=g, dtype=torch.float64) * 3.0
    t = torch.rand(64, 5, generator=g, dtype=torch.float64)
    ref = matrix_from_axis_angle(axis_angle_from_matrix(matrix_from_axis_angle(r))[:, None] * t[..., None])
    assert torch.allclose(fractions(matrix_from_axis_angle(r), t), ref, atol=1e-9)
    assert torch.equal(fractions(torch.eye(3, dtype=torch.float64), torch.ones(1, dtype=torch.float64))[0],
                       torch.eye(3, dtype=torch.float64))


def test_spread_shares_the_head_and_forearm_corrections_up_their_chains():
    # T-pose predicted, the head measured turned 40 degrees about z, the left forearm 30: by hand,
    # spine1/spine2/spine3/neck turn by 0.1/0.2/0.3/0.65 of the head's 40 (locals 4, 4, 4, 14,
    # 14 degrees); the collars ride on spine3 (12), which leaves the left forearm 18 to go and the
    # right one (measured level) -12, half of each in the upper arm (locals 9, 9 and -6, -6); every
    # sensed segment ends as measured.
    pred = torch.eye(3, dtype=torch.float64).expand(1, 2, 22, 3, 3).clone()
    joints = sensed.sensed_joints(SITES)
    measured = torch.eye(3, dtype=torch.float64).expand(1, len(joints), 3, 3).clone()
    measured[0, SITES.index("head")] = _about(2, math.radians(40))
    measured[0, SITES.index("left_wrist")] = _about(2, math.radians(30))
    fixed = _impose(pred, measured, "current", spread=True)[0][0, 0]
    want = {"spine1": 4, "spine2": 4, "spine3": 4, "neck": 14, "head": 14, "left_shoulder": 9, "left_elbow": 9,
            "right_shoulder": -6, "right_elbow": -6}
    for name, deg in want.items():
        assert torch.allclose(fixed[skeleton.INDEX[name]], _about(2, math.radians(deg)), atol=1e-9), name
    rest = [j for j in range(22) if skeleton.JOINTS[j] not in want]
    assert torch.allclose(fixed[rest], pred[0, 0, rest], atol=1e-12)
    glob = retarget.to_global(fixed[None])[0]
    assert torch.allclose(glob[joints], measured[0], atol=1e-9)
    assert torch.allclose(glob[skeleton.INDEX["left_collar"]], _about(2, math.radians(12)), atol=1e-9)
    # Off, the whole correction stays in the sensed joints' own locals (the head 40, the elbow 30).
    plain = _impose(pred, measured, "current")[0][0, 0]
    assert torch.allclose(plain[skeleton.INDEX["head"]], _about(2, math.radians(40)), atol=1e-9)
    assert torch.allclose(plain[skeleton.INDEX["left_elbow"]], _about(2, math.radians(30)), atol=1e-9)


def _about(axis, angle):
    r = torch.zeros(3, dtype=torch.float64)
    r[axis] = angle
    return matrix_from_axis_angle(r)


def test_knee_hinge_keeps_each_shank_and_turns_the_thigh():
    local = _random_local(2, 3, 4)
    out = hinge.knees(local)
    before, after = retarget.to_global(local), retarget.to_global(out)
    for _, knee in hinge.KNEES:
        assert torch.allclose(after[..., knee, :, :], before[..., knee, :, :], atol=1e-9)   # the shank as it was
        ex = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
        k = out[..., knee, :, :]
        assert torch.allclose(k[..., 0, :], ex.expand_as(k[..., 0, :]), atol=1e-12)      # a rotation about x
        assert torch.allclose(k[..., :, 0], ex.expand_as(k[..., :, 0]), atol=1e-12)
    others = [j for j in range(22) if j not in {i for pair in hinge.KNEES for i in pair}]
    assert torch.equal(out[..., others, :, :], local[..., others, :, :])
    # By hand: Rx(a) Ry(b) = [[cb, 0, sb], [sa sb, ca, -sa cb], [-ca sb, sa, ca cb]], whose y-z block
    # fits atan2(sa (1 + cb), ca (1 + cb)) = a: the nearest hinge is Rx(a), and a hinge stays as it is.
    a, b = 0.7, 0.25
    bent = local[0, 0].clone()
    bent[hinge.KNEES[0][1]] = _about(0, a) @ _about(1, b)
    assert torch.allclose(hinge.knees(bent)[hinge.KNEES[0][1]], _about(0, a), atol=1e-12)
    once = hinge.knees(bent)
    assert torch.allclose(hinge.knees(once), once, atol=1e-12)


def test_carry_applies_the_same_local_correction_to_future_frames():
    pred, true = _random_local(1, 3, 2), _random_local(1, 3, 3)
    joints = sensed.sensed_joints(SITES)
    fixed = _impose(pred, retarget.to_global(true[:, 0])[:, joints], "carry")[0]
    for j in joints:
        delta = fixed[0, 0, j] @ pred[0, 0, j].T
        assert torch.allclose(fixed[0, 2, j], delta @ pred[0, 2, j], atol=1e-9)


def test_sixd_path_reads_the_window_last_frame():
    true = _random_local(1, 1, 4)[:, 0]
    glob = retarget.to_global(true)
    window = torch.zeros(1, 50, 6, 15, dtype=torch.float64)
    window[:, -1, :, :9] = glob[:, sensed.sensed_joints(SITES)].reshape(1, 6, 9)
    out = sixd_from_matrix(_random_local(1, 31, 5))
    assert torch.equal(sensed.impose_sixd(out, window, SITES, "off"), out)
    fixed = sensed.impose_sixd(out, window, SITES, "current")
    from dualpose.model.base.rotations import matrix_from_sixd
    g = retarget.to_global(matrix_from_sixd(fixed)[:, 0])
    assert torch.allclose(g[:, skeleton.INDEX["left_elbow"]], glob[:, skeleton.INDEX["left_elbow"]], atol=1e-9)


def test_output_filter_is_a_causal_exponential_average():
    f = OutputFilter(0.5)
    ys = [f(torch.full((2, 3), float(v))) for v in (0.0, 4.0, 4.0)]
    assert [float(y[0, 0]) for y in ys] == [0.0, 2.0, 3.0]          # y = a x + (1 - a) y, hand-computed
    f.reset()
    assert float(f(torch.full((2, 3), 8.0))[0, 0]) == 8.0
    assert math.isclose(float(OutputFilter(1.0)(torch.ones(1))[0]), 1.0)


def test_aligned_filter_averages_each_instant_with_its_last_forecast():
    # Outputs of a perfect forecaster of x(t) = t: the output at time t holds t, t + 1, t + 2.
    def out(t):
        return torch.arange(t, t + 3, dtype=torch.float64)[:, None] * torch.ones(1, 2)
    plain, aligned = OutputFilter(0.5), OutputFilter(0.5, aligned=True)
    for t in range(3):
        p, a = plain(out(t)), aligned(out(t))
    # By hand, a = 0.5: aligned [0 1 2] -> [1 2 2.5] (the tail held) -> [2 2.75 3.25];
    # plain [0 1 2] -> [0.5 1.5 2.5] -> [1.25 2.25 3.25]: its current frame lags behind.
    assert a[:, 0].tolist() == [2.0, 2.75, 3.25]
    assert p[:, 0].tolist() == [1.25, 2.25, 3.25]
    # Two frames passed (a backlog): the last output's frame 2 is its forecast of now.
    f = OutputFilter(0.5, aligned=True)
    f(out(0))
    assert f(out(2), frames=2)[:, 0].tolist() == [2.0, 2.5, 3.0]


def _about_z(deg):
    """6D of rotations about z by ``deg`` (a list), [len, 1, 6]."""
    aa = torch.zeros(len(deg), 1, 3, dtype=torch.float64)
    aa[:, 0, 2] = torch.deg2rad(torch.tensor(deg, dtype=torch.float64))
    return sixd_from_matrix(matrix_from_axis_angle(aa))


def _z_deg(d):
    """The angle about z (degrees) of 6D rotations about z."""
    return torch.rad2deg(torch.atan2(d[..., 1], d[..., 0]))


def test_orthonormal_sixd_is_the_rotation_gram_schmidt_gives():
    from dualpose.model.base.rotations import matrix_from_sixd, orthonormal_sixd
    d = torch.randn(31, 22, 6, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    got = orthonormal_sixd(d)
    assert torch.allclose(got, sixd_from_matrix(matrix_from_sixd(d)), atol=1e-12)
    assert torch.allclose(got.unflatten(-1, (2, 3)).norm(dim=-1), torch.ones(31, 22, 2, dtype=torch.float64))
    assert float((got[..., :3] * got[..., 3:]).sum(-1).abs().max()) < 1e-12   # the columns orthogonal


def test_capped_step_by_hand():
    prev, target = _about_z([0.0, 0.0]), _about_z([175.0, 5.0])
    got = step(prev, target, 0.4, cap=0.2)
    # By hand: from R_z(0) toward R_z(t) the 6D difference is (cos t - 1, sin t, 0, -sin t, cos t - 1, 0),
    # L = 2 sqrt(2) sin(t / 2) long. For t = 175 deg, 0.4 L = 1.13 is cut to 0.2, and both columns
    # turn alike, so the step made orthonormal is R_z(phi), phi = atan2(0.2 sin t / L, 1 + 0.2 (cos t - 1) / L):
    # 0.41 deg, a flip barely followed. For t = 5 deg, 0.4 L = 0.12 is under the cap: the plain
    # average made orthonormal, atan2(0.4 sin t, 1 + 0.4 (cos t - 1)).
    t = math.radians(175.0)
    n = 2 * math.sqrt(2) * math.sin(t / 2)
    phi = math.degrees(math.atan2(0.2 * math.sin(t) / n, 1 + 0.2 * (math.cos(t) - 1) / n))
    small = math.degrees(math.atan2(0.4 * math.sin(math.radians(5)), 1 + 0.4 * (math.cos(math.radians(5)) - 1)))
    assert torch.allclose(_z_deg(got)[:, 0], torch.tensor([phi, small], dtype=torch.float64), atol=1e-9)
    assert 0.40 < phi < 0.42 and torch.allclose(got, _about_z([phi, small]), atol=1e-12)   # a rotation
    assert torch.allclose(step(prev, target, 0.4), 0.6 * prev + 0.4 * target)             # no cap: the plain average
    assert torch.equal(prev, _about_z([0.0, 0.0]))                                        # inputs untouched


def test_capped_filter_turns_a_one_frame_flip_into_a_turn_over_several_frames():
    """The network's flips (a thigh 175 deg from one frame to the next) reach the output as a turn
    over several frames that never snaps; ordinary motion passes as through the plain filter."""
    from dualpose.model.base.rotations import matrix_from_sixd
    a, b = _about_z([0.0]), _about_z([175.0])
    capped = OutputFilter(0.4, cap=0.2)
    shown = _z_deg(torch.stack([capped(a)] + [capped(b) for _ in range(90)])).flatten()   # degrees
    turns = shown.diff()
    assert float(turns.min()) >= 0.0 and float(turns.max()) < 12.0                # one way, never a snap
    assert int((turns > 1.0).sum()) >= 10                                        # the flip takes many frames
    assert abs(float(shown[-1]) - 175.0) < 1e-3                                  # and is followed in the end
    slow = [_about_z([3.0 * t]) for t in range(20)]                               # 180 deg/s at 60 Hz
    plain, capped = OutputFilter(0.4), OutputFilter(0.4, cap=0.2)
    for x in slow:
        p, c = matrix_from_sixd(plain(x)), matrix_from_sixd(capped(x))
        assert float((p - c).abs().max()) < 1e-3   # the average kept on the rotations: the same pose


def test_zero_phase_filter_has_no_lag_and_caps_each_pass():
    from dualpose.model.output import zerophase
    x = torch.zeros(40, 1, 6, dtype=torch.float64)
    x[20:, 0, 0] = 1.0                                                  # a step at frame 20 of 40
    y = zerophase.smooth(x, 0.4)[:, 0, 0]
    # Symmetric about the step (no lag): y[20 + k] = 1 - y[19 - k]; by hand y[20] = 0.5 + 0.4 / 2.
    assert torch.allclose(y[20:30], 1 - y[10:20].flip(0), atol=1e-12)
    assert math.isclose(float(y[20]), 0.7, abs_tol=1e-12)
    flip = _about_z([0.0] * 20 + [170.0] * 20)                           # a flip at frame 20
    angle = _z_deg(zerophase.smooth(flip, 0.4, cap=0.2))[:, 0]
    assert float(angle.diff().abs().max()) < 12.0                       # no snap
    assert torch.allclose(angle[20:], 170.0 - angle[:20].flip(0), atol=1e-9)   # and still no lag


def test_anchor_moves_the_first_forecast_frames_toward_the_current_one():
    out = torch.ones(2, 31, 22, 6)
    out[:, 0] = 0.0                                   # current frame 0, every forecast frame 1
    y = anchor(out, 6.0)
    assert torch.equal(y[:, 0], out[:, 0])            # the current frame is never moved
    # y_k = b_k = 1 - exp(-(k / 6)^2), hand-computed: k = 1, 6, 30
    assert math.isclose(float(y[0, 1, 0, 0]), 0.027396, abs_tol=1e-6)
    assert math.isclose(float(y[1, 6, 5, 3]), 0.632121, abs_tol=1e-6)
    assert math.isclose(float(y[0, 30, 0, 0]), 1.0, abs_tol=1e-9)
    assert torch.equal(anchor(out, 0.0), out)         # off


def test_root_relative_inputs_put_each_sensor_in_the_pelvis_frame():
    from dualpose.model.base import heading
    g = torch.Generator().manual_seed(7)
    rot = matrix_from_axis_angle(torch.randn(2, 5, 6, 3, generator=g, dtype=torch.float64))
    acc = torch.randn(2, 5, 6, 3, generator=g, dtype=torch.float64)
    x = torch.cat((rot.reshape(2, 5, 6, 9), acc, torch.randn(2, 5, 6, 3, generator=g, dtype=torch.float64)), -1)
    y, h = heading.to_root_frame(x, 0)
    heading_only, h2 = heading.to_heading_frame(x, 0)
    assert torch.equal(h, h2) and torch.allclose(y[:, :, 0], heading_only[:, :, 0])   # pelvis: heading frame
    want = rot[:, :, :1].transpose(-1, -2) @ rot[:, :, 1:]                           # R_pelvis^T R_i
    assert torch.allclose(y[:, :, 1:, :9].reshape(2, 5, 5, 3, 3), want, atol=1e-9)
    want_acc = (rot[:, :, :1].transpose(-1, -2) @ acc[:, :, 1:].unsqueeze(-1)).squeeze(-1)
    assert torch.allclose(y[:, :, 1:, 9:12], want_acc, atol=1e-9)
    assert torch.equal(y[..., 12:], x[..., 12:])                                     # gyro: sensor frame


def test_live_predictor_gives_eval_outputs_with_every_output_step(cmu_clip):
    """The live default (FastStreamingPredictor) fed a synthetic take frame by frame equals eval's
    path (PoseModel on each window, then the same causal filter), sensed post-step included."""
    from dualpose.addon.core import paths
    from dualpose.model.network import checkpoint
    from dualpose.model.network.streaming import FastStreamingPredictor
    from dualpose.model.training import data
    model, _ = checkpoint.load(paths.bundled("dualpose.pt"))
    model.sensed, model.smooth, model.anchor, model.knee_hinge = "current", 0.5, 6.0, True
    imu = cmu_clip["imu"][:, [cmu_clip["sites"].index(s) for s in model.sites]].float()
    live = FastStreamingPredictor(model)
    assert model.smooth_aligned and model.max_step > 0   # the bundled filter, its step cap included
    offline = OutputFilter(model.smooth, model.smooth_aligned, model.max_step)
    checked, passed = 0, 1
    for t in range(imu.shape[0]):
        if t == data.WINDOW + 10:   # a backlog tick: into the window, no output (the filter shifts 2)
            live.append(imu[t])
            passed = 2
            continue
        got = live.push(imu[t])
        if t < data.WINDOW - 1:
            assert got is None
            continue
        with torch.no_grad():
            want = offline(model(imu[t - data.WINDOW + 1:t + 1].unsqueeze(0))[0], passed)
        passed = 1
        assert torch.allclose(got, want, atol=2e-4), t
        checked += 1
        if checked == 40:
            break
    assert checked == 40


def test_decaying_correction_fades_over_the_forecast():
    from dualpose.model.base.rotations import axis_angle_from_matrix
    pred, true = _random_local(1, 31, 8), _random_local(1, 31, 9)
    joints = sensed.sensed_joints(SITES)
    fixed = _impose(pred, retarget.to_global(true[:, 0])[:, joints], "decay")[0]
    j = joints[2]
    full = axis_angle_from_matrix(fixed[0, 0, j] @ pred[0, 0, j].T).norm()
    for t in (1, 10, 30):   # exp(-t / 10): the correction's angle at 1, 10 and 30 frames
        angle = axis_angle_from_matrix(fixed[0, t, j] @ pred[0, t, j].T).norm()
        assert torch.isclose(angle, full * math.exp(-t / 10.0), atol=1e-6), t


def test_knee_hinge_on_sixd_changes_only_the_hips_and_knees():
    local = _random_local(2, 3, 6)
    x = sixd_from_matrix(local)
    out = hinge.knees_sixd(x)
    legs = [j for pair in hinge.KNEES for j in pair]
    others = [j for j in range(22) if j not in legs]
    assert torch.equal(out[..., others, :], x[..., others, :])
    from dualpose.model.base.rotations import matrix_from_sixd
    assert torch.allclose(matrix_from_sixd(out), hinge.knees(local), atol=1e-9)
    # By hand: a knee bent 40 degrees about x and twisted 10 about z, under a thigh turned 20
    # about z. The twist is dropped: the nearest rotation about x to Rx(a) Rz(b) is Rx(a) (its
    # y-z block gives atan2(sin a (1 + cos b), cos a (1 + cos b)) = a), and the thigh takes the
    # difference so the shank's global rotation, Rz(20) Rx(40) Rz(10), is unchanged.
    def rx(deg):
        c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
        return torch.tensor([[1.0, 0, 0], [0, c, -s], [0, s, c]], dtype=torch.float64)

    def rz(deg):
        c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
        return torch.tensor([[c, -s, 0], [s, c, 0], [0, 0, 1.0]], dtype=torch.float64)
    pose = torch.eye(3, dtype=torch.float64).repeat(22, 1, 1)
    (hip, knee), _ = hinge.KNEES
    pose[hip], pose[knee] = rz(20), rx(40) @ rz(10)
    got = matrix_from_sixd(hinge.knees_sixd(sixd_from_matrix(pose)))
    assert torch.allclose(got[knee], rx(40), atol=1e-9)
    assert torch.allclose(got[hip], rz(20) @ rx(40) @ rz(10) @ rx(-40), atol=1e-9)
