"""Serial layer: parsers, CRC, sequence numbers, ports and the pty emulator (no bpy)."""
import math
import os
import random
import struct
import time

import pytest
import serial
from dualpose.addon.core.devices import bno08x_rvc, emulator, hub, ports, timebase, witmotion

Emulator = emulator.Emulator




WIT_Q = (0.69147, -0.23465, 0.11609, -0.67328)
WIT_ANGLES = (-29.13, -8.94, -86.15)  # roll, pitch, yaw from WitMotion's manual


def close(a, b, tol):
    return len(a) == len(b) and all(abs(x - y) <= tol for x, y in zip(a, b, strict=True))


def feed_all(parser, data, step=None):
    out = []
    if step is None:
        return parser.feed(data)
    for i in range(0, len(data), step):
        out += parser.feed(data[i:i + step])
    return out


def hub_sample(i=0, sid=3, gyro=True):
    q = witmotion.euler_zyx_to_quat(10.0 + i, -20.0, 30.0 + 2 * i)
    return hub.HubSample(sid, (65530 + i) & 0xFFFF, 4_294_967_000 + 16_667 * i, q,
                         (0.1 * i, -0.2, 9.81), (0.5, -0.25, 0.125 * i) if gyro else None)


def wit_stream(n):
    return b"".join(witmotion.encode_sample(witmotion.euler_zyx_to_quat(i, 2 * i, -3 * i),
                                            (0.01 * i, 0, 1), (i, -i, 0.5)) for i in range(n))


def rvc_stream(n):
    return b"".join(bno08x_rvc.encode_sample(i, witmotion.euler_zyx_to_quat(i, -i, 5 * i), (0, 0.01 * i, 1))
                    for i in range(n))


def hub_stream(n):
    return b"".join(hub.encode_binary(hub_sample(i, gyro=i % 2 == 0)) for i in range(n))


def csv_stream(n):
    return b"".join(hub.encode_csv(hub_sample(i, gyro=i % 2 == 0)) for i in range(n))


STREAMS = {
    "witmotion": (witmotion.WitMotionParser, wit_stream),
    "rvc": (bno08x_rvc.RvcParser, rvc_stream),
    "hub-binary": (hub.HubBinaryParser, hub_stream),
    "hub-csv": (hub.HubCsvParser, csv_stream),
}


# --- WitMotion -------------------------------------------------------------------------------

def test_witmotion_manual_example_angles():
    assert close(witmotion.quat_to_euler_zyx(WIT_Q), WIT_ANGLES, 0.01)
    assert close(witmotion.euler_zyx_to_quat(*WIT_ANGLES), WIT_Q, 1e-4)


def test_witmotion_angles_match_rotation_matrices():
    import torch
    from dualpose.model.base import rotations
    q = witmotion.euler_zyx_to_quat(12.0, -34.0, 56.0)
    m = rotations.quat_to_matrix(torch.tensor(q, dtype=torch.float64))
    # Blender's 'XYZ' applies X first: R = Rz Ry Rx, the same as ZYX roll/pitch/yaw.
    m2 = rotations.euler_to_matrix(torch.tensor([12.0, -34.0, 56.0], dtype=torch.float64).deg2rad(), "XYZ")
    assert torch.allclose(m, m2, atol=1e-9)


def test_witmotion_golden_frames():
    body = b"\x55\x59" + struct.pack("<4h", 22658, -7689, 3804, -22062)  # round(q * 32768)
    assert witmotion.encode_quat(WIT_Q) == body + bytes((sum(body) & 0xFF,))
    frame = bytes.fromhex("5551" + "0000" + "0000" + "0008" + "c409")
    frame += bytes((sum(frame) & 0xFF,))
    assert frame == witmotion.encode_acc((0.0, 0.0, 1.0), 25.0)
    p = witmotion.WitMotionParser()
    out = p.feed(witmotion.encode_sample(WIT_Q, (0.0, 0.0, 1.0), (10.0, -20.0, 30.0)))
    assert len(out) == 1
    s = out[0]
    assert close(s.quat, WIT_Q, 1 / 32768)
    assert close(s.angle, WIT_ANGLES, 0.01)
    assert close(s.acc, (0, 0, 1), 1e-9) and close(s.acc_ms2, (0, 0, 9.80665), 1e-9)
    assert close(s.gyro, (10, -20, 30), 2000 / 32768)
    assert s.temperature == 25.0
    assert p.frames == 4 and p.bad_frames == 0 and p.bad_bytes == 0


