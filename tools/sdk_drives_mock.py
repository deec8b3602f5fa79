#!/usr/bin/env python3
"""The official AgileX SDK (piper_sdk 0.6.2) and python-can 4.6.1 drive `hvla mock` over socketcand.

A CI check (`.ci/run` calls `tools/sdk_drives_mock.sh`, which sets up tools/.venv and builds hvla),
never on the product path. It starts `hvla mock --listen 127.0.0.1:0`, reads the bound address
from its first stdout line, and then:

* SDK on can_left: ``C_PiperInterface_V2("can_left", judge_flag=False, can_auto_init=False)``,
  ``CreateCanBus("can_left", bustype="socketcand")`` with ``CAN_CONFIG='{"host": ..., "port": ...}'``
  in the environment (python-can reads host and port from there: the SDK passes only channel,
  bustype, bitrate and its loopback flags; it opens two connections per bus, one it reads and one
  it writes), ``ConnectPort()``; enables the arm, switches to CAN control + MOVE J, commands joints
  and the gripper, and reads back joints, gripper, end pose (checked against the SDK's own FK),
  arm status, driver states and the firmware version; joint feedback near 200 Hz as the SDK's
  own counter measures it. Malformed lines arrive on another connection of the same bus meanwhile.
* python-can on can_right: two clients, each sees the other's frames and never its own, the
  firmware query answered, all IDs standard; a raw connection's malformed lines get
  ``< error … >`` replies and disturb nobody. (A python-can client must not itself be sent an
  ``< error … >``: its parser expects ``< error ID STAMP >`` and raises on anything else, with
  real socketcand too.)
* SIGINT ends the mock with exit 0.

Prints one ``ok: …`` line per check and a final ``sdk_drives_mock: PASS`` or
``sdk_drives_mock: FAIL …`` line; exits non-zero on failure.

    tools/.venv/bin/python tools/sdk_drives_mock.py --hvla target/debug/hvla
"""

import argparse
import importlib.metadata
import json
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time

PIPER_SDK_VERSION = "0.6.2"
PYTHON_CAN_VERSION = "4.6.1"
INSTALL = "python3 -m venv tools/.venv && tools/.venv/bin/pip install -r tools/requirements.txt"
# Upper bounds only: a healthy run takes a few seconds.
WAIT_S = 15.0


class Fail(Exception):
    pass


def check(cond, what):
    if not cond:
        raise Fail(what)
    print(f"ok: {what}", flush=True)


def wait_until(pred, what, timeout=WAIT_S, period=0.01, resend=None, resend_every_s=3.0):
    """Polls `pred` until it gives a value. `resend` (a query) is sent again every `resend_every_s` while nothing
    came: the SDK sends a query once, and one reply lost on a loaded machine must not read as a dead mock. How many
    sends it took is printed, so a mock that really drops queries still shows."""
    start = time.monotonic()
    deadline = start + timeout
    next_resend = start + resend_every_s
    sends = 1
    while time.monotonic() < deadline:
        value = pred()
        if value:
            if sends > 1:
                print(f"sdk_drives_mock: note: {what} took {sends} queries ({time.monotonic() - start:.1f} s)")
            return value
        if resend is not None and time.monotonic() >= next_resend:
            resend()
            sends += 1
            next_resend += resend_every_s
        time.sleep(period)
    raise Fail(f"timed out after {timeout:.0f} s waiting for {what} ({sends} queries sent)")


def check_versions():
    for dist, want in (("piper_sdk", PIPER_SDK_VERSION), ("python-can", PYTHON_CAN_VERSION)):
        try:
            have = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            have = None
        if have != want:
            raise Fail(f"need {dist}=={want}, found {have!r}; install with: {INSTALL}")


