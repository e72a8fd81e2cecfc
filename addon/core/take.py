"""The raw take file: what the sensors sent and what was shown, written as it happens.

While recording, chunks go to a journal ``TAKE.jsonl`` (one JSON object per line, written
and fsync'd about every second by a writer thread), so a crash or an unplug loses at most
the last second. ``close()`` turns the journal into ``TAKE`` (a torch.save dict, read with
``weights_only=True``) and deletes the journal; ``load()`` reads either, so a take whose
session died is recovered from its journal. Format: docs/live.md ("Take file").

Journal lines, each with "k" (kind):
  head   format_version, sites, fps, protocol
  raw    sensor, time, quat, acc, gyro, has_gyro, seq, t_us   (arrays, see _enc)
  frames index, time, imu, gap, posed, filled, pose, root (NaN: in place)
  cal    time, heading, mount, pose
  event  time, kind, message
Arrays are {"dtype", "shape", "b64"}: base64 of the little-endian values.
"""
import array
import base64
import json
import os
import pathlib
import queue
import threading

import torch

from ...model.base import skeleton
from ...model.base.constants import FEATURES, RATE
from ...model.base.errors import DualPoseError
from ...model.base.rotations import matrix_to_quat

FORMAT_VERSION = 1
_CODES = {torch.float32: ("f4", "f"), torch.float64: ("f8", "d"), torch.int64: ("i8", "q"),
          torch.bool: ("b1", "b")}
_DTYPES = {"f4": torch.float32, "f8": torch.float64, "i8": torch.int64, "b1": torch.bool}
_NO_ROOT = (float("nan"),) * 3   # a frame's root in place (root motion off)


def _enc(values, dtype, shape):
    name, code = _CODES[dtype]
    a = array.array(code, values)  # native order: little-endian on every platform Blender runs on
    return {"dtype": name, "shape": list(shape), "b64": base64.b64encode(a.tobytes()).decode("ascii")}


def _dec(d):
    dtype = _DTYPES[d["dtype"]]
    raw = bytearray(base64.b64decode(d["b64"]))
    if not raw:
        return torch.zeros(d["shape"], dtype=dtype)
    t = torch.frombuffer(raw, dtype=torch.uint8 if dtype == torch.bool else dtype)
    return t.to(dtype).reshape(d["shape"]).clone()


def journal_path(path):
    return pathlib.Path(str(path) + ".jsonl")


class TakeNotSaved(DualPoseError):
    """The take file could not be written; the whole take is in its journal (and in ``take``)."""

    def __init__(self, take, path, journal, cause):
        self.take, self.journal = take, journal
        reason = str(cause).split(": ", 1)[-1].split(";")[0]
        super().__init__(f"the take could not be saved as {path} ({reason}); all of it is in its journal "
                         f"{journal}: bake it with `dualpose bake --range --take {journal}` (or copy it "
                         "somewhere safe)")


