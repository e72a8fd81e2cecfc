"""x-io Technologies log folders (x-IMU3 `Inertial.csv` + `Quaternion.csv`): a real sensor's
signal, the reference `dualpose bench fidelity` holds synthesis against."""
import csv
import pathlib

import torch


def _rows(path):
    with open(path, newline="") as f:
        reader = csv.reader(f)
        next(reader)   # header
        return [[float(v) for v in row] for row in reader if row]


def read_log(folder):
    """{"t" [T] s, "quat" [T, 4] w-first world-from-sensor, "acc" [T, 3] specific force in g
    (sensor frame), "gyro" [T, 3] deg/s} on the Inertial.csv timestamps."""
    folder = pathlib.Path(folder)
    inertial = torch.tensor(_rows(folder / "Inertial.csv"), dtype=torch.float64)
    quat = torch.tensor(_rows(folder / "Quaternion.csv"), dtype=torch.float64)
    # Both files share the sensor's timestamps; keep the rows present in both.
    common = sorted(set(inertial[:, 0].tolist()) & set(quat[:, 0].tolist()))
    keep = torch.tensor(common, dtype=torch.float64)
    inertial = inertial[torch.isin(inertial[:, 0], keep)]
    quat = quat[torch.isin(quat[:, 0], keep)]
    return {"t": (inertial[:, 0] - inertial[0, 0]) * 1e-6, "quat": quat[:, 1:5],
            "gyro": inertial[:, 1:4], "acc": inertial[:, 4:7]}
