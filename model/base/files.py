"""Output files written whole or not at all: a temporary file beside the target, renamed over it
when complete. A full disk or any failure leaves the old file (if any) untouched, no partial file,
and an error that names the disk and the fix."""
import contextlib
import errno
import os
import pathlib
import shutil

from .errors import DualPoseError


def disk_error(path, exc):
    """A DualPoseError for an OSError while writing ``path``: the full-disk case names the disk."""
    path = pathlib.Path(path)
    folder = path.parent if str(path.parent) else pathlib.Path(".")
    if getattr(exc, "errno", None) in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
        try:
            free = shutil.disk_usage(folder).free
            room = f" ({free / 2**20:.1f} MiB free)"
        except OSError:
            room = ""
        what = "the file is larger than the limit" if exc.errno == errno.EFBIG else "the disk is full"
        return DualPoseError(f"cannot write {path}: {what} on the disk holding {folder.resolve()}{room}; "
                             "free some space or write elsewhere (nothing was written)")
    reason = exc.strerror or str(exc) or type(exc).__name__
    return DualPoseError(f"cannot write {path}: {reason}; write elsewhere (nothing was written)")


def _disk_full(path):
    folder = pathlib.Path(path).parent if str(pathlib.Path(path).parent) else pathlib.Path(".")
    try:
        return shutil.disk_usage(folder).free < 2**20
    except OSError:
        return False


NAME_MAX = 255   # bytes in one file name on Linux, macOS and Windows file systems


def temp_beside(path):
    """A temporary name beside ``path``: `.NAME.PID.tmp`, or a short hashed one where that
    would be longer than a file name may be (a 250-character name is a valid output)."""
    path = pathlib.Path(path)
    name = f".{path.name}.{os.getpid()}.tmp"
    if len(name.encode()) > NAME_MAX:
        import hashlib
        name = f".dualpose-{hashlib.sha1(path.name.encode()).hexdigest()[:16]}.{os.getpid()}.tmp"
    return path.with_name(name)


@contextlib.contextmanager
def replacing(path):
    """``with replacing(p) as tmp:`` write tmp; on success tmp becomes p in one rename."""
    path = pathlib.Path(path)
    tmp = temp_beside(path)
    try:
        yield tmp
        if tmp.exists():
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
            os.replace(tmp, path)
    except OSError as exc:
        raise disk_error(path, exc) from None
    except RuntimeError as exc:   # torch.save wraps a full disk's OSError in its own RuntimeError
        if _disk_full(path):
            raise disk_error(path, OSError(errno.ENOSPC, "No space left on device")) from None
        raise DualPoseError(f"cannot write {path}: {str(exc).strip().splitlines()[0]}; write elsewhere "
                            "(nothing was written)") from None
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()


def save_torch(obj, path):
    """torch.save(obj, path), whole or not at all."""
    import torch
    path = pathlib.Path(path)
    with replacing(path) as tmp:
        with open(tmp, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
    return path
