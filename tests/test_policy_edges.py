"""Issue 33, items 8, 13, 14 and 16: Blender's extension policy (the network permission and
online access before Install PyTorch downloads), live's port map read from the model's own
layout, the calibration message naming the real hold, and `replay --bvh` quiet without --verbose."""
import math
import pathlib
import sys

import pytest
import torch
from dualpose.addon.core import calibration, session
from dualpose.addon.core.protocols import Packet, RawSample
from dualpose.model.base import skeleton
from dualpose.model.base.rotations import euler_to_matrix, matrix_to_quat
from dualpose.model.network.direct import DirectPredictor

ROOT = pathlib.Path(__file__).resolve().parents[1]
DUALPOSE = pathlib.Path(sys.executable).parent / "dualpose"

pytestmark = pytest.mark.usefixtures("registered")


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
