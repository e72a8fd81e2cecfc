"""Rotation maths on torch tensors (batched over leading dimensions).

Quaternions are w-first (w, x, y, z). Matrices rotate column vectors.
"""
import torch


def quat_to_matrix(q):
    q = q / q.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    return torch.stack((
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ), -1).reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(m):
    """Shepperd's method; returns w >= 0."""
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    cands = torch.stack((
        torch.stack((1 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01), -1),
        torch.stack((m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20), -1),
        torch.stack((m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21), -1),
        torch.stack((m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22), -1),
    ), -2)
    diag = torch.stack((m00 + m11 + m22, m00, m11, m22), -1)
    best = diag.argmax(-1, keepdim=True)
    q = torch.gather(cands, -2, best[..., None].expand(best.shape + (4,))).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def quat_mul(a, b):
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack((
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ), -1)


def slerp(a, b, t):
    """Spherical interpolation of unit quaternions, shortest path."""
    dot = (a * b).sum(-1, keepdim=True)
    b = torch.where(dot < 0, -b, b)
    dot = dot.abs().clamp(max=1.0)
    theta = torch.acos(dot)
    sin = torch.sin(theta)
    small = sin < 1e-6
    wa = torch.where(small, 1 - t, torch.sin((1 - t) * theta) / torch.where(small, 1.0, sin))
    wb = torch.where(small, t, torch.sin(t * theta) / torch.where(small, 1.0, sin))
    q = wa * a + wb * b
    return q / q.norm(dim=-1, keepdim=True)


def axis_angle_from_matrix(m):
    """Rotation vector (axis * angle) of rotation matrices, stable near 0 and pi."""
    q = matrix_to_quat(m)
    v = q[..., 1:]
    s = v.norm(dim=-1, keepdim=True)
    angle = 2 * torch.atan2(s, q[..., :1])
    scale = torch.where(s > 1e-8, angle / s.clamp(min=1e-12), torch.full_like(s, 2.0))
    return v * scale


def fractions(m, t):
    """m [..., 3, 3] rotations, t [..., K] fractions -> m^t [..., K, 3, 3]: the same axis, t times
    the angle (Rodrigues on the axis from m's skew part; m within a few degrees of a half turn,
    whose axis that part cannot give, comes out as the identity)."""
    v = torch.stack((m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]), -1)
    s = v.norm(dim=-1, keepdim=True)                                       # 2 sin(angle)
    cos = (m.diagonal(dim1=-2, dim2=-1).sum(-1, keepdim=True) - 1) / 2
    angle = torch.atan2(s / 2, cos) * t                                     # [..., K]
    axis = torch.where(s > 1e-6, v / s.clamp(min=1e-12), torch.zeros_like(v))
    zero = torch.zeros_like(axis[..., 0])
    k = torch.stack((zero, -axis[..., 2], axis[..., 1], axis[..., 2], zero, -axis[..., 0],
                     -axis[..., 1], axis[..., 0], zero), -1).reshape(*axis.shape[:-1], 1, 3, 3)
    sin, vers = angle.sin()[..., None, None], (1 - angle.cos())[..., None, None]
    return torch.eye(3, dtype=m.dtype) + sin * k + vers * (k @ k)


def matrix_from_axis_angle(r):
    angle = r.norm(dim=-1, keepdim=True)
    half = angle / 2
    scale = torch.where(angle > 1e-8, torch.sin(half) / angle.clamp(min=1e-12), torch.full_like(angle, 0.5))
    return quat_to_matrix(torch.cat((torch.cos(half), r * scale), -1))


def euler_to_quat(e, order="XYZ"):
    """Blender Euler convention: order 'XYZ' applies X first (q = qz qy qx)."""
    half = e * 0.5
    c, s = torch.cos(half), torch.sin(half)
    zero = torch.zeros_like(c[..., 0])
    q = None
    for axis in order:
        k = "XYZ".index(axis)
        parts = [c[..., k], zero, zero, zero]
        parts[1 + k] = s[..., k]
        qa = torch.stack(parts, -1)
        q = qa if q is None else quat_mul(qa, q)
    return q


def euler_to_matrix(e, order="XYZ"):
    return quat_to_matrix(euler_to_quat(e, order))


def matrix_to_euler_zyx(m):
    """Angles (x, y, z) with R = Rz(z) Ry(y) Rx(x), as WitMotion reports them."""
    y = torch.asin((-m[..., 2, 0]).clamp(-1.0, 1.0))
    x = torch.atan2(m[..., 2, 1], m[..., 2, 2])
    z = torch.atan2(m[..., 1, 0], m[..., 0, 0])
    return torch.stack((x, y, z), -1)


def sixd_from_matrix(m):
    """Continuous 6D representation: the first two columns."""
    return torch.cat((m[..., :, 0], m[..., :, 1]), -1)


def matrix_from_sixd(d):
    """Gram-Schmidt back to a rotation matrix (Zhou et al. 2019)."""
    a, b = d[..., :3], d[..., 3:]
    x = torch.nn.functional.normalize(a, dim=-1)
    y = torch.nn.functional.normalize(b - (x * b).sum(-1, keepdim=True) * x, dim=-1)
    z = torch.cross(x, y, dim=-1)
    return torch.stack((x, y, z), -1)


def orthonormal_sixd(d):
    """The 6D of matrix_from_sixd(d) (its first two columns), in fewer ops: the live filter runs it
    on every tick."""
    a, b = d[..., :3], d[..., 3:]
    x = a / torch.linalg.vector_norm(a, dim=-1, keepdim=True).clamp_min_(1e-12)
    y = torch.addcmul(b, x, (x * b).sum(-1, keepdim=True), value=-1.0)
    return torch.cat((x, y.div_(torch.linalg.vector_norm(y, dim=-1, keepdim=True).clamp_min_(1e-12))), -1)


def rotation_between(u, v):
    """Smallest rotation taking direction u onto direction v."""
    u = torch.nn.functional.normalize(u, dim=-1)
    v = torch.nn.functional.normalize(v, dim=-1)
    axis = torch.cross(u, v, dim=-1)
    dot = (u * v).sum(-1, keepdim=True)
    q = torch.cat((1 + dot, axis), -1)
    # Opposite directions: turn pi about any axis perpendicular to u.
    ref = torch.where(u[..., :1].abs() < 0.9, torch.tensor((1.0, 0.0, 0.0), dtype=u.dtype),
                      torch.tensor((0.0, 1.0, 0.0), dtype=u.dtype))
    perp = torch.nn.functional.normalize(torch.cross(u, ref, dim=-1), dim=-1)
    q = torch.where(dot < -0.999999, torch.cat((torch.zeros_like(dot), perp), -1), q)
    return quat_to_matrix(q)
