"""Training options, shared by `dualpose train` and the training child (`python -m dualpose.addon.cli.train_child`:
the UI's Train Model, torchrun); no torch import."""

from ...model.base.config import ARCHS, SENSED_MODES
from ...model.training.recipe import Recipe
from .argtypes import float_in, int_in

D = Recipe()   # every training default below is the recipe's own


def add_train_arguments(p):
    p.add_argument("--data", nargs="+", required=True, metavar="DIR", help="dataset folders (.pt clips)")
    p.add_argument("--arch", choices=ARCHS, default=D.arch)
    p.add_argument("--layers", type=int, choices=(1, 3, 6), default=D.layers)
    p.add_argument("--sensors", type=int, choices=(6, 8, 10, 12), default=D.sensors)
    p.add_argument("--out", required=True, help="checkpoint to write")
    p.add_argument("--device", default="cpu", help="cpu, cuda or mps")
    p.add_argument("--epochs", type=int_in(1), default=D.epochs)
    p.add_argument("--batch", type=int_in(1), default=D.batch)
    p.add_argument("--epoch-windows", type=int_in(1), default=D.epoch_windows, help="windows drawn per epoch")
    p.add_argument("--seed", type=int, default=D.seed)
    p.add_argument("--val-subjects", nargs="+", metavar="S", default=None,
                   help="hold out exactly these subjects (e.g. cmu8 cmu10 indian, the bundled model's split); "
                        "default: whole subjects drawn by --seed until 10%% of the frames")
    p.add_argument("--threads", type=int_in(1), default=None, help="CPU threads for torch")
    p.add_argument("--resume", action="store_true", help="continue from OUT.last if it exists")
    p.add_argument("--force", action="store_true", help="replace a checkpoint already at --out")
    p.add_argument("--no-heading", action="store_true", help="do not normalise inputs to the pelvis heading")
    p.add_argument("--sensed", choices=SENSED_MODES, default=D.sensed,
                   help="output step: sensed segments set to what the sensors measure, for the current frame "
                        "(current), carried over the forecast (carry) or fading over it (decay, default)")
    p.add_argument("--smooth", type=float_in(0.01, 1.0), default=D.smooth,
                   help=f"causal output filter: y = a x + (1 - a) y (1: off; default {D.smooth:g})")
    p.add_argument("--max-step", type=float_in(0.0), default=D.max_step, metavar="CAP",
                   help=f"the output filter's cap on each joint's 6D step per frame (default {D.max_step:g}; 0: none)")
    p.add_argument("--anchor", type=float_in(0.0), default=D.anchor, metavar="FRAMES",
                   help="output step: the forecast leans on the current frame over its first FRAMES frames "
                        f"(default {D.anchor:g}; 0: off)")
    p.add_argument("--hidden", type=int_in(8), default=None,
                   help="hidden width of the pose head and the root branch (default 256)")
    p.add_argument("--ffn", type=int_in(1), default=None,
                   help="feed-forward width of the attention blocks, as a multiple of theirs (default 2)")
    p.add_argument("--root-from", metavar="CKPT",
                   help="keep the IMU root branch of CKPT (a run with the same sensors) instead of this run's own; "
                        "its input normalisation is carried over exactly")
    p.add_argument("--through-output", action="store_true",
                   help="train and validate through the output steps (sensed, anchor, knee hinge) that eval and "
                        "live apply, so the network learns what they leave to it")
    p.add_argument("--no-spread", action="store_true",
                   help="output step off: the head's and forearms' measured corrections are not shared with the "
                        "spine and upper arms (model/output/sensed.py SPREAD)")
    p.add_argument("--no-knee-hinge", action="store_true",
                   help="output step off: the knees are not made hinges under the sensed shanks "
                        "(model/output/hinge.py)")
    p.add_argument("--inputs", choices=("heading", "root"), default="heading",
                   help="heading: inputs turned into the pelvis heading; root: every sensor in the pelvis "
                        "sensor's frame, the pelvis in the heading frame (TransPose/PIP)")
    p.add_argument("--no-mirror", action="store_true", help="do not mirror half of each batch left/right")
    p.add_argument("--patience", type=int_in(1), default=D.patience,
                   help="early stopping: epochs without a better validation")
    p.add_argument("--no-noise", action="store_true", help="no sensor noise / mounting-error augmentation")
    p.add_argument("--no-root", action="store_true",
                   help="pose only: no contact / root-velocity heads (Table 1's networks)")
    p.add_argument("--dropout", type=float_in(0.0, 0.9), default=D.dropout,
                   help="dropout on the attention and feed-forward outputs (training only)")
    p.add_argument("--swa", type=int_in(0), default=D.swa, metavar="EPOCH",
                   help="weight averaging: from EPOCH on, the pose network's weights averaged over epochs "
                        "compete with each epoch's own for the best validation (0: off)")
    p.add_argument("--weight-decay", type=float_in(0.0), default=D.weight_decay, help="AdamW's decoupled weight decay")
    p.add_argument("--lr", type=float_in(1e-6, 1.0), default=D.lr,
                   help="Adam's learning rate (the paper's 1e-3, times 0.98 each epoch)")
    p.add_argument("--acc-lowpass", type=float_in(0.0, 29.9), default=D.acc_lowpass, metavar="HZ",
                   help="a causal low-pass on the input accelerations, the same offline and live (0: none)")
    p.add_argument("--time-warp", type=float_in(0.5, 2.0), nargs="+", default=(), metavar="F",
                   help="also train on every training clip played F times as fast (e.g. 0.8 0.9 1.1 1.25)")
    p.add_argument("--body-scale", type=float_in(0.0, 0.5), default=D.body_scale, metavar="S",
                   help="body-size variety: each training window's accelerations and root velocity scaled "
                        "by a size drawn from [1 - S, 1 + S] (e.g. 0.1)")
    p.add_argument("--sensed-weight", type=float_in(0.0), default=D.sensed_weight,
                   help="weight of a loss on the sensed segments' global rotations, what the sensors measure "
                        f"(default {D.sensed_weight:g}; 0: Eq. 25 and the 6D term only)")
    p.add_argument("--rot-weight", type=float_in(0.0), default=D.rot_weight,
                   help="weight of the 6D rotation term added to Eq. 25")