@pytest.mark.slow   # the emulator streams in real time over a pty: the reader keeps up or loses bytes
def test_witmotion_yaw_zero_command():
    """What the command does, on the emulator as on a WT901: the heading it had becomes zero, roll
    and pitch stay. Sent before the stream starts, so every sample is after it (no timing)."""
    c, s = math.cos(math.radians(15)), math.sin(math.radians(15))
    c5, s5 = math.cos(math.radians(5)), math.sin(math.radians(5))
    q = (c * c5, c * s5, s * s5, s * c5)   # Rz(30 deg) Rx(10 deg), w first
    for command, yaw in ((b"", 30.0), (b"\x00\x00" + witmotion.YAW_ZERO_COMMAND, 0.0)):
        emu = Emulator([[(q, (0.0, 0.0, 9.80665), (0.0, 0.0, 0.0))]] * 10, "witmotion",
                       per_sensor_ports=True, rate=200.0)
        (path,) = emu.open()
        try:
            with serial.Serial(path, 115200, timeout=0.02) as port:
                port.write(command)
                port.flush()
                emu.start()
                got = read_port_started(path, witmotion.WitMotionParser(), emu, limit=30.0)
        finally:
            emu.stop()
        assert got and all(close(g.angle, (10.0, 0.0, yaw), 0.02) for g in got), [g.angle for g in got[:3]]


def test_witmotion_angle_only_device():
    p = witmotion.WitMotionParser()
    data = b"".join(witmotion.encode_acc((0, 0, 1)) + witmotion.encode_angle((5.0, 10.0, 20.0))
                    for _ in range(5))
    out = p.feed(data)
    assert len(out) == 5 - witmotion.ANGLE_ONLY_AFTER + 1
    assert close(witmotion.quat_to_euler_zyx(out[-1].quat), (5, 10, 20), 0.01)
    assert out[-1].acc == (0.0, 0.0, 1.0)


def test_witmotion_one_bad_quat_loses_one_sample():
    p = witmotion.WitMotionParser()
    data = wit_stream(2) + witmotion.encode_sample(WIT_Q, checksum_ok=False) + wit_stream(2)
    out = p.feed(data)
    assert len(out) == 4 and p.bad_frames == 1


def test_witmotion_stray_0x55_in_payload():
    # temperature 0x5555 puts sync bytes in the payload; start mid-frame, after garbage.
    frame = witmotion.encode_sample(WIT_Q, (0.0, 0.0, 1.0), temperature_c=0x5555 / 100)
    assert frame[8:10] == b"\x55\x55"
    p = witmotion.WitMotionParser()
    out = p.feed(b"\x55\x51\x55\x55\x00" + frame[5:11] + frame)
    assert len(out) == 1 and close(out[0].quat, WIT_Q, 1 / 32768)
    assert out[0].temperature == pytest.approx(0x5555 / 100)
    assert p.bad_bytes > 0


# --- BNO08x RVC ------------------------------------------------------------------------------

