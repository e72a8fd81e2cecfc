"""Where a virtual IMU sits on its bone: on the body surface, canonically oriented.

A sensor's orientation at rest is its segment's canonical frame (C_j of
`retarget.Retarget`), so the same site reads alike on every rig.
"""
import torch

from ..base import skeleton


def sensor_world_rest(rt, rest_head, sites, scale=1.0):
    """World rest transforms [N, 4, 4] of the sensors on `sites`.

    rest_head [J, 3] world rest joint positions; scale: world units per metre.
    """
    out = []
    for site in sites:
        j = skeleton.INDEX[skeleton.SITE_SEGMENT[site]]
        child = skeleton.SEGMENT_CHILD.get(skeleton.JOINTS[j])
        c = skeleton.INDEX[child] if child else None
        if c is not None and rt.mapped[c]:
            end = rest_head[c]
        else:   # a leaf (head, hand): reach along the canonical direction
            end = rest_head[j] + rt.C[j] @ torch.tensor(skeleton.LEAF_DIRECTIONS.get(
                skeleton.JOINTS[j], (0.0, 0.0, 1.0)), dtype=rest_head.dtype) * 0.15 * scale
        along, out_dist = skeleton.SITE_PLACEMENT[site]
        outward = rt.C[j] @ torch.tensor(skeleton.SITE_OUTWARD[site], dtype=rest_head.dtype)
        m = torch.eye(4, dtype=rest_head.dtype)
        m[:3, :3] = rt.C[j]
        m[:3, 3] = rest_head[j] + along * (end - rest_head[j]) + out_dist * scale * outward
        out.append(m)
    return torch.stack(out)
