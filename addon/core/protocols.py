"""The serial protocols live mode reads, behind one table: parser, defaults, sample conversion.

Every protocol ends up as a RawSample in one convention: quaternion w first rotating the
sensor frame S to the sensor's inertial frame I (Z up, gravity along -Z), specific force in
S (m/s², +g up at rest) and angular rate in S (rad/s) or None. The protocol parsers in
``devices/`` already turn Euler angles into that quaternion (WitMotion ZYX roll/pitch/yaw,
BNO08x RVC yaw/pitch/roll, both R = Rz(yaw) Ry(pitch) Rx(roll)); this table only picks
the parser and unit conversions.
"""
from dataclasses import dataclass

from ...model.base.constants import G
from .devices import bno08x_rvc, hub, witmotion


@dataclass
class RawSample:
    """One reading: quat (w, x, y, z) S->I; acc m/s² specific force in S; gyro rad/s in S or None.
    seq and t_us are the device's sequence number and clock where the protocol has them."""
    quat: tuple
    acc: tuple
    gyro: tuple = None
    seq: int = None
    t_us: int = None


@dataclass(frozen=True)
class Protocol:
    name: str
    emulator: str  # the name devices.emulator uses
    per_port: bool  # one sensor per port (the protocol carries no sensor id)
    baud: int
    seq_bits: int  # None: no sequence numbers
    gyro: bool
    parser: type

    def convert(self, sample):
        """(sensor id or None, RawSample) from a parser's sample."""
        if self.name in ("hub-bin", "hub-csv"):
            return sample.sensor_id, RawSample(tuple(sample.quat), tuple(sample.acc),
                                               None if sample.gyro is None else tuple(sample.gyro),
                                               sample.seq, sample.t_us)
        if self.name == "bno08x-rvc":
            return None, RawSample(sample.quat, sample.acc_ms2, None, sample.index)
        acc = sample.acc_ms2 if sample.acc is not None else (0.0, 0.0, G)  # no acc packet: at rest
        return None, RawSample(sample.quat, acc, sample.gyro_rads)


PROTOCOLS = {p.name: p for p in (
    Protocol("witmotion", "witmotion", True, 115200, None, True, witmotion.WitMotionParser),
    Protocol("bno08x-rvc", "rvc", True, 115200, 8, False, bno08x_rvc.RvcParser),
    Protocol("hub-bin", "hub-binary", False, 460800, 16, True, hub.HubBinaryParser),
    Protocol("hub-csv", "hub-csv", False, 460800, 16, True, hub.HubCsvParser),
)}
NAMES = tuple(PROTOCOLS)


def get(name):
    try:
        return PROTOCOLS[name]
    except KeyError:
        raise ValueError(f"unknown protocol {name!r}; choose one of {', '.join(NAMES)}") from None


def sniff(data, exclude=None):
    """Protocols whose parser finds at least two valid frames in ``data`` (a wrong --protocol hint)."""
    found = []
    for p in PROTOCOLS.values():
        if p.name != exclude and len(p.parser().feed(bytes(data))) >= 2:
            found.append(p.name)
    return found


# --- what reader threads put on the queue ---------------------------------------------------

@dataclass
class Packet:
    """One valid sample of sensor index ``sensor``, with its host arrival time (monotonic s)."""
    sensor: int
    sample: RawSample
    arrival: float


@dataclass
class PortEvent:
    """A port's state changed. kind: "connected", "lost", "reconnected", "no_frames" (bytes or
    silence but no valid frame for a while: message says the likely cause), "error" (fatal)."""
    port: str
    kind: str
    message: str
    time: float
    sensors: tuple = ()
