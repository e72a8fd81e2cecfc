"""The paper's IMU equations against hand-computed motion."""
import math

import torch
from dualpose.model.base import dataset, rotations
from dualpose.model.synthesis import imu, resample
from dualpose.model.training import augment


def spin(omega, fps, frames, axis=2):
    t = torch.arange(frames, dtype=torch.float64) / fps
    e = torch.zeros(frames, 1, 3, dtype=torch.float64)
    e[..., axis] = (omega * t)[:, None]
    return rotations.euler_to_matrix(e, "XYZ")


def test_constant_spin_gives_exact_angular_velocity():
    r = spin(2.5, 60.0, 40)
    w = imu.angular_velocity(r, 1 / 60)
    assert w.shape == (38, 1, 3)
    assert torch.allclose(w, torch.tensor([0.0, 0.0, 2.5], dtype=torch.float64).expand_as(w), atol=1e-9)


def test_fast_spin_near_pi_between_samples():
    # 0.9*pi per two frames: axis_angle must stay exact close to pi.
    r = spin(0.9 * math.pi * 30, 60.0, 10, axis=0)
    w = imu.angular_velocity(r, 1 / 60)
    assert torch.allclose(w[..., 0], torch.full_like(w[..., 0], 0.9 * math.pi * 30), atol=1e-6)


def test_spin_in_sensor_frame():
    # A sensor tilted 90 deg about X, spinning about world Z, sees the spin about its -Y... its own axis.
    tilt = rotations.euler_to_matrix(torch.tensor([[math.pi / 2, 0.0, 0.0]], dtype=torch.float64))
    r = spin(1.0, 60.0, 5) @ tilt
    w = imu.angular_velocity(r, 1 / 60)
    expected = tilt[0].T @ torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    assert torch.allclose(w[0, 0], expected, atol=1e-9)


def test_parabola_gives_exact_acceleration():
    fps, a = 60.0, torch.tensor([1.5, -2.0, 9.0], dtype=torch.float64)
    t = torch.arange(30, dtype=torch.float64) / fps
    v0 = torch.tensor([0.3, 0.1, -0.2], dtype=torch.float64)
    p = (v0 * t[:, None] + 0.5 * a * t[:, None] ** 2)[:, None]
    acc = imu.acceleration(p, 1 / fps)
    assert torch.allclose(acc, a.expand_as(acc), atol=1e-8)


def test_static_pose_gives_zeros_and_rotation():
    r = rotations.euler_to_matrix(torch.tensor([0.3, -0.2, 1.1], dtype=torch.float64)).expand(10, 2, 3, 3)
    p = torch.tensor([0.1, 0.2, 1.0], dtype=torch.float64).expand(10, 2, 3)
    f = imu.features(r, p, 60.0)
    assert f.shape == (8, 2, 15)
    assert torch.allclose(f[..., 9:], torch.zeros(8, 2, 6, dtype=torch.float64), atol=1e-9)
    assert torch.allclose(f[0, 0, :9], r[0, 0].reshape(9))   # row-major world-from-sensor


def test_120hz_keeps_every_second_frame_before_differences():
    r = spin(3.0, 120.0, 241)
    p = torch.zeros(241, 1, 3, dtype=torch.float64)
    r60, p60 = resample.resample(r, p, 120.0)
    assert r60.shape[0] == 121 and torch.equal(r60, r[::2])
    w = imu.angular_velocity(r60, 1 / 60)
    assert torch.allclose(w[..., 2], torch.full_like(w[..., 2], 3.0), atol=1e-9)


def test_30hz_is_interpolated_with_slerp():
    r = spin(2.0, 30.0, 31)
    t = torch.arange(31, dtype=torch.float64) / 30
    p = torch.stack((t, t * 0, t * 0), -1)[:, None]
    r60, p60 = resample.resample(r, p, 30.0)
    assert r60.shape[0] == 61
    expected = spin(2.0, 60.0, 61)
    assert torch.allclose(r60, expected, atol=1e-9)
    assert torch.allclose(p60[:, 0, 0], torch.arange(61, dtype=torch.float64) / 60, atol=1e-12)


def test_augmentation_is_reproducible_and_keeps_rotations_valid():
    r = spin(1.0, 60.0, 50).expand(50, 6, 3, 3)
    f = torch.cat((r.reshape(50, 6, 9), torch.zeros(50, 6, 6, dtype=torch.float64)), -1)
    a, b = augment.corrupt(f, seed=3), augment.corrupt(f, seed=3)
    assert torch.equal(a, b) and not torch.equal(a, augment.corrupt(f, seed=4))
    rot = a[..., :9].reshape(50, 6, 3, 3)
    eye = torch.eye(3, dtype=torch.float64).expand_as(rot)
    assert torch.allclose(rot @ rot.transpose(-1, -2), eye, atol=1e-9)
    assert a[..., 9:].abs().mean() > 0.01


