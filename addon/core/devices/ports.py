"""Serial port discovery and opening, with errors a user can act on."""
import errno
import os
from dataclasses import dataclass

import serial
from serial.tools import list_ports as _list_ports

LIST_HINT = "run `dualpose live --list-ports` (or `python -m serial.tools.list_ports`) to see ports"


class DeviceError(Exception):
    """A serial device could not be used; the message says what to do."""


@dataclass
class PortInfo:
    device: str
    description: str
    vid_pid: str  # "10C4:EA60", or "" for ports that are not USB
    serial_number: str = ""


def list_ports():
    out = []
    for p in _list_ports.comports():
        vid_pid = f"{p.vid:04X}:{p.pid:04X}" if p.vid is not None and p.pid is not None else ""
        out.append(PortInfo(p.device, p.description or "", vid_pid, p.serial_number or ""))
    return sorted(out, key=lambda p: p.device)


def _permission(port):
    return DeviceError(
        f"permission denied opening {port}. On Linux add your user to the 'dialout' group: "
        "`sudo usermod -aG dialout $USER`, then log out and back in.")


def _missing(port):
    return DeviceError(f"serial port {port} not found (unplugged?); {LIST_HINT}.")


def open_port(url_or_path, baud=115200, timeout=0.05):
    """``serial.serial_for_url`` (a path, or a URL such as loop:// or socket://host:port)."""
    try:
        return serial.serial_for_url(url_or_path, baudrate=baud, timeout=timeout)
    except PermissionError as e:
        raise _permission(url_or_path) from e
    except FileNotFoundError as e:
        raise _missing(url_or_path) from e
    except serial.SerialException as e:
        code = getattr(e, "errno", None)
        if code in (errno.EACCES, errno.EPERM):
            raise _permission(url_or_path) from e
        if code in (errno.ENOENT, errno.ENODEV, errno.ENXIO) or (
                "://" not in url_or_path and not os.path.exists(url_or_path)):
            raise _missing(url_or_path) from e
        raise DeviceError(f"could not open {url_or_path}: {e}") from e
    except ValueError as e:  # bad URL scheme or baud rate
        raise DeviceError(f"could not open {url_or_path}: {e}") from e
