"""A training run's recipe: every choice of a run, with its default, in one place. No torch
here: the CLI's parser (addon/cli/options.py) and the UI take their defaults from ``Recipe()``."""
import dataclasses

from ..base.config import ANCHOR_FRAMES, MAX_STEP, SMOOTH

ROT_WEIGHT = 0.1   # a small 6D term on top of Eq. 25 steadies the root and twist (docs/model.md)
SENSED_WEIGHT = 0.3   # the sensed segments' global rotations: -6 mm at DA-1 and DA-3 (docs/benchmarks.md)


@dataclasses.dataclass(frozen=True)
class Recipe:
    """What a run learns and how: the data split, the network, the optimiser, the augmentation,
    the losses, and the output steps its checkpoint ships with (the meta records each)."""
    arch: str = "dual"
    layers: int = 3
    sensors: int = 6
    hidden: int | None = None
    ffn: int | None = None
    root: bool | str = "imu"            # the config's value: "imu", the IMU root branch; False: pose only
    root_from: str | None = None        # keep another run's root branch
    heading: bool | str = True          # inputs in the pelvis heading; "root": root-relative
    acc_lowpass: float = 0.0
    val_subjects: tuple | None = None
    seed: int = 0
    epochs: int = 30
    batch: int = 64
    epoch_windows: int = 20000
    patience: int = 4
    lr: float = 1e-3
    weight_decay: float = 0.0
    dropout: float = 0.0
    swa: int = 0
    mirrored: bool = True
    noise: bool = True
    time_warp: tuple = ()
    body_scale: float = 0.0
    rot_weight: float = ROT_WEIGHT
    sensed_weight: float = SENSED_WEIGHT
    through_output: bool = False
    sensed: str = "decay"
    smooth: float = SMOOTH
    anchor: int = ANCHOR_FRAMES
    knee_hinge: bool = True
    spread: bool = True
    max_step: float = MAX_STEP

    @classmethod
    def from_args(cls, args):
        """The recipe of `dualpose train`'s arguments (addon/cli/options.py)."""
        return cls(arch=args.arch, layers=args.layers, sensors=args.sensors, hidden=args.hidden, ffn=args.ffn,
                   root=False if getattr(args, "no_root", False) else "imu", root_from=args.root_from,
                   heading="root" if args.inputs == "root" else not args.no_heading,
                   acc_lowpass=getattr(args, "acc_lowpass", 0.0), val_subjects=args.val_subjects, seed=args.seed,
                   epochs=args.epochs, batch=args.batch, epoch_windows=args.epoch_windows, patience=args.patience,
                   lr=args.lr, weight_decay=args.weight_decay, dropout=args.dropout, swa=args.swa,
                   mirrored=not args.no_mirror, noise=not args.no_noise, time_warp=tuple(args.time_warp),
                   body_scale=args.body_scale, rot_weight=args.rot_weight, sensed_weight=args.sensed_weight,
                   through_output=args.through_output, sensed=args.sensed, smooth=args.smooth, anchor=args.anchor,
                   knee_hinge=not args.no_knee_hinge, spread=not args.no_spread, max_step=args.max_step)