def test_time_warp_scales_derivatives_by_hand():
    # A spin at 2 rad/s, a constant 1.5 m/s^2 and a walk at 1 m/s, played 1.25x as fast: frame k
    # samples source time 1.25 k / 60; a rate scales by 1.25, an acceleration by 1.25^2.
    t = 101
    r = spin(2.0, 60.0, t).expand(t, 6, 3, 3)
    acc = torch.tensor([0.0, 0.0, 1.5], dtype=torch.float64).expand(t, 6, 3)
    gyro = torch.tensor([0.0, 0.0, 2.0], dtype=torch.float64).expand(t, 6, 3)
    contact = (torch.arange(t) // 10 % 2).double()[:, None].expand(t, 2)
    clip = {"imu": dataset.join(r, acc, gyro), "rotations": spin(2.0, 60.0, t).expand(t, 22, 3, 3),
            "contact": contact, "root_velocity": torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64).expand(t, 3),
            "sites": ["pelvis"] * 6, "source": {"file": "hand-made"}}
    w = augment.time_warp(clip, 1.25)
    k = torch.arange(81)
    assert w["imu"].shape == (81, 6, 15) and w["rotations"].shape == (81, 22, 3, 3)
    rot, a, g = dataset.split(w["imu"])
    want = spin(2.0, 60.0 / 1.25, 81)
    assert torch.allclose(rot[:, 3], want[:, 0], atol=1e-9)
    assert torch.allclose(w["rotations"][:, 7], want[:, 0], atol=1e-9)
    assert torch.allclose(a[..., 2], torch.full((81, 6), 1.5 * 1.5625, dtype=torch.float64))
    assert torch.allclose(g[..., 2], torch.full((81, 6), 2.5, dtype=torch.float64))
    assert torch.allclose(w["root_velocity"][:, 1], torch.full((81,), -1.25, dtype=torch.float64))
    nearest = ((k * 1.25).floor() + ((k * 1.25) % 1 >= 0.5)).long()
    assert torch.equal(w["contact"], contact[nearest]) and w["source"]["time_warp"] == 1.25
    assert clip["imu"].shape[0] == t   # the source clip is untouched


def test_mirroring_is_consistent_with_the_equations_and_fk():
    from dualpose.model.base import fk, skeleton
    from dualpose.model.synthesis import imu as imu_eq
    from dualpose.model.training import mirror
    torch.manual_seed(0)
    # A random smooth motion of two sensors: mirroring the trajectories then applying
    # Eqs. 1-3 equals mirroring the features.
    t = torch.linspace(0, 1, 20, dtype=torch.float64)[:, None, None]
    axis = torch.randn(1, 2, 3, dtype=torch.float64)
    r = rotations.matrix_from_axis_angle(axis * t * 3)
    p = torch.randn(1, 2, 3, dtype=torch.float64) * t ** 2
    m = torch.diag(torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64))
    f = imu_eq.features(r, p, 60.0)
    f_m = imu_eq.features(m @ r @ m, p * m.diagonal(), 60.0)
    sites = ["left_wrist", "right_wrist"]
    rot = torch.eye(3, dtype=torch.float64).expand(1, 1, 22, 3, 3).clone()
    x_m, _ = mirror.mirror(f.unsqueeze(0), rot, sites)
    assert torch.allclose(x_m[0], f_m[:, [1, 0]], atol=1e-9)
    # FK of mirrored rotations is the mirrored skeleton.
    local = rotations.matrix_from_axis_angle(torch.randn(1, 1, 22, 3, dtype=torch.float64) * 0.5)
    _, rot_m = mirror.mirror(torch.zeros(1, 1, 1, 15, dtype=torch.float64), local, ["pelvis"])
    pos = fk.canonical_fk(local, offsets=fk.canonical_offsets(torch.float64))[0]
    pos_m = fk.canonical_fk(rot_m, offsets=fk.canonical_offsets(torch.float64))[0]
    perm = mirror.permutation(skeleton.JOINTS)
    assert torch.allclose(pos_m, (pos * m.diagonal())[..., perm, :], atol=1e-6)


