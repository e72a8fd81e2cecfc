"""`dualpose bench fidelity`: how physical synthetic IMU streams are, beside a real sensor's.

The real x-io lower-body log (../shared/mocap/xio_imu_mocap_real_imu) and synthetic clips
of the same body sites: pelvis, lower leg (our ankle site, on the shank) and foot (the
canonical foot joint's track), under the physical recipe and the paper's Eq. 1.
"""
import math

from ..core import paths

DEFAULT_BVH = ("cmu_cgspeed_mb/02_01.bvh", "cmu_iclone_cc3/002_01.bvh", "cmu_daz_przestr/08_01.bvh")  # walks
REAL_SITES = {"pelvis": "pelvis", "lower_leg": "left_lower_leg", "foot": "left_foot"}


def default_bvh():
    return [paths.mocap_dir() / p for p in DEFAULT_BVH]


def real_rows(folder=None, acc_lowpass=0.0):
    """The x-io log's sites; with ``acc_lowpass``, also as the network sees them live (model/base/accfilter.py)."""
    from ...model.base import accfilter
    from ...model.synthesis import fidelity
    from ..core.devices import xio
    folder = folder or paths.mocap_dir() / "xio_imu_mocap_real_imu"
    rows = []
    for site, sub in REAL_SITES.items():
        log = xio.read_log(folder / sub)
        fps = (log["t"].shape[0] - 1) / float(log["t"][-1] - log["t"][0])
        acc = fidelity.free_acceleration(log["quat"], log["acc"])
        gyro = log["gyro"] * math.pi / 180.0
        rows.append({"source": "x-io real log", "site": site, **fidelity.stats(acc, gyro, fps)})
        if acc_lowpass:
            rows.append({"source": f"x-io real log, low-pass {acc_lowpass:g} Hz", "site": site,
                         **fidelity.stats(accfilter.sequence(acc.double(), acc_lowpass, fps), gyro, fps)})
    return rows


def synthetic_rows(path, acc_lowpass=0.0):
    from ...model.base import accfilter, retarget, skeleton
    from ...model.base.constants import RATE
    from ...model.base.dataset import ACC, GYRO
    from ...model.synthesis import fidelity, imu
    from ..blender import sources
    rows = []
    for name, recipe in (("physical", imu.RECIPE), ("paper", imu.PAPER)):
        clip = sources.clip_from_bvh(path, 6, recipe=recipe)
        x = clip["imu"].double()
        for site, ours in (("pelvis", "pelvis"), ("lower_leg", "left_ankle")):
            k = clip["sites"].index(ours)
            rows.append({"source": f"{path.stem} ({name})", "site": site,
                         **fidelity.stats(x[:, k, ACC], x[:, k, GYRO], RATE)})
            if acc_lowpass and name == "physical":
                rows.append({"source": f"{path.stem} ({name}, low-pass {acc_lowpass:g} Hz)", "site": site,
                             **fidelity.stats(accfilter.sequence(x[:, k, ACC], acc_lowpass), x[:, k, GYRO], RATE)})
        foot = skeleton.INDEX["left_foot"]
        rot = retarget.to_global(clip["rotations"].double())[:, foot]
        f = imu.features(rot[:, None], clip["joints"].double()[:, foot, None], RATE, recipe)[:, 0]
        rows.append({"source": f"{path.stem} ({name})", "site": "foot",
                     **fidelity.stats(f[:, ACC], f[:, GYRO], RATE)})
    return rows


def bench_fidelity(bvh=None, folder=None, acc_lowpass=None):
    """The rows; ``acc_lowpass`` (default: the bundled model's input filter) adds each signal as the
    network sees it, live and offline alike."""
    if acc_lowpass is None:
        from ..blender import sources
        acc_lowpass = sources.load_model().acc_lowpass
    rows = real_rows(folder, acc_lowpass)
    for path in bvh or default_bvh():
        rows.extend(synthetic_rows(path, acc_lowpass))
    from ...model.synthesis.fidelity import BANDS
    return {"rows": rows, "acc_lowpass_hz": acc_lowpass,
            "columns": "median/p95 |a| m/s^2, median/p95 |w| rad/s, share of acc energy > 10 Hz, "
                       f"acc energy shares in bands from {list(BANDS)} Hz"}