def test_rvc_golden_frame():
    # Index 0x42, yaw 1.00 deg, pitch -2.00, roll 3.00, acc (-1 mg, 2 mg, 1000 mg).
    body = bytes.fromhex("42" "6400" "38ff" "2c01" "ffff" "0200" "e803" "000000")
    frame = b"\xaa\xaa" + body + bytes((sum(body) & 0xFF,))
    assert frame == bno08x_rvc.encode_frame(0x42, (1.0, -2.0, 3.0), (-0.001, 0.002, 1.0))
    p = bno08x_rvc.RvcParser()
    (s,) = p.feed(frame)
    assert s.index == 0x42 and s.ypr == (1.0, -2.0, 3.0)
    assert close(s.acc, (-0.001, 0.002, 1.0), 1e-12)
    assert close(s.acc_ms2, (-0.001 * 9.80665, 0.002 * 9.80665, 9.80665), 1e-12)
    assert close(s.quat, witmotion.euler_zyx_to_quat(3.0, -2.0, 1.0), 1e-12)


def test_rvc_quat_roundtrip_and_stray_header():
    q = witmotion.euler_zyx_to_quat(-29.13, -8.94, -86.15)
    frame = bno08x_rvc.encode_sample(7, q, spare=(0xAA, 0xAA, 0xAA))
    p = bno08x_rvc.RvcParser()
    out = p.feed(b"\xaa\x13\xaa" + frame[4:] + frame + frame)
    assert len(out) == 2 and close(out[0].quat, q, 2e-4)
    assert p.bad_bytes > 0


# --- hub -------------------------------------------------------------------------------------

def test_crc16_ccitt_false_known_answer():
    assert hub.crc16_ccitt_false(b"123456789") == 0x29B1
    assert hub.crc16_ccitt_false(b"") == 0xFFFF


def test_hub_binary_golden_frame():
    s = hub.HubSample(2, 0x1234, 0x89ABCDEF, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 9.80665))
    f = hub.encode_binary(s)
    assert len(f) == hub.LEN_NO_GYRO == 41
    assert f[:2] == b"\xd5\x50" and f[2] == 1 and f[3] == 2
    assert f[4:6] == b"\x34\x12" and f[6:10] == bytes.fromhex("efcdab89")
    assert f[10:14] == bytes.fromhex("0000803f") and f[38] == 0
    assert int.from_bytes(f[-2:], "little") == hub.crc16_ccitt_false(f[2:-2])
    g = hub.encode_binary(hub_sample())
    assert len(g) == hub.LEN_GYRO == 53 and g[38] == 1
    out = hub.HubBinaryParser().feed(f + g)
    assert out[0] == hub.HubSample(2, 0x1234, 0x89ABCDEF, (1.0, 0.0, 0.0, 0.0), out[0].acc)
    assert close(out[0].acc, (0, 0, 9.80665), 1e-6)
    assert close(out[1].gyro, hub_sample().gyro, 1e-6) and out[1].seq == 65530


def test_hub_csv_golden_line():
    s = hub.HubSample(1, 7, 1000, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 9.81))
    line = hub.encode_csv(s, digits=2)
    body = b"1,7,1000,1.00,0.00,0.00,0.00,0.00,0.00,9.81"
    x = 0
    for b in body:
        x ^= b
    assert line == body + b"*%02X\n" % x
    p = hub.HubCsvParser()
    out = p.feed(b"# comment\r\n\r\n" + line.replace(b"\n", b"\r\n") + hub.encode_csv(hub_sample()))
    assert out[0] == hub.HubSample(1, 7, 1000, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 9.81))
    assert close(out[1].gyro, hub_sample().gyro, 1e-6) and p.bad_frames == 0
    nan = hub.encode_csv(hub.HubSample(1, 7, 1000, (math.nan, 0, 0, 0), (0, 0, 0)))
    assert nan.startswith(b"1,7,1000,nan,") and hub.parse_csv_line(nan[:-1]) is None


def test_hub_stray_sync_resync():
    f = hub.encode_binary(hub_sample())
    p = hub.HubBinaryParser()
    out = p.feed(b"\xd5\x50\x01\xd5" + f[7:] + b"\xd5\x50\xd5" + f + f)
    assert len(out) == 2 and p.bad_bytes > 0


# --- all parsers -----------------------------------------------------------------------------