class Mock:
    """`hvla mock` as a child process; stderr is collected by a thread so the pipe never fills."""

    def __init__(self, hvla):
        self.proc = subprocess.Popen(
            [hvla, "mock", "--listen", "127.0.0.1:0", "--duration-s", "170"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.stderr = []
        threading.Thread(target=self._drain, daemon=True).start()
        line = [None]
        reader = threading.Thread(target=lambda: line.__setitem__(0, self.proc.stdout.readline()), daemon=True)
        reader.start()
        reader.join(WAIT_S)
        text = (line[0] or "").strip()
        if not text.startswith("listening on "):
            self.kill()
            raise Fail(f"hvla mock did not print `listening on ADDR` (got {text!r}); stderr: {''.join(self.stderr)}")
        host, port = text[len("listening on ") :].rsplit(":", 1)
        self.host, self.port = host, int(port)

    def _drain(self):
        for line in self.proc.stderr:
            self.stderr.append(line)

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def deg_milli(rad):
    return int(round(math.degrees(rad) * 1000))


def angle_diff_deg(a, b):
    return (a - b + 180.0) % 360.0 - 180.0


class RawClient:
    """A plain socketcand connection that sends malformed lines and reads what comes back."""

    def __init__(self, host, port, channel):
        self.sock = socket.create_connection((host, port), timeout=WAIT_S)
        self.buf = b""
        for command, reply in ((None, "< hi >"), (f"< open {channel} >", "< ok >"), ("< rawmode >", "< ok >")):
            if command:
                self.sock.sendall(command.encode())
            got = self.next_message()
            if got != reply:
                raise Fail(f"raw client on {channel}: expected {reply!r} after {command!r}, got {got!r}")

    def next_message(self):
        while b">" not in self.buf:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise Fail("the server closed a raw connection")
            self.buf += chunk
        msg, self.buf = self.buf.split(b">", 1)
        return msg.decode().strip() + " >"

    def errors_after(self, payload, count):
        """Sends `payload` and returns the first `count` `< error … >` messages that come back."""
        self.sock.sendall(payload)
        errors = []
        deadline = time.monotonic() + WAIT_S
        while len(errors) < count:
            if time.monotonic() > deadline:
                raise Fail(f"only {len(errors)} of {count} error replies to {payload!r}")
            msg = self.next_message()
            if msg.startswith("< error "):
                errors.append(msg)
        return errors

    def close(self):
        self.sock.close()


def sdk_drives_can_left(mock):
    from piper_sdk import C_PiperInterface_V2, LogLevel

    piper = C_PiperInterface_V2("can_left", judge_flag=False, can_auto_init=False, logger_level=LogLevel.WARNING)
    # The SDK sets python-can's logger to its own level; python-can warns for every frame that TCP
    # split over two reads ("Got incomplete message"), which is normal on a stream.
    logging.getLogger("can").setLevel(logging.ERROR)
    piper.CreateCanBus("can_left", bustype="socketcand")
    piper.ConnectPort()  # reader thread + PiperInit (limit and firmware queries)
    wait_until(lambda: piper.GetArmStatus().time_stamp > 0, "the first 0x2A1 through the SDK")
    check(True, "SDK connected to can_left over socketcand (two connections) and decodes feedback")

    raw = RawClient(mock.host, mock.port, "can_left")
    errors = raw.errors_after(b"garbage< send 800 1 0 >< send 151 9 >< nonsense >", 4)
    check(all(e.startswith("< error ") for e in errors), f"malformed lines on a third connection answered: {errors}")

    status = piper.GetArmStatus().arm_status
    check(int(status.ctrl_mode) == 0, f"starts in standby (ctrl_mode {status.ctrl_mode})")

    def enabled():
        piper.EnableArm(7)
        return all(piper.GetArmEnableStatus())

    wait_until(enabled, "all six drivers enabled (0x261-0x266 driver_enable_status)", period=0.05)
    check(True, "EnableArm(7): every driver reports enabled")

    target_rad = [0.2, 0.6, -0.5, 0.1, 0.3, -0.4]
    target = [deg_milli(q) for q in target_rad]
    stroke = 40000  # 0.001 mm: 40 mm

    def reached():
        # As the SDK demos do: mode, joints and gripper every cycle.
        piper.ModeCtrl(0x01, 0x01, 100, 0x00)
        piper.JointCtrl(*target)
        piper.GripperCtrl(stroke, 1000, 0x01, 0)
        js = piper.GetArmJointMsgs().joint_state
        q = [js.joint_1, js.joint_2, js.joint_3, js.joint_4, js.joint_5, js.joint_6]
        g = piper.GetArmGripperMsgs().gripper_state.grippers_angle
        return all(abs(a - b) <= 100 for a, b in zip(q, target)) and abs(g - stroke) <= 200

    wait_until(reached, f"joints at {target} (0.001 deg) and gripper at {stroke} (0.001 mm)", period=0.01)
    js = piper.GetArmJointMsgs().joint_state
    check(True, f"MOVE J: joints {[js.joint_1, js.joint_2, js.joint_3, js.joint_4, js.joint_5, js.joint_6]} reached")
    check(True, f"gripper stroke {piper.GetArmGripperMsgs().gripper_state.grippers_angle} reached")

    status = piper.GetArmStatus().arm_status
    check(
        int(status.ctrl_mode) == 0x01 and int(status.mode_feed) == 0x01 and int(status.arm_status) == 0x00,
        f"status: CAN control, MOVE J, normal (ctrl_mode {status.ctrl_mode}, mode_feed {status.mode_feed}, "
        f"arm_status {status.arm_status})",
    )

    # End pose (0x2A2-0x2A4, the mock's own DH table) against the SDK's FK of the reported joints.
    piper.EnableFkCal()
    time.sleep(0.1)
    fk = piper.GetFK("feedback")[-1]
    pose = piper.GetArmEndPoseMsgs().end_pose
    xyz_mm = [pose.X_axis / 1000, pose.Y_axis / 1000, pose.Z_axis / 1000]
    rpy_deg = [pose.RX_axis / 1000, pose.RY_axis / 1000, pose.RZ_axis / 1000]
    dpos = max(abs(a - b) for a, b in zip(xyz_mm, fk[:3]))
    drot = max(abs(angle_diff_deg(a, b)) for a, b in zip(rpy_deg, fk[3:]))
    check(dpos < 1.0 and drot < 0.5, f"end pose {xyz_mm} mm {rpy_deg} deg matches SDK FK within {dpos:.3f} mm, {drot:.3f} deg")

    low = piper.GetArmLowSpdInfoMsgs()
    motors = [getattr(low, f"motor_{i}") for i in range(1, 7)]
    check(
        all(m.foc_status.driver_enable_status and not m.foc_status.driver_error_status for m in motors)
        and all(m.vol > 0 for m in motors),
        f"driver states: enabled, no error, voltage {[m.vol for m in motors]} (0.1 V)",
    )

    piper.SearchPiperFirmwareVersion()
    version = wait_until(
        lambda: (lambda v: v if isinstance(v, str) and len(v) == 8 else None)(piper.GetPiperFirmwareVersion()),
        "the firmware version (0x4AF)",
        resend=piper.SearchPiperFirmwareVersion,
    )
    check(version == "S-V1.8-6", f"firmware version {version!r}")

    # The SDK's own rate counters: frames per 0.1 s window times 10, median over a second. The
    # counter assumes each window lasts exactly 0.1 s; while the SDK's reader thread holds the GIL
    # the windows run long and it reads high (10-15 % on a busy machine), hence the band. The exact
    # rate, from the frames' stamps, is checked with python-can below.
    samples = []
    for _ in range(10):
        time.sleep(0.1)
        samples.append((piper.GetArmJointMsgs().Hz, piper.GetArmHighSpdInfoMsgs().Hz, piper.GetArmLowSpdInfoMsgs().Hz))
    joint_hz, high_hz, low_hz = (sorted(s[i] for s in samples)[len(samples) // 2] for i in range(3))
    check(160 <= joint_hz <= 250, f"joint feedback {joint_hz:.0f} Hz as the SDK measures it (200 Hz)")
    check(160 <= high_hz <= 250 and 30 <= low_hz <= 50, f"motor feedback {high_hz:.0f} Hz / {low_hz:.0f} Hz (200 / 40)")

    errors = raw.errors_after(b"< send 12345678 1 0 >", 1)
    check("extended" in errors[0], f"an extended ID is refused by name: {errors[0]}")
    raw.close()
    piper.DisableArm(7)
    # Closing the buses under the SDK's reader thread makes python-can log "Bad file descriptor".
    logging.getLogger("can").setLevel(logging.CRITICAL)
    piper.DisconnectPort()


def python_can_on_can_right(mock):
    import can

    logging.getLogger("can").setLevel(logging.ERROR)  # see sdk_drives_can_left

    def bus():
        return can.Bus(interface="socketcand", channel="can_right", host=mock.host, port=mock.port)

    a, b = bus(), bus()
    try:
        marker = can.Message(arbitration_id=0x7EE, data=[1, 2, 3], is_extended_id=False)
        a.send(marker)
        a.send(can.Message(arbitration_id=0x4AF, data=[1, 0, 0, 0, 0, 0, 0, 0], is_extended_id=False))
        seen_marker, firmware, ids, extended = False, b"", set(), 0
        deadline = time.monotonic() + WAIT_S
        while not (seen_marker and len(firmware) >= 88):
            if time.monotonic() > deadline:
                raise Fail(f"python-can b: marker {seen_marker}, firmware bytes {len(firmware)}")
            m = b.recv(1.0)
            if m is None:
                continue
            ids.add(m.arbitration_id)
            extended += m.is_extended_id
            if m.arbitration_id == 0x7EE and bytes(m.data) == b"\x01\x02\x03":
                seen_marker = True
            if m.arbitration_id == 0x4AF and bytes(m.data) != b"\x01" + b"\x00" * 7:
                firmware += bytes(m.data)
        check(True, "python-can: a second client on can_right sees the first one's frame")
        check(b"S-V1.8-6" in firmware, "python-can: the firmware query is answered (0x4AF stream has S-V1.8-6)")

        # The exact feedback rate from the server's stamps (its monotonic clock, microseconds).
        stamps = {0x2A5: [], 0x261: []}
        until = time.monotonic() + 2.0
        while time.monotonic() < until:
            m = b.recv(0.1)
            if m is None:
                continue
            ids.add(m.arbitration_id)
            extended += m.is_extended_id
            if m.arbitration_id in stamps:
                stamps[m.arbitration_id].append(m.timestamp)
        check(extended == 0 and {0x2A1, 0x2A5, 0x251, 0x261} <= ids, "python-can: standard IDs only, feedback seen")
        rates = {i: (len(t) - 1) / (t[-1] - t[0]) for i, t in stamps.items() if len(t) > 2}
        check(
            abs(rates.get(0x2A5, 0) - 200) < 2 and abs(rates.get(0x261, 0) - 40) < 1,
            f"python-can: 0x2A5 at {rates.get(0x2A5, 0):.1f} Hz, 0x261 at {rates.get(0x261, 0):.1f} Hz (server stamps)",
        )

        raw = RawClient(mock.host, mock.port, "can_right")
        errors = raw.errors_after(b"< send 7EE 2 1 >< frame 123 1.0 00 >\x00\xff", 3)
        check(len(errors) == 3, f"malformed lines between python-can clients answered: {errors}")
        raw.close()

        # a never receives its own frame back; everything it does receive parses.
        until = time.monotonic() + 0.5
        own = 0
        while time.monotonic() < until:
            m = a.recv(0.05)
            if m is not None and m.arbitration_id == 0x7EE:
                own += 1
        check(own == 0, "python-can: a client never sees its own frames")
        m = b.recv(1.0)
        check(m is not None, "python-can: still receiving after the malformed lines")
    finally:
        a.shutdown()
        b.shutdown()


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--hvla", default="target/debug/hvla", help="the hvla binary")
    args = parser.parse_args()
    started = time.monotonic()
    mock = None
    try:
        check_versions()
        mock = Mock(args.hvla)
        check(True, f"hvla mock listening on {mock.host}:{mock.port}")
        os.environ["CAN_CONFIG"] = json.dumps({"host": mock.host, "port": mock.port})
        sdk_drives_can_left(mock)
        python_can_on_can_right(mock)
        mock.proc.send_signal(signal.SIGINT)
        try:
            code = mock.proc.wait(WAIT_S)
        except subprocess.TimeoutExpired:
            raise Fail("hvla mock did not end within 15 s of SIGINT")
        time.sleep(0.1)  # the stderr thread reads the last lines
        summary = [l.strip() for l in mock.stderr if "stopped after" in l]
        check(code == 0 and summary, f"SIGINT ends hvla mock with exit 0 ({summary[-1] if summary else 'no summary'})")
    except Exception as e:  # noqa: BLE001 - every failure ends in the FAIL line
        if mock is not None:
            mock.kill()
            sys.stderr.write("".join(mock.stderr[-20:]))
        kind = "" if isinstance(e, Fail) else f"{type(e).__name__}: "
        print(f"sdk_drives_mock: FAIL ({time.monotonic() - started:.1f} s): {kind}{e}", flush=True)
        return 1
    print(f"sdk_drives_mock: PASS ({time.monotonic() - started:.1f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
