"""The network's plain config: architectures and defaults, a dict of primitives fit for a
checkpoint. No torch here, so the CLI builds its parser without it."""
from .constants import FEATURES, FUTURE, WINDOW
from .skeleton import JOINTS

ARCHS = ("dual", "seq", "birnn")

DEFAULTS = {
    "arch": "dual", "layers": 3, "sensors": 6, "frames": WINDOW, "features": FEATURES,
    "joints": len(JOINTS), "future": FUTURE, "hidden": 256, "ffn": 2, "tail": 4, "basis": 10, "rnn": 512,
    # Contact + root-velocity outputs (root translation): "imu", a branch on the IMU window
    # (networks.RootBranch); True, a head on the trunk's features (checkpoints before the
    # branch); False: pose only, as Table 1.
    "root": False,
    # The root branch's hidden width; None: "hidden" (every checkpoint before the key). A run
    # that keeps another run's branch (train --root-from) takes that branch's width.
    "root_hidden": None,
    # A causal low-pass on the input accelerations, Hz (model/base/accfilter.py); 0: none.
    "acc_lowpass_hz": 0.0,
}
ROOT_MODES = (False, True, "imu")
# Output step on the sensed segments (model/output/sensed.py): none, the current frame, carried over
# the forecast, or fading over it.
SENSED_MODES = ("off", "current", "carry", "decay")
# The forecast's anchor to the current frame (smoothing.anchor), in frames; 0: off.
ANCHOR_FRAMES = 6.0
# The causal output filter's a (smoothing.OutputFilter: y = a x + (1 - a) y); 1: off. Chosen on
# the validation subjects for the bundled DA-1: its jitter 1.1x the truth's (docs/benchmarks.md).
SMOOTH = 0.4
# The same filter's cap on each joint's 6D step per output (smoothing.step); 0: none. Chosen on the
# validation subjects and checked on Bandai: pops -88 % and -78 %, for <= 0.4 mm (docs/benchmarks.md).
MAX_STEP = 0.4


def model_config(**overrides):
    """A complete config: a plain dict of primitives, fit for a checkpoint."""
    unknown = set(overrides) - set(DEFAULTS)
    if unknown:
        raise ValueError(f"unknown model config keys: {sorted(unknown)}")
    config = {**DEFAULTS, **overrides}
    if config["arch"] not in ARCHS:
        raise ValueError(f"arch must be one of {ARCHS}, not {config['arch']!r}")
    if config["root"] not in ROOT_MODES:
        raise ValueError(f"root must be one of {ROOT_MODES}, not {config['root']!r}")
    if config["layers"] < 1:
        raise ValueError("layers must be at least 1")
    return config