@pytest.mark.parametrize("name", STREAMS)
def test_split_at_every_offset(name):
    make, stream = STREAMS[name]
    data = stream(3)
    whole = make().feed(data)
    assert len(whole) >= 2
    for cut in range(len(data) + 1):
        p = make()
        assert p.feed(data[:cut]) + p.feed(data[cut:]) == whole, cut
    assert feed_all(make(), data, step=1) == whole


@pytest.mark.parametrize("name", STREAMS)
def test_garbage_resync_within_one_frame(name):
    make, stream = STREAMS[name]
    data = stream(4)
    good = make().feed(data)
    rng = random.Random(1)
    for trial in range(50):
        junk = bytes(rng.randrange(256) for _ in range(rng.randint(1, 30)))
        junk += b"\n" if name == "hub-csv" else bytes((rng.choice([0x55, 0xAA, 0xD5]),))
        p = make()
        assert p.feed(junk + data) == good, trial
        assert p.bad_bytes > 0


@pytest.mark.parametrize("name", STREAMS)
def test_bad_checksum_rejected_and_counted(name):
    make, stream = STREAMS[name]
    data = bytearray(stream(3))
    good = make().feed(bytes(data))
    # spoil the checksum of the last frame / line
    if name == "hub-csv":
        data[-2] = ord("0") if data[-2] != ord("0") else ord("1")
    else:
        data[-1] ^= 0xFF
    p = make()
    out = p.feed(bytes(data))
    assert out == good[:-1] and p.bad_frames >= 1


@pytest.mark.parametrize("name", STREAMS)
def test_fuzz_never_raises_and_resyncs(name):
    make, stream = STREAMS[name]
    rng = random.Random(1234)
    p = make()
    p.feed(bytes(rng.randrange(256) for _ in range(100_000)))
    clean = stream(20)
    mutated = bytearray(clean * 250)
    for _ in range(2000):
        mutated[rng.randrange(len(mutated))] = rng.randrange(256)
    for i in range(0, len(mutated), 97):
        p.feed(bytes(mutated[i:i + 97]))
    # after a clean separator, good data parses exactly
    sep = b"\n" if name == "hub-csv" else b""
    good = make().feed(clean)
    out = p.feed(sep + bytes(64) + sep + clean)
    assert out[-len(good):] == good
    assert p.bad_bytes > 0


# --- sequence numbers ------------------------------------------------------------------------

def test_sequence_wrap_and_drops():
    t = timebase.SequenceTracker(bits=16)
    assert [t.update(s) for s in (65533, 65534, 65535, 0, 1, 4, 4, 10)] == [0, 0, 0, 0, 0, 2, 0, 5]
    assert t.dropped == 7 and t.duplicates == 1
    assert t.update(9) == 0 and t.resets == 1
    r = timebase.SequenceTracker(bits=8)
    assert r.update(255) == 0 and r.update(1) == 1


# --- ports -----------------------------------------------------------------------------------

def test_open_missing_port_message():
    with pytest.raises(ports.DeviceError) as e:
        ports.open_port("/dev/ttyDOESNOTEXIST9", 115200)
    msg = str(e.value)
    assert "/dev/ttyDOESNOTEXIST9" in msg and "not found" in msg and "--list-ports" in msg


def test_open_permission_message(monkeypatch):
    def deny(*a, **k):
        raise serial.SerialException(13, "could not open port /dev/ttyUSB0: [Errno 13] Permission denied")
    monkeypatch.setattr(serial, "serial_for_url", deny)
    with pytest.raises(ports.DeviceError) as e:
        ports.open_port("/dev/ttyUSB0")
    assert "dialout" in str(e.value) and "sudo usermod -aG dialout $USER" in str(e.value)