class TakeWriter:
    """Buffers samples and ticks on the main thread (cheap appends); a writer thread encodes,
    writes and fsyncs a chunk every ``flush_every`` s."""

    def __init__(self, path, sites, protocol="", fps=int(RATE), flush_every=1.0):
        self.path = pathlib.Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.journal = journal_path(self.path)
        self.sites, self.n = list(sites), len(sites)
        self.flush_every = flush_every
        self._file = open(self.journal, "w", encoding="ascii")
        self._queue = queue.Queue()
        self._raw, self._frames, self._other = [], [], []
        self._last_flush = None
        self.error = None
        self._write({"k": "head", "format_version": FORMAT_VERSION, "sites": self.sites, "fps": fps,
                     "protocol": protocol})
        self._thread = threading.Thread(target=self._run, name="dualpose-take", daemon=True)
        self._thread.start()

    # --- main thread ---
    def raw(self, sensor, arrival, s):
        self._raw.append((sensor, arrival, s))

    def frame(self, index, time, imu, fresh, pose, filled=False, root=None):
        """imu [N, 15] tensor, fresh per sensor, pose [J, 3, 3] the shown local rotations (or None
        before the model's first output; the writer thread turns them into quaternions, off the
        tick's path); filled: the pose is a predicted frame standing in for a sensor gap; root
        [3]: the shown pelvis position (canonical m, rootmotion "world"), None in place."""
        self._frames.append((index, time, imu, fresh, pose, filled, root))

    def calibration(self, time, state):
        self._other.append({"k": "cal", "time": time,
                            "heading": _enc(state["heading"].reshape(-1).tolist(), torch.float64,
                                            state["heading"].shape),
                            "mount": _enc(state["mount"].reshape(-1).tolist(), torch.float64,
                                          state["mount"].shape),
                            "pose": state["pose"]})

    def event(self, time, kind, message):
        self._other.append({"k": "event", "time": time, "kind": kind, "message": message})

    def maybe_flush(self, now):
        if self._last_flush is None:
            self._last_flush = now
        if now - self._last_flush >= self.flush_every:
            self.flush()
            self._last_flush = now

    def flush(self):
        """Hands the buffered chunk to the writer thread."""
        chunk = (self._raw, self._frames, self._other)
        self._raw, self._frames, self._other = [], [], []
        if any(chunk):
            self._queue.put(chunk)

    def close(self):
        """Flushes, waits for the writer, and writes the final take file; returns its dict."""
        self.flush()
        self._queue.put(None)
        self._thread.join()
        self._file.close()
        if self.error:
            raise OSError(f"could not write the take journal {self.journal}: {self.error}")
        take = recover(self.journal)
        from ...model.base import files
        try:
            files.save_torch(take, self.path)   # whole or not at all; on failure the journal stays
        except DualPoseError as exc:
            raise TakeNotSaved(take, self.path, self.journal, exc) from None
        self.journal.unlink()
        return take

    # --- writer thread ---
    def _run(self):
        while True:
            chunk = self._queue.get()
            if chunk is None:
                return
            try:
                for line in self._lines(*chunk):
                    self._file.write(json.dumps(line, separators=(",", ":")) + "\n")
                self._file.flush()
                os.fsync(self._file.fileno())
            except (OSError, ValueError) as exc:  # disk full...: keep the session alive, report at close
                self.error = str(exc)

    def _write(self, obj):
        self._file.write(json.dumps(obj) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def _lines(self, raws, frames, other):
        if raws:
            m = len(raws)
            yield {"k": "raw",
                   "sensor": _enc([r[0] for r in raws], torch.int64, (m,)),
                   "time": _enc([r[1] for r in raws], torch.float64, (m,)),
                   "quat": _enc([c for r in raws for c in r[2].quat], torch.float32, (m, 4)),
                   "acc": _enc([c for r in raws for c in r[2].acc], torch.float32, (m, 3)),
                   "gyro": _enc([c for r in raws for c in (r[2].gyro or (0.0, 0.0, 0.0))], torch.float32, (m, 3)),
                   "has_gyro": _enc([r[2].gyro is not None for r in raws], torch.bool, (m,)),
                   "seq": _enc([-1 if r[2].seq is None else r[2].seq for r in raws], torch.int64, (m,)),
                   "t_us": _enc([-1 if r[2].t_us is None else r[2].t_us for r in raws], torch.int64, (m,))}
        if frames:
            t = len(frames)
            posed = [i for i, f in enumerate(frames) if f[4] is not None]
            j = frames[posed[0]][4].shape[0] if posed else len(skeleton.JOINTS)
            pose = torch.tensor([1.0, 0.0, 0.0, 0.0]).repeat(t, j, 1)   # identity where nothing was shown
            if posed:
                pose[posed] = matrix_to_quat(torch.stack([frames[i][4] for i in posed])).float()
            yield {"k": "frames",
                   "index": _enc([f[0] for f in frames], torch.int64, (t,)),
                   "time": _enc([f[1] for f in frames], torch.float64, (t,)),
                   "imu": _enc(torch.stack([f[2] for f in frames]).reshape(-1).tolist(), torch.float32,
                               (t, self.n, FEATURES)),
                   "gap": _enc([not x for f in frames for x in f[3]], torch.bool, (t, self.n)),
                   "posed": _enc([f[4] is not None for f in frames], torch.bool, (t,)),
                   "filled": _enc([f[5] for f in frames], torch.bool, (t,)),
                   "pose": _enc(pose.reshape(-1).tolist(), torch.float32, (t, j, 4)),
                   "root": _enc([float(c) for f in frames for c in (f[6] if f[6] is not None else _NO_ROOT)],
                                torch.float64, (t, 3))}
        yield from other


def recover(journal):
    """The take dict from a journal (complete lines only: a crash mid-line loses that line)."""
    head, raws, frames, cals, events = None, [], [], [], []
    with open(journal, encoding="ascii") as f:
        for text in f:
            try:
                line = json.loads(text)
            except json.JSONDecodeError:
                break  # the torn last line of a crashed session
            k = line.pop("k")
            if k == "head":
                head = line
            elif k == "raw":
                raws.append({key: _dec(v) for key, v in line.items()})
            elif k == "frames":
                chunk = {key: _dec(v) for key, v in line.items()}
                if "root" not in chunk:   # journals written before the root path was recorded
                    chunk["root"] = torch.full((chunk["index"].shape[0], 3), float("nan"), dtype=torch.float64)
                frames.append(chunk)
            elif k == "cal":
                cals.append({"time": line["time"], "heading": _dec(line["heading"]),
                             "mount": _dec(line["mount"]), "pose": line["pose"]})
            elif k == "event":
                events.append(line)
    if head is None:
        raise ValueError(f"{journal} is not a DualPose take journal (no head line)")
    n = len(head["sites"])
    raw_keys = {"sensor": (torch.int64, ()), "time": (torch.float64, ()), "quat": (torch.float32, (4,)),
                "acc": (torch.float32, (3,)), "gyro": (torch.float32, (3,)), "has_gyro": (torch.bool, ()),
                "seq": (torch.int64, ()), "t_us": (torch.int64, ())}
    frame_keys = {"index": (torch.int64, ()), "time": (torch.float64, ()), "imu": (torch.float32, (n, FEATURES)),
                  "gap": (torch.bool, (n,)), "posed": (torch.bool, ()), "filled": (torch.bool, ()),
                  "pose": (torch.float32, (len(skeleton.JOINTS), 4)), "root": (torch.float64, (3,))}

    def cat(chunks, keys):
        return {k: torch.cat([c[k] for c in chunks]) if chunks else torch.zeros((0,) + shape, dtype=dt)
                for k, (dt, shape) in keys.items()}

    fr = cat(frames, frame_keys)
    return {"format_version": head["format_version"], "sites": head["sites"], "fps": head["fps"],
            "protocol": head["protocol"], "raw": cat(raws, raw_keys),
            "imu": fr.pop("imu"), **fr, "calibration": cals, "events": events}


def _is_journal(path):
    """A journal starts with its JSON head line; a take file is a torch zip ("PK")."""
    with open(path, "rb") as f:
        start = f.read(64)
    return start.lstrip().startswith(b'{"k": "head"') or start.lstrip().startswith(b'{"k":"head"')


def load(path):
    """A take from its file, or recovered from its journal if the session never closed it."""
    from ...model.base.errors import DualPoseError
    path = pathlib.Path(path)
    not_take = f"{path} is not a DualPose take (record one with `dualpose live --take FILE`)"
    if path.is_file() and _is_journal(path):   # the journal itself, given as the take
        journal = path
        try:
            take = recover(journal)
        except (ValueError, KeyError, TypeError, UnicodeDecodeError) as exc:
            raise DualPoseError(f"{journal}: a damaged take journal ({exc}); nothing to recover") from None
        take["recovered"] = True
    elif path.is_file():
        try:
            take = torch.load(path, weights_only=True)
        except Exception as exc:   # never torch's advice to load it unsafely
            raise DualPoseError(f"{not_take}: it cannot be read safely ({type(exc).__name__})") from None
    elif journal_path(path).is_file():
        try:
            take = recover(journal_path(path))
        except (ValueError, KeyError, TypeError, UnicodeDecodeError) as exc:
            raise DualPoseError(f"{journal_path(path)}: a damaged take journal ({exc}); nothing to recover") \
                from None
        take["recovered"] = True
    else:
        raise DualPoseError(f"no take at {path} (nor its journal {journal_path(path).name})")
    if not isinstance(take, dict):
        raise DualPoseError(not_take)
    from ...model.base.dataset import kind_of_file
    what = kind_of_file(take)
    if what == "a model checkpoint":
        raise DualPoseError(f"{path} is a model checkpoint, not a take: give it as --model, and a take "
                            "recorded with `dualpose live --take FILE` as --take")
    if what == "clip":
        raise DualPoseError(f"{path} is a dataset clip, not a take: bake its source with `dualpose bake --bvh`, "
                            "or give a take recorded with `dualpose live --take FILE`")
    if take.get("format_version") != FORMAT_VERSION:
        raise DualPoseError(f"{path}: take format {take.get('format_version')}, this DualPose reads "
                            f"{FORMAT_VERSION}: record it again")
    missing = [k for k in ("sites", "imu", "raw") if k not in take]
    if missing:
        raise DualPoseError(f"{path}: a damaged take (no {', '.join(missing)}); record it again")
    return take