def test_30hz_parabola_keeps_its_acceleration_after_resampling():
    # Linear interpolation would give 0 between source frames and 2a on them.
    a = 4.0
    t = torch.arange(31, dtype=torch.float64) / 30
    p = torch.stack((0.5 * a * t ** 2, t * 0, t * 0), -1)[:, None]
    r = torch.eye(3, dtype=torch.float64).expand(31, 1, 3, 3)
    _, p60 = resample.resample(r, p, 30.0)
    acc = imu.acceleration(p60, 1 / 60)[2:-2, 0, 0]
    assert torch.allclose(acc, torch.full_like(acc, a), atol=1e-6)


def test_wide_stencil_on_a_parabola_and_its_gain_on_a_sinusoid():
    # A parabola has the same second difference over any stencil, edges included.
    fps, a = 60.0, 3.0
    t = torch.arange(40, dtype=torch.float64) / fps
    p = (0.5 * a * t ** 2)[:, None, None].expand(40, 1, 3)
    for n in (1, 2, 4):
        acc = imu.acceleration(p, 1 / fps, n)
        assert acc.shape == (38, 1, 3) and torch.allclose(acc, torch.full_like(acc, a), atol=1e-8)
    # On sin(wt) the n-frame stencil reads -w^2 sin(wt) times 2(1 - cos(w n dt)) / (w n dt)^2.
    w, n, dt = 2 * math.pi * 5.0, 4, 1 / fps
    t = torch.arange(200, dtype=torch.float64) * dt
    s = torch.sin(w * t)[:, None, None]
    acc = imu.acceleration(s, dt, n)[n:-n, 0, 0]
    gain = 2 * (1 - math.cos(w * n * dt)) / (w * n * dt) ** 2
    assert torch.allclose(acc, -w ** 2 * gain * torch.sin(w * t[1:-1])[n:-n], atol=1e-6)


def test_lowpass_keeps_a_parabola_and_removes_marker_noise():
    fps, a = 60.0, 2.0
    t = torch.arange(120, dtype=torch.float64) / fps
    p = (0.5 * a * t ** 2)[:, None, None].expand(120, 1, 3).clone()
    # Away from the ends a Gaussian adds a constant to a parabola: its acceleration is unchanged.
    smooth = imu.acceleration(imu.lowpass(p, 2.0), 1 / fps, 4)[10:-10]
    assert torch.allclose(smooth, torch.full_like(smooth, a), atol=1e-6)
    # 1 mm white noise: Eq. 1 reads sqrt(6)/dt^2 * 1 mm = 8.8 m/s^2 per axis; the recipe far less.
    g = torch.Generator().manual_seed(0)
    noise = torch.randn(4000, 1, 3, generator=g, dtype=torch.float64) * 1e-3
    raw = imu.features(torch.eye(3, dtype=torch.float64).expand(4000, 1, 3, 3), noise, fps, imu.PAPER)[..., 9:12]
    phys = imu.features(torch.eye(3, dtype=torch.float64).expand(4000, 1, 3, 3), noise, fps, imu.RECIPE)[..., 9:12]
    assert abs(float(raw.std()) - math.sqrt(6) * 3600 * 1e-3) < 0.3
    assert float(phys.std()) < 0.05 * float(raw.std())


def test_noise_model_has_no_position_jitter_through_eq1():
    # The old 1 mm position jitter alone put a median 13.5 m/s^2 on every site; now noise is per quantity.
    f = torch.zeros(3000, 6, 15, dtype=torch.float64)
    f[..., 0] = f[..., 4] = f[..., 8] = 1.0
    acc = augment.corrupt(f, seed=0)[..., 9:12]
    assert float(acc.norm(dim=-1).median()) < 0.5


def test_body_scaling_scales_accelerations_and_root_velocity_only():
    # A body s times the size moving the same way: positions, so accelerations and the root
    # velocity, scale by s (one s per window, within the spread); orientations and rates do not.
    b = 64
    x = torch.randn(b, 5, 6, 15, dtype=torch.float64)
    vel = torch.randn(b, 31, 3, dtype=torch.float64)
    g = torch.Generator().manual_seed(0)
    y, v = augment.scale_bodies(x, vel, g, 0.1)
    s = y[..., dataset.ACC] / x[..., dataset.ACC]
    per_window = s[:, 0, 0, 0]
    assert torch.allclose(s, per_window[:, None, None, None].expand_as(s))
    assert per_window.min() >= 0.9 and per_window.max() <= 1.1 and per_window.std() > 0.03
    assert torch.allclose(v, vel * per_window[:, None, None])
    for unchanged in (dataset.ROT, dataset.GYRO):
        assert torch.equal(y[..., unchanged], x[..., unchanged])
    assert torch.equal(augment.scale_bodies(x, None, g, 0.0)[0], x)