def test_open_loop_url_and_list_ports(monkeypatch):
    with ports.open_port("loop://", 115200) as s:
        s.write(b"abc")
        assert s.read(3) == b"abc"
    # pyserial's own port records (this machine may have none): a CH340 adapter, a port whose
    # driver reports no USB ids and no description, listed by device name.
    from serial.tools.list_ports_common import ListPortInfo
    ch340, bare = ListPortInfo("/dev/ttyUSB1", skip_link_detection=True), ListPortInfo("/dev/ttyS0",
                                                                                       skip_link_detection=True)
    ch340.vid, ch340.pid, ch340.serial_number, ch340.description = 0x1A86, 0x7523, "A1", "USB Serial"
    bare.description = None
    monkeypatch.setattr(ports._list_ports, "comports", lambda: [ch340, bare])
    assert ports.list_ports() == [ports.PortInfo("/dev/ttyS0", "", "", ""),
                                  ports.PortInfo("/dev/ttyUSB1", "USB Serial", "1A86:7523", "A1")]


# --- emulator over a real pty ----------------------------------------------------------------

def take(n_frames, n_sensors, gyro=True):
    frames = []
    for k in range(n_frames):
        frames.append([{"quat": witmotion.euler_zyx_to_quat(5 * s + k, -k, 3 * k - 40 * s),
                        "acc": (0.1 * k, -0.2 * s, 9.81),
                        "gyro": (0.01 * k, 0.02 * s, -0.5) if gyro else None}
                       for s in range(n_sensors)])
    return frames


def read_port(path, parser, emu, limit=10.0):
    out = []
    with serial.Serial(path, 115200, timeout=0.05) as port:
        emu.start()
        end = time.monotonic() + limit
        while time.monotonic() < end:
            data = port.read(4096)
            out += parser.feed(data)
            if not data and emu.finished.is_set():
                break
    return out


def check_sample(protocol, got, want, sensor):
    q, acc, gyro = want["quat"], want["acc"], want["gyro"]
    if protocol.startswith("hub"):
        assert got.sensor_id == sensor
        tol = 1e-5
        assert close(got.quat, q, tol) and close(got.acc, acc, tol) and close(got.gyro, gyro, tol)
    elif protocol == "witmotion":
        assert close(got.quat, q, 1 / 32768) and close(got.acc_ms2, acc, 16 / 32768 * 9.81)
        assert close(got.gyro_rads, gyro, math.radians(2000 / 32768))
    else:
        assert close(got.quat, q, 2e-4) and close(got.acc_ms2, acc, 0.01)


PARSERS = {"hub-binary": hub.HubBinaryParser, "hub-csv": hub.HubCsvParser,
           "witmotion": witmotion.WitMotionParser, "rvc": bno08x_rvc.RvcParser}


@pytest.mark.slow   # real-time streaming over ptys, read against a deadline: decided by the clock
@pytest.mark.parametrize("protocol,per_sensor", [("hub-binary", False), ("hub-csv", False),
                                                 ("hub-binary", True), ("witmotion", True), ("rvc", True)])
def test_emulator_end_to_end(protocol, per_sensor):
    frames = take(20, 3)
    emu = Emulator(frames, protocol, per_sensor_ports=per_sensor, rate=200.0, hold_seconds=0.02,
                   split_rate=0.5, stray_sync=True, seed=3)
    paths = emu.open()
    assert len(paths) == (3 if per_sensor else 1) and all(os.path.exists(p) for p in paths)
    try:
        if per_sensor:
            # read all ports at once: open every slave before streaming starts
            ports_ = [serial.Serial(p, 115200, timeout=0.02) for p in paths]
            parsers = [PARSERS[protocol]() for _ in paths]
            got = [[] for _ in paths]
            emu.start()
            end = time.monotonic() + 10
            while time.monotonic() < end:
                idle = True
                for i, port in enumerate(ports_):
                    data = port.read(4096)
                    idle &= not data
                    got[i] += parsers[i].feed(data)
                if idle and emu.finished.is_set():
                    break
            for port in ports_:
                port.close()
            for s in range(3):
                want = [frames[0]] * 4 + frames
                assert len(got[s]) == len(want)
                for g, w in zip(got[s], want, strict=True):
                    check_sample(protocol, g, w[s], s)
        else:
            got = read_port(paths[0], PARSERS[protocol](), emu)
            want = [(f[s], s) for f in [frames[0]] * 4 + frames for s in range(3)]
            assert len(got) == len(want)
            for g, (w, s) in zip(got, want, strict=True):
                check_sample(protocol, g, w, s)
            assert [g.seq for g in got[::3]] == list(range(24))
    finally:
        emu.stop()


@pytest.mark.slow   # as above: real-time streaming over a pty
@pytest.mark.parametrize("protocol", ["hub-binary", "hub-csv", "witmotion", "rvc"])
def test_emulator_faults(protocol):
    frames = take(60, 1, gyro=protocol != "rvc")
    emu = Emulator(frames, protocol, per_sensor_ports=True, rate=400.0, garbage_rate=0.3,
                   drop_rate=0.1, bad_checksum_rate=0.1, split_rate=0.5, stray_sync=True, seed=11)
    (path,) = emu.open()
    parser = PARSERS[protocol]()
    try:
        got = read_port(path, parser, emu)
    finally:
        emu.stop()
    statuses = [st for _, _, st in emu.sent[0]]
    assert {"ok", "dropped", "bad"} <= set(statuses)
    want = [frames[i][0] for _, i, st in emu.sent[0] if st == "ok"]
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        if protocol == "rvc":
            w = dict(w, gyro=None)
            assert close(g.quat, w["quat"], 2e-4)
        else:
            check_sample(protocol, g, w, 0)
    assert parser.bad_frames >= statuses.count("bad")
    if protocol.startswith("hub"):  # sequence numbers account for every lost sample
        ok = [i for i, st in enumerate(statuses) if st == "ok"]
        seqs = timebase.SequenceTracker()
        assert sum(seqs.update(g.seq) for g in got) == len(statuses[ok[0]:ok[-1]]) - len(ok) + 1


@pytest.mark.slow
def test_emulator_unplug_and_replug():
    """On ptys in real time (slow tier): how many samples a reader sees before the unplug depends
    on the machine's load, so only what the schedule fixes is asserted, and the waits are long."""
    frames = take(80, 1)
    replugged = []
    emu = Emulator(frames, "hub-binary", per_sensor_ports=True, rate=200.0, unplug_after=0.1,
                   replug_delay=0.05, on_replug=replugged.append)
    (old,) = emu.open()
    got = []
    parser = hub.HubBinaryParser()
    try:
        with serial.Serial(old, 115200, timeout=0.02) as port:
            emu.start()
            with pytest.raises(serial.SerialException):
                end = time.monotonic() + 60
                while time.monotonic() < end:
                    got += parser.feed(port.read(4096))
        # 200 Hz, unplugged at 0.1 s: frames 0..19 are sent; a reader gets a prefix of them. The
        # port closes before the emulator logs the unplug: wait for the log on a loaded machine.
        deadline = time.monotonic() + 60
        while "unplugged" not in {st for _, _, st in emu.sent[0]} and time.monotonic() < deadline:
            time.sleep(0.01)
        log = [(i, st) for _, i, st in emu.sent[0]]
        before = [i for i, st in log[:[st for _, st in log].index("unplugged")] if st == "ok"]
        assert before == list(range(20)) and [g.seq for g in got] == before[:len(got)]
        deadline = time.monotonic() + 60
        while not replugged and time.monotonic() < deadline:
            time.sleep(0.01)
        assert replugged and emu.paths == replugged[0]  # the kernel may reuse the number
        later = read_port_started(replugged[0][0], hub.HubBinaryParser(), emu, limit=60.0)
        assert later and later[-1].seq == 79
        assert "unplugged" in {st for _, _, st in emu.sent[0]}
    finally:
        emu.stop()


def read_port_started(path, parser, emu, limit=5.0):
    out = []
    with serial.Serial(path, 115200, timeout=0.02) as port:
        end = time.monotonic() + limit
        while time.monotonic() < end:
            data = port.read(4096)
            out += parser.feed(data)
            if not data and emu.finished.is_set():
                break
    return out
