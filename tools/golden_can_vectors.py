#!/usr/bin/env python3
"""Golden CAN vectors from the official AgileX SDK (piper_sdk 0.6.2).

Cross-check tool for the Rust codec in drivers/. It is never on the product
path: nothing in the hvla runtime imports or runs it. It drives the SDK's own
encoders and decoders and writes what they produce to a JSON fixture that the
Rust tests read.

Regenerate (from the repository root):

    python3 -m venv tools/.venv && tools/.venv/bin/pip install -r tools/requirements.txt \
        && tools/.venv/bin/python tools/golden_can_vectors.py \
           --out drivers/tests/fixtures/piper_sdk_golden.json

How the vectors are made
------------------------
* encode: a ``C_PiperInterface_V2`` is given a python-can ``virtual`` bus
  (``CreateCanBus(..., bustype="virtual")``); its interface methods
  (``JointCtrl``, ``JointMitCtrl``, ...) are called and every frame they put on
  the bus is captured by a second virtual endpoint on the same channel
  (``path: "interface"``).  Messages without a usable interface method are
  built as SDK message objects and passed to ``C_PiperParserV2.EncodeMessage``
  (``path: "parser.EncodeMessage"``).
* decode: frames are sent over a virtual bus into two running
  ``C_PiperInterface_V2`` instances (their own reader threads decode them).
  One has the SDK's abnormal-data filter switched off (its Get* values are
  recorded); the other keeps the SDK default (filter on) and only tells whether
  the SDK would have accepted the frame (``sdk_filter_accepts``).  The harness
  waits for each frame by wrapping the SDK transport's receive callback
  (``C_STD_CAN.callback_function``); the decoding itself is the SDK's.
  If a frame is not seen within the timeout the vector falls back to
  ``C_PiperParserV2.DecodeMessage`` and says so (``path``).
* firmware_string: multi-frame 0x4AF replies are sent into the running
  interface after ``SearchPiperFirmwareVersion()`` and
  ``GetPiperFirmwareVersion()`` is recorded.

Everything is seeded; keys are sorted; reruns are byte-identical.
"""

import argparse
import importlib.metadata
import json
import math
import os
import random
import sys
import threading

REGENERATE = (
    "python3 -m venv tools/.venv && tools/.venv/bin/pip install -r tools/requirements.txt"
    " && tools/.venv/bin/python tools/golden_can_vectors.py"
    " --out drivers/tests/fixtures/piper_sdk_golden.json"
)
GENERATOR = "tools/golden_can_vectors.py"
PIPER_SDK_VERSION = "0.6.2"
PYTHON_CAN_VERSION = "4.6.1"
DEFAULT_SEED = 20240601
WAIT_S = 5.0
# The SDK logs an error/warning for some deliberately refused calls; those are
# recorded in the fixture (sdk_error / note), so keep its console output quiet.
SDK_LOG_LEVEL_NAME = "CRITICAL"

INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1
INT16_MIN, INT16_MAX = -(2**15), 2**15 - 1


def _check_versions():
    have = {}
    for dist, want in (("piper_sdk", PIPER_SDK_VERSION), ("python-can", PYTHON_CAN_VERSION)):
        try:
            have[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            have[dist] = None
        if have[dist] != want:
            sys.exit(
                f"{GENERATOR}: need {dist}=={want}, found {have[dist]!r}. "
                f"Install with: {REGENERATE.split(' && tools/.venv/bin/python')[0]}"
            )


_check_versions()

import can  # noqa: E402
from piper_sdk import C_PiperInterface_V2, LogLevel  # noqa: E402
from piper_sdk.protocol.protocol_v2 import C_PiperParserV2  # noqa: E402
from piper_sdk.piper_msgs.msg_v2 import ArmMsgType, PiperMessage  # noqa: E402
from piper_sdk.piper_msgs.msg_v2.transmit import (  # noqa: E402
    ArmMsgInstructionResponseConfig,
    ArmMsgJointMitCtrl,
)


SDK_LOG_LEVEL = getattr(LogLevel, SDK_LOG_LEVEL_NAME)


def _err(e):
    return f"{type(e).__name__}: {e}"


def _frame(msg):
    return {"id": int(msg.arbitration_id), "dlc": int(msg.dlc), "data": bytes(msg.data).hex()}


def _enum(e):
    return {"name": e.name, "value": int(e)}


def _plain(v):
    """SDK value -> JSON value (ints stay ints, bools stay bools, floats repr)."""
    if isinstance(v, bool):
        return v
    if hasattr(v, "name") and isinstance(v, int):  # IntEnum
        return _enum(v)
    if isinstance(v, int):
        return int(v)
    if isinstance(v, float):
        return float(v)
    raise TypeError(f"unexpected SDK value {v!r}")


def _attrs(obj, names, prefix=""):
    return {prefix + n: _plain(getattr(obj, n)) for n in names}


def _bits(obj, prefix):
    return {f"{prefix}.{k}": bool(v) for k, v in vars(obj).items()}


# --------------------------------------------------------------------------- encode


class EncodeHarness:
    CHANNEL = "hvla-golden-encode"

    def __init__(self):
        self.piper = C_PiperInterface_V2(
            "hvla-golden-encode-iface", judge_flag=False, can_auto_init=False, logger_level=SDK_LOG_LEVEL
        )
        self.piper.CreateCanBus(self.CHANNEL, bustype="virtual", judge_flag=False)
        # The SDK's own receive endpoint would queue every frame it sends (no
        # reader thread runs here); drop it so only the capture endpoint listens.
        tp = self.piper.GetCanBus()
        tp.recv_bus.shutdown()
        tp.recv_bus = can.Bus(channel=self.CHANNEL + "-unused-rx", interface="virtual")
        self.cap = can.Bus(channel=self.CHANNEL, interface="virtual")
        self.vectors = []

    def close(self):
        tp = self.piper.GetCanBus()
        for b in (tp.recv_bus, tp.send_bus, self.cap):
            b.shutdown()

    def _drain(self):
        frames = []
        while True:
            m = self.cap.recv(0)
            if m is None:
                return frames
            frames.append(_frame(m))

    def call(self, method, tag, note=None, **kwargs):
        assert not self._drain(), "stale frames on the encode bus"
        v = {"path": "interface", "sdk_call": f"C_PiperInterface_V2.{method}", "args": kwargs, "tag": tag}
        try:
            getattr(self.piper, method)(**kwargs)
        except Exception as e:  # the SDK refused the arguments
            v["sdk_error"] = _err(e)
        v["frames"] = self._drain()  # a refused call may still have sent earlier frames
        if method == "JointMitCtrl":
            # the SDK keeps the quantised integers on its tx message (crc only
            # once the frame was packed successfully)
            q = self.piper.tx_msg.arm_joint_mit_ctrl
            keys = ("pos_ref", "vel_ref", "kp", "kd", "t_ref") + (() if "sdk_error" in v else ("crc",))
            v["sdk_quantized"] = {k: int(getattr(q, k)) for k in keys}
        if note:
            v["note"] = note
        self.vectors.append(v)
        return v

    def direct(self, msg_type, attr, obj, args, sdk_class, tag, note=None):
        parser = C_PiperParserV2()
        msg = PiperMessage()
        msg.type_ = msg_type
        setattr(msg, attr, obj)
        tx = can.Message()
        v = {
            "path": "parser.EncodeMessage",
            "sdk_call": f"C_PiperParserV2.EncodeMessage(ArmMsgType.{msg_type.name}, {sdk_class})",
            "args": args,
            "tag": tag,
        }
        try:
            ok = parser.EncodeMessage(msg, tx)
            if not ok:
                v["sdk_error"] = "EncodeMessage returned False"
                v["frames"] = []
            else:
                data = bytes(tx.data)
                # The parser sets only id and data; the interface always sends DLC 8.
                v["frames"] = [{"id": int(tx.arbitration_id), "dlc": len(data), "data": data.hex()}]
        except Exception as e:
            v["sdk_error"] = _err(e)
            v["frames"] = []
        if msg_type.name.startswith("PiperMsgJointMitCtrl"):
            v["sdk_quantized"] = {
                k: int(getattr(obj, k)) for k in ("pos_ref", "vel_ref", "kp", "kd", "t_ref", "crc")
            }
        if note:
            v["note"] = note
        self.vectors.append(v)
        return v


def _ri(rng, lo, hi):
    return rng.randint(lo, hi)


def build_encode(rng):
    h = EncodeHarness()
    c = h.call

    # ---- 0x150 MotionCtrl_1 / EmergencyStop / ResetPiper
    for es in (0, 1, 2):
        c("EmergencyStop", "boundary", emergency_stop=es)
    c("ResetPiper", "boundary")
    c("MotionCtrl_1", "boundary", emergency_stop=0, track_ctrl=0, grag_teach_ctrl=0)
    c("MotionCtrl_1", "boundary", emergency_stop=2, track_ctrl=8, grag_teach_ctrl=7)
    for _ in range(16):
        c("MotionCtrl_1", "random", emergency_stop=_ri(rng, 0, 2), track_ctrl=_ri(rng, 0, 8),
          grag_teach_ctrl=_ri(rng, 0, 7))
    c("MotionCtrl_1", "rejected", emergency_stop=3, track_ctrl=0, grag_teach_ctrl=0)
    c("MotionCtrl_1", "rejected", emergency_stop=0, track_ctrl=9, grag_teach_ctrl=0)

    # ---- 0x151 MotionCtrl_2 / ModeCtrl
    ctrl_modes, mit_modes = (0, 1, 3, 4, 7), (0, 0xAD, 0xFF)
    c("MotionCtrl_2", "boundary", ctrl_mode=0, move_mode=0, move_spd_rate_ctrl=0, is_mit_mode=0,
      residence_time=0, installation_pos=0)
    c("MotionCtrl_2", "boundary", ctrl_mode=7, move_mode=5, move_spd_rate_ctrl=100, is_mit_mode=0xFF,
      residence_time=255, installation_pos=3)
    c("MotionCtrl_2", "structured", note="leader/high-follow frame: CAN ctrl, MOVE J, 100 %, 0xAD",
      ctrl_mode=1, move_mode=1, move_spd_rate_ctrl=100, is_mit_mode=0xAD, residence_time=0,
      installation_pos=0)
    c("MotionCtrl_2", "structured", note="MIT mode (MOVE M)", ctrl_mode=1, move_mode=4,
      move_spd_rate_ctrl=50, is_mit_mode=0xAD, residence_time=0, installation_pos=0)
    for _ in range(16):
        c("MotionCtrl_2", "random", ctrl_mode=rng.choice(ctrl_modes), move_mode=_ri(rng, 0, 5),
          move_spd_rate_ctrl=_ri(rng, 0, 100), is_mit_mode=rng.choice(mit_modes),
          residence_time=_ri(rng, 0, 255), installation_pos=_ri(rng, 0, 3))
    c("ModeCtrl", "boundary", ctrl_mode=1, move_mode=1, move_spd_rate_ctrl=50, is_mit_mode=0)
    c("ModeCtrl", "boundary", ctrl_mode=0, move_mode=0, move_spd_rate_ctrl=0, is_mit_mode=0)
    for _ in range(6):
        c("ModeCtrl", "random", ctrl_mode=_ri(rng, 0, 1), move_mode=_ri(rng, 0, 5),
          move_spd_rate_ctrl=_ri(rng, 0, 100), is_mit_mode=rng.choice(mit_modes))
    c("MotionCtrl_2", "rejected", note="0x02 (teach) is not accepted by the SDK encoder",
      ctrl_mode=2, move_mode=1, move_spd_rate_ctrl=50, is_mit_mode=0, residence_time=0, installation_pos=0)
    c("MotionCtrl_2", "rejected", note="0x06 (MIT code on fw >= S-V1.8-8) is not accepted",
      ctrl_mode=1, move_mode=6, move_spd_rate_ctrl=50, is_mit_mode=0, residence_time=0, installation_pos=0)
    c("MotionCtrl_2", "rejected", ctrl_mode=1, move_mode=1, move_spd_rate_ctrl=101, is_mit_mode=0,
      residence_time=0, installation_pos=0)
    c("MotionCtrl_2", "rejected", ctrl_mode=1, move_mode=0xFF, move_spd_rate_ctrl=50, is_mit_mode=0,
      residence_time=0, installation_pos=0)

    # ---- 0x152-0x154 EndPoseCtrl (0.001 mm, 0.001 deg)
    c("EndPoseCtrl", "boundary", X=0, Y=0, Z=0, RX=0, RY=0, RZ=0)
    c("EndPoseCtrl", "boundary", X=INT32_MAX, Y=INT32_MIN, Z=INT32_MAX, RX=INT32_MIN, RY=-1, RZ=1)
    c("EndPoseCtrl", "boundary", X=-1, Y=-1, Z=-1, RX=-180000, RY=-90000, RZ=180000)
    for _ in range(14):
        c("EndPoseCtrl", "random", X=_ri(rng, -800000, 800000), Y=_ri(rng, -800000, 800000),
          Z=_ri(rng, -200000, 800000), RX=_ri(rng, -180000, 180000), RY=_ri(rng, -90000, 90000),
          RZ=_ri(rng, -180000, 180000))
    for _ in range(4):
        c("EndPoseCtrl", "random", **{k: _ri(rng, INT32_MIN, INT32_MAX) for k in ("X", "Y", "Z", "RX", "RY", "RZ")})
    c("EndPoseCtrl", "rejected", note="non-int argument: SDK logs an error and sends nothing",
      X=1.5, Y=0, Z=0, RX=0, RY=0, RZ=0)
    c("EndPoseCtrl", "rejected", note="i32 overflow in the third frame: first two frames already sent",
      X=0, Y=0, Z=0, RX=0, RY=INT32_MAX + 1, RZ=0)

    # ---- 0x155-0x157 JointCtrl (0.001 deg)
    jn = [f"joint_{i}" for i in range(1, 7)]
    c("JointCtrl", "boundary", **{k: 0 for k in jn})
    c("JointCtrl", "boundary", **dict(zip(jn, (INT32_MAX, INT32_MIN, -1, 1, INT32_MIN + 1, INT32_MAX - 1))))
    # the SDK's own soft limits (rad, piper_param_manager) in 0.001 deg, rounded the way
    # the SDK does when start_sdk_joint_limit=True: round(degrees(x) * 1000)
    lims = [h.piper.GetSDKJointLimitParam(f"j{i}") for i in range(1, 7)]
    c("JointCtrl", "boundary", note="SDK soft-limit minima of j1..j6",
      **{k: round(math.degrees(lo) * 1000) for k, (lo, _) in zip(jn, lims)})
    c("JointCtrl", "boundary", note="SDK soft-limit maxima of j1..j6",
      **{k: round(math.degrees(hi) * 1000) for k, (_, hi) in zip(jn, lims)})
    for _ in range(16):
        c("JointCtrl", "random", **{k: _ri(rng, -180000, 180000) for k in jn})
    for _ in range(4):
        c("JointCtrl", "random", **{k: _ri(rng, INT32_MIN, INT32_MAX) for k in jn})
    c("JointCtrl", "rejected", note="i32 overflow in joint_3: 0x155 already sent, then OverflowError",
      **dict(zip(jn, (1000, 2000, INT32_MAX + 1, 0, 0, 0))))

    # ---- 0x158 MoveCAxisUpdateCtrl
    for n in (0, 1, 2, 3):
        c("MoveCAxisUpdateCtrl", "boundary", instruction_num=n)
    c("MoveCAxisUpdateCtrl", "rejected", instruction_num=4)

    # ---- 0x159 GripperCtrl (0.001 mm, 0.001 N*m)
    c("GripperCtrl", "boundary", gripper_angle=0, gripper_effort=0, gripper_code=0, set_zero=0)
    c("GripperCtrl", "boundary", gripper_angle=0, gripper_effort=0, gripper_code=0, set_zero=0xAE)
    c("GripperCtrl", "boundary", gripper_angle=70000, gripper_effort=5000, gripper_code=3, set_zero=0)
    c("GripperCtrl", "boundary", gripper_angle=INT32_MAX, gripper_effort=5000, gripper_code=1, set_zero=0xAE)
    c("GripperCtrl", "boundary", gripper_angle=INT32_MIN, gripper_effort=0, gripper_code=2, set_zero=0)
    c("GripperCtrl", "boundary", gripper_angle=-1, gripper_effort=1, gripper_code=1, set_zero=0)
    c("GripperCtrl", "structured", note="SDK demo: enable, 1 N*m", gripper_angle=50000,
      gripper_effort=1000, gripper_code=1, set_zero=0)
    for _ in range(16):
        c("GripperCtrl", "random", gripper_angle=_ri(rng, -10000, 110000), gripper_effort=_ri(rng, 0, 5000),
          gripper_code=_ri(rng, 0, 3), set_zero=rng.choice((0, 0xAE)))
    c("GripperCtrl", "rejected", gripper_angle=0, gripper_effort=5001, gripper_code=1, set_zero=0)
    c("GripperCtrl", "rejected", gripper_angle=0, gripper_effort=-1, gripper_code=1, set_zero=0)
    c("GripperCtrl", "rejected", note="pyAgxArm angle-mode code 0x04..0x06 not accepted",
      gripper_angle=0, gripper_effort=1000, gripper_code=5, set_zero=0)
    c("GripperCtrl", "rejected", gripper_angle=0, gripper_effort=1000, gripper_code=1, set_zero=1)

    # ---- 0x15A-0x15F JointMitCtrl (old 8-bit torque + CRC frame)
    def mit(tag, motor_num, p, v, kp, kd, t, note=None, grid_k=None):
        vec = c("JointMitCtrl", tag, note=note, motor_num=motor_num, pos_ref=p, vel_ref=v, kp=kp, kd=kd, t_ref=t)
        if grid_k is not None:
            vec["grid_k"] = grid_k

    for m in range(1, 7):
        mit("boundary", m, 0.0, 0.0, 10.0, 0.8, 0.0, note="SDK reference gains kp=10, kd=0.8")
    mit("boundary", 1, -12.5, -45.0, 0.0, -5.0, -8.0, note="all minima")
    mit("boundary", 2, 12.5, 45.0, 500.0, 5.0, 8.0, note="all maxima")
    mit("boundary", 3, 0.0, 0.0, 0.0, 0.0, 0.0)
    mit("boundary", 4, -0.0, 1e-9, 1e-9, -1e-9, -1e-9, note="tiny values around zero")
    mit("boundary", 5, 12.499999999, 44.999999, 499.99999, 4.9999999, 7.9999999, note="just below max")
    mit("boundary", 6, -12.499999999, -44.999999, 1e-12, -4.9999999, -7.9999999, note="just above min")
    for i in range(30):
        mit("random", 1 + i % 6, rng.uniform(-12.5, 12.5), rng.uniform(-45.0, 45.0), rng.uniform(0.0, 500.0),
            rng.uniform(-5.0, 5.0), rng.uniform(-8.0, 8.0))
    # Values on (or a hair off) the quantisation grid: these catch any
    # difference in float evaluation order (SDK: int((x - min) * (2**bits - 1) / span)).
    for i in range(12):
        kp_ = rng.randint(0, 65535)
        kv, kk, kd_, kt = (rng.randint(0, 4095) for _ in range(4))
        kt8 = kt % 256
        mit("grid", 1 + i % 6,
            -12.5 + kp_ * (25.0 / 65535),
            -45.0 + kv * (90.0 / 4095),
            0.0 + kk * (500.0 / 4095),
            -5.0 + kd_ * (10.0 / 4095),
            -8.0 + kt8 * (16.0 / 255),
            note="x = min + k*span/(2**bits-1) in float64; compare sdk_quantized with grid_k (may be k-1)",
            grid_k={"pos_ref": kp_, "vel_ref": kv, "kp": kk, "kd": kd_, "t_ref": kt8})
    mit("out_of_range", 1, 0.0, 50.0, 10.0, 0.8, 0.0, note="v > 45: SDK does not clamp; 12-bit field wraps")
    mit("out_of_range", 2, 0.0, 0.0, 10.0, 0.8, 9.0, note="t > 8: SDK does not clamp; 8-bit field wraps")
    mit("out_of_range", 3, 0.0, 0.0, -1.0, 0.8, 0.0, note="kp < 0: negative int masked into the frame")
    mit("out_of_range", 4, 0.0, 0.0, 10.0, 6.0, -9.0, note="kd > 5, t < -8: wrap")
    mit("out_of_range", 5, 1.0, 0.0, 10.0, 0.8, 18.0, note="t = 18 (the documented +-18 range) wraps in the +-8 encoder")
    mit("rejected", 1, 13.0, 0.0, 10.0, 0.8, 0.0, note="p > 12.5: 16-bit pack raises OverflowError, nothing sent")
    mit("rejected", 2, -12.6, 0.0, 10.0, 0.8, 0.0, note="p < -12.5: negative -> OverflowError")
    mit("rejected", 7, 0.0, 0.0, 10.0, 0.8, 0.0, note="motor_num outside 1..6")
    mit("rejected", 0, 0.0, 0.0, 10.0, 0.8, 0.0, note="motor_num outside 1..6")
    # bit packing + CRC alone, raw field integers straight into EncodeMessage
    mit_types = [getattr(ArmMsgType, f"PiperMsgJointMitCtrl_{i}") for i in range(1, 7)]
    raw_cases = [(0, 0, 0, 0, 0), (65535, 4095, 4095, 4095, 255), (0x8000, 0x800, 0x800, 0x800, 0x80)]
    raw_cases += [(rng.randint(0, 65535), rng.randint(0, 4095), rng.randint(0, 4095), rng.randint(0, 4095),
                   rng.randint(0, 255)) for _ in range(9)]
    for i, (p_, v_, kp_, kd_, t_) in enumerate(raw_cases):
        obj = ArmMsgJointMitCtrl(pos_ref=p_, vel_ref=v_, kp=kp_, kd=kd_, t_ref=t_)
        h.direct(mit_types[i % 6], "arm_joint_mit_ctrl", obj,
                 {"motor_num": 1 + i % 6, "pos_ref": p_, "vel_ref": v_, "kp": kp_, "kd": kd_, "t_ref": t_},
                 "ArmMsgJointMitCtrl", "boundary" if i < 3 else "random",
                 note="raw quantised integers (no float step); tests bit packing and CRC only")

    # ---- 0x470 MasterSlaveConfig
    for lc in (0, 0xFA, 0xFC):
        for off in (0, 0x10, 0x20):
            c("MasterSlaveConfig", "boundary", linkage_config=lc, feedback_offset=off, ctrl_offset=off,
              linkage_offset=off)
    for _ in range(6):
        c("MasterSlaveConfig", "random", linkage_config=rng.choice((0, 0xFA, 0xFC)),
          feedback_offset=rng.choice((0, 0x10, 0x20)), ctrl_offset=rng.choice((0, 0x10, 0x20)),
          linkage_offset=rng.choice((0, 0x10, 0x20)))
    c("MasterSlaveConfig", "rejected", linkage_config=0xFB, feedback_offset=0, ctrl_offset=0, linkage_offset=0)
    c("MasterSlaveConfig", "rejected", linkage_config=0xFA, feedback_offset=0x30, ctrl_offset=0, linkage_offset=0)

    # ---- 0x471 EnableArm / DisableArm / EnablePiper / DisablePiper
    for mn in (1, 2, 3, 4, 5, 6, 7, 0xFF):
        c("EnableArm", "boundary", motor_num=mn)
        c("DisableArm", "boundary", motor_num=mn)
    c("EnableArm", "boundary", note="enable_flag is a free argument; 1 = disable", motor_num=7, enable_flag=1)
    c("DisableArm", "boundary", note="enable_flag is a free argument; 2 = enable", motor_num=7, enable_flag=2)
    c("EnablePiper", "boundary")
    c("DisablePiper", "boundary")
    c("EnableArm", "rejected", motor_num=0)
    c("EnableArm", "rejected", motor_num=8)
    c("DisableArm", "rejected", motor_num=7, enable_flag=0)

    # ---- 0x472 limit queries
    for mn in (1, 2, 3, 4, 5, 6, 7):
        for sc in (1, 2):
            c("SearchMotorMaxAngleSpdAccLimit", "boundary", motor_num=mn, search_content=sc)
    c("SearchAllMotorMaxAngleSpd", "boundary")
    c("SearchAllMotorMaxAccLimit", "boundary")
    c("SearchMotorMaxAngleSpdAccLimit", "rejected", motor_num=0, search_content=1)
    c("SearchMotorMaxAngleSpdAccLimit", "rejected", motor_num=1, search_content=3)
    c("PiperInit", "boundary", note="sent by ConnectPort(piper_init=True): 12 x 0x472 + 0x4AF query")

    # ---- 0x474 MotorAngleLimitMaxSpdSet / MotorMaxSpdSet (0.1 deg, 0.001 rad/s)
    c("MotorAngleLimitMaxSpdSet", "boundary", note="SDK defaults: 0x7FFF = unchanged",
      motor_num=1, max_angle_limit=0x7FFF, min_angle_limit=0x7FFF, max_joint_spd=0x7FFF)
    c("MotorAngleLimitMaxSpdSet", "boundary", motor_num=6, max_angle_limit=INT16_MAX,
      min_angle_limit=INT16_MIN, max_joint_spd=3000)
    c("MotorAngleLimitMaxSpdSet", "boundary", motor_num=2, max_angle_limit=0, min_angle_limit=0, max_joint_spd=0)
    c("MotorAngleLimitMaxSpdSet", "boundary", motor_num=3, max_angle_limit=-1, min_angle_limit=-1700,
      max_joint_spd=1)
    for _ in range(12):
        c("MotorAngleLimitMaxSpdSet", "random", motor_num=_ri(rng, 1, 6), max_angle_limit=_ri(rng, -3600, 3600),
          min_angle_limit=_ri(rng, -3600, 3600), max_joint_spd=_ri(rng, 0, 3000))
    for mn in (1, 6):
        c("MotorMaxSpdSet", "boundary", motor_num=mn, max_joint_spd=3000)
    c("MotorMaxSpdSet", "boundary", motor_num=4, max_joint_spd=0)
    c("MotorAngleLimitMaxSpdSet", "rejected", motor_num=1, max_angle_limit=0, min_angle_limit=0, max_joint_spd=3001)
    c("MotorAngleLimitMaxSpdSet", "rejected", motor_num=1, max_angle_limit=INT16_MAX + 1, min_angle_limit=0,
      max_joint_spd=0)
    c("MotorAngleLimitMaxSpdSet", "rejected", motor_num=7, max_angle_limit=0, min_angle_limit=0, max_joint_spd=0)

    # ---- 0x475 JointConfig / JointMaxAccConfig (0.01 rad/s^2)
    c("JointConfig", "boundary", joint_num=7, set_zero=0, acc_param_is_effective=0, max_joint_acc=500, clear_err=0)
    c("JointConfig", "boundary", joint_num=1, set_zero=0xAE, acc_param_is_effective=0, max_joint_acc=0, clear_err=0)
    c("JointConfig", "boundary", joint_num=6, set_zero=0xAE, acc_param_is_effective=0xAE,
      max_joint_acc=0x7FFF, clear_err=0xAE)
    c("JointConfig", "boundary", joint_num=7, set_zero=0, acc_param_is_effective=0, max_joint_acc=0, clear_err=0xAE)
    for _ in range(12):
        c("JointConfig", "random", joint_num=_ri(rng, 1, 7), set_zero=rng.choice((0, 0xAE)),
          acc_param_is_effective=rng.choice((0, 0xAE)), max_joint_acc=_ri(rng, 0, 500),
          clear_err=rng.choice((0, 0xAE)))
    for mn in (1, 6):
        c("JointMaxAccConfig", "boundary", motor_num=mn, max_joint_acc=500)
    c("JointMaxAccConfig", "boundary", motor_num=3, max_joint_acc=0)
    c("JointConfig", "rejected", joint_num=7, set_zero=0, acc_param_is_effective=0xAE, max_joint_acc=501, clear_err=0)
    c("JointConfig", "rejected", joint_num=8, set_zero=0, acc_param_is_effective=0, max_joint_acc=0, clear_err=0)
    c("JointConfig", "rejected", joint_num=1, set_zero=1, acc_param_is_effective=0, max_joint_acc=0, clear_err=0)

    # ---- 0x476 (host -> arm) InstructionResponseConfig: interface method is a deprecated no-op
    c("SetInstructionResponse", "rejected", note="deprecated since 0.5.0: logs a warning, sends nothing",
      instruction_index=0x71, zero_config_success_flag=0)
    h.direct(ArmMsgType.PiperMsgInstructionResponseConfig, "arm_set_instruction_response",
             ArmMsgInstructionResponseConfig(0x75, 1),
             {"instruction_index": 0x75, "zero_config_success_flag": 1},
             "ArmMsgInstructionResponseConfig", "rejected",
             note="the parser cannot encode it: CanIDPiper gives 0x476 to both the host->arm config and the "
                  "arm->host ack, so ArmMessageMapping.type_to_id_mapping loses the config type")

    # ---- 0x477 ArmParamEnquiryAndConfig
    c("ArmParamEnquiryAndConfig", "boundary", note="SDK defaults (set_end_load defaults to 0x03)")
    for q in (1, 2, 3, 4):
        c("ArmParamEnquiryAndConfig", "boundary", param_enquiry=q)
    for s in (1, 2):
        c("ArmParamEnquiryAndConfig", "boundary", param_enquiry=0, param_setting=s)
    for fb in (1, 2):
        c("ArmParamEnquiryAndConfig", "boundary", param_enquiry=0, data_feedback_0x48x=fb)
    for load in (0, 1, 2, 3):
        c("ArmParamEnquiryAndConfig", "boundary", param_enquiry=0, param_setting=0, data_feedback_0x48x=0,
          end_load_param_setting_effective=0xAE, set_end_load=load)
    for _ in range(8):
        c("ArmParamEnquiryAndConfig", "random", param_enquiry=_ri(rng, 0, 4), param_setting=_ri(rng, 0, 2),
          data_feedback_0x48x=_ri(rng, 0, 2), end_load_param_setting_effective=rng.choice((0, 0xAE)),
          set_end_load=_ri(rng, 0, 3))
    c("ArmParamEnquiryAndConfig", "rejected", note="0x05 (assistance rating, pyAgxArm) not accepted",
      param_enquiry=5)
    c("ArmParamEnquiryAndConfig", "rejected", param_enquiry=0, param_setting=3)

    # ---- 0x479 EndSpdAndAccParamSet (u16 each)
    ev = ("end_max_linear_vel", "end_max_angular_vel", "end_max_linear_acc", "end_max_angular_acc")
    c("EndSpdAndAccParamSet", "boundary", **{k: 0 for k in ev})
    c("EndSpdAndAccParamSet", "boundary", **{k: 0xFFFF for k in ev})
    c("EndSpdAndAccParamSet", "boundary", note="0x7FFF = unchanged", **{k: 0x7FFF for k in ev})
    for _ in range(10):
        c("EndSpdAndAccParamSet", "random", **{k: _ri(rng, 0, 0xFFFF) for k in ev})
    c("EndSpdAndAccParamSet", "rejected", **dict(zip(ev, (0x10000, 0, 0, 0))))
    c("EndSpdAndAccParamSet", "rejected", **dict(zip(ev, (0, 0, 0, -1))))

    # ---- 0x47A CrashProtectionConfig (0..8 documented)
    cp = [f"joint_{i}_protection_level" for i in range(1, 7)]
    c("CrashProtectionConfig", "boundary", **{k: 0 for k in cp})
    c("CrashProtectionConfig", "boundary", **{k: 8 for k in cp})
    c("CrashProtectionConfig", "boundary", **dict(zip(cp, (1, 2, 3, 4, 5, 6))))
    for _ in range(10):
        c("CrashProtectionConfig", "random", **{k: _ri(rng, 0, 8) for k in cp})
    c("CrashProtectionConfig", "out_of_range", note="levels > 8 are not checked by the SDK",
      **dict(zip(cp, (9, 255, 0, 0, 0, 0))))
    c("CrashProtectionConfig", "rejected", **dict(zip(cp, (256, 0, 0, 0, 0, 0))))

    # ---- 0x47D GripperTeachingPendantParamConfig
    c("GripperTeachingPendantParamConfig", "boundary", note="SDK defaults (100 %, 70 mm, friction 1)")
    for per, rng_cfg, fr in ((100, 0, 1), (200, 100, 10), (150, 70, 5), (100, 70, 1), (200, 0, 10)):
        c("GripperTeachingPendantParamConfig", "boundary", teaching_range_per=per, max_range_config=rng_cfg,
          teaching_friction=fr)
    for _ in range(8):
        c("GripperTeachingPendantParamConfig", "random", teaching_range_per=_ri(rng, 100, 200),
          max_range_config=rng.choice((0, 70, 100)), teaching_friction=_ri(rng, 1, 10))
    c("GripperTeachingPendantParamConfig", "rejected", teaching_range_per=99, max_range_config=70, teaching_friction=1)
    c("GripperTeachingPendantParamConfig", "rejected", teaching_range_per=201, max_range_config=70,
      teaching_friction=1)
    c("GripperTeachingPendantParamConfig", "rejected", teaching_range_per=100, max_range_config=50,
      teaching_friction=1)
    c("GripperTeachingPendantParamConfig", "rejected", teaching_range_per=100, max_range_config=70,
      teaching_friction=0)

    # ---- 0x191 ReqMasterArmMoveToHome
    for mode in (0, 1, 2):
        c("ReqMasterArmMoveToHome", "boundary", mode=mode)

    # ---- 0x4AF SearchPiperFirmwareVersion
    c("SearchPiperFirmwareVersion", "boundary")

    h.close()
    return h.vectors


# --------------------------------------------------------------------------- decode


class _Tap:
    """Wraps the SDK transport's receive callback so the harness knows when a
    frame has been through the SDK's ParseCANFrame (decoding is untouched)."""

    def __init__(self, orig):
        self.orig = orig
        self.cond = threading.Condition()
        self.count = 0
        self.errors = {}

    def __call__(self, msg):
        try:
            self.orig(msg)
        except Exception as e:
            with self.cond:
                self.errors[self.count] = _err(e)
            raise  # C_STD_CAN.ReadCanMessage swallows it, as it would on hardware
        finally:
            with self.cond:
                self.count += 1
                self.cond.notify_all()

    def wait(self, n, timeout=WAIT_S):
        with self.cond:
            return self.cond.wait_for(lambda: self.count >= n, timeout)


def _make_decoder_iface(name, channel, filter_abnormal):
    p = C_PiperInterface_V2(name, judge_flag=False, can_auto_init=False, logger_level=SDK_LOG_LEVEL)
    p.CreateCanBus(channel, bustype="virtual", judge_flag=False)
    tp = p.GetCanBus()
    # C_STD_CAN asks python-can for local_loopback=False (on socketcan the
    # interface never hears its own frames); the virtual interface ignores that
    # flag, so point the SDK's transmit endpoint at a private sink channel.
    tp.send_bus.shutdown()
    tp.send_bus = can.Bus(channel=name + "-tx-sink", interface="virtual")
    tap = _Tap(tp.callback_function)
    tp.callback_function = tap
    if filter_abnormal:
        p.EnableFilterAbnormalData()
    else:
        p.DisableFilterAbnormalData()
    p.ConnectPort(can_init=False, piper_init=False, start_thread=True)
    return p, tap


# id -> (getter description, view(iface) -> SDK object, fields(obj) -> dict,
#        parser view(msg) -> object, filter getter or None)
def _hs_fields(o):
    return _attrs(o, ("can_id", "motor_speed", "current", "pos", "effort"))


def _ls_fields(o):
    d = _attrs(o, ("can_id", "vol", "foc_temp", "motor_temp", "foc_status_code", "bus_current"))
    d.update(_bits(o.foc_status, "foc_status"))
    return d


def _status_fields(o):
    d = _attrs(o, ("ctrl_mode", "arm_status", "mode_feed", "teach_status", "motion_status",
                   "trajectory_num", "err_code"))
    d.update(_bits(o.err_status, "err_status"))
    return d


def _gripper_fb_fields(o):
    d = _attrs(o, ("grippers_angle", "grippers_effort", "status_code"))
    d.update(_bits(o.foc_status, "foc_status"))
    return d


def _decode_specs():
    S = {}
    S[0x2A1] = ("GetArmStatus().arm_status", lambda p: p.GetArmStatus().arm_status, _status_fields,
                lambda m: m.arm_status_msgs, None)
    for cid, names in ((0x2A2, ("X_axis", "Y_axis")), (0x2A3, ("Z_axis", "RX_axis")), (0x2A4, ("RY_axis", "RZ_axis"))):
        S[cid] = ("GetArmEndPoseMsgs().end_pose", lambda p: p.GetArmEndPoseMsgs().end_pose,
                  (lambda n: lambda o: _attrs(o, n))(names), lambda m: m.arm_end_pose,
                  lambda p: p.GetArmEndPoseMsgs().time_stamp)
    for cid, names in ((0x2A5, ("joint_1", "joint_2")), (0x2A6, ("joint_3", "joint_4")), (0x2A7, ("joint_5", "joint_6"))):
        S[cid] = ("GetArmJointMsgs().joint_state", lambda p: p.GetArmJointMsgs().joint_state,
                  (lambda n: lambda o: _attrs(o, n))(names), lambda m: m.arm_joint_feedback,
                  lambda p: p.GetArmJointMsgs().time_stamp)
    S[0x2A8] = ("GetArmGripperMsgs().gripper_state", lambda p: p.GetArmGripperMsgs().gripper_state,
                _gripper_fb_fields, lambda m: m.gripper_feedback, lambda p: p.GetArmGripperMsgs().time_stamp)
    for i in range(1, 7):
        S[0x250 + i] = (f"GetArmHighSpdInfoMsgs().motor_{i}",
                        (lambda i: lambda p: getattr(p.GetArmHighSpdInfoMsgs(), f"motor_{i}"))(i), _hs_fields,
                        (lambda i: lambda m: getattr(m, f"arm_high_spd_feedback_{i}"))(i), None)
        S[0x260 + i] = (f"GetArmLowSpdInfoMsgs().motor_{i}",
                        (lambda i: lambda p: getattr(p.GetArmLowSpdInfoMsgs(), f"motor_{i}"))(i), _ls_fields,
                        (lambda i: lambda m: getattr(m, f"arm_low_spd_feedback_{i}"))(i), None)
    S[0x473] = ("GetCurrentMotorAngleLimitMaxVel().current_motor_angle_limit_max_vel",
                lambda p: p.GetCurrentMotorAngleLimitMaxVel().current_motor_angle_limit_max_vel,
                lambda o: _attrs(o, ("motor_num", "max_angle_limit", "min_angle_limit", "max_joint_spd")),
                lambda m: m.arm_feedback_current_motor_angle_limit_max_spd, None)
    S[0x476] = ("GetRespInstruction().instruction_response",
                lambda p: p.GetRespInstruction().instruction_response,
                lambda o: _attrs(o, ("instruction_index", "is_set_zero_successfully")),
                lambda m: m.arm_feedback_resp_set_instruction, None)
    S[0x478] = ("GetCurrentEndVelAndAccParam().current_end_vel_acc_param",
                lambda p: p.GetCurrentEndVelAndAccParam().current_end_vel_acc_param,
                lambda o: _attrs(o, ("end_max_linear_vel", "end_max_angular_vel", "end_max_linear_acc",
                                     "end_max_angular_acc")),
                lambda m: m.arm_feedback_current_end_vel_acc_param, None)
    S[0x47B] = ("GetCrashProtectionLevelFeedback().crash_protection_level_feedback",
                lambda p: p.GetCrashProtectionLevelFeedback().crash_protection_level_feedback,
                lambda o: _attrs(o, tuple(f"joint_{i}_protection_level" for i in range(1, 7))),
                lambda m: m.arm_crash_protection_rating_feedback, None)
    S[0x47C] = ("GetCurrentMotorMaxAccLimit().current_motor_max_acc_limit",
                lambda p: p.GetCurrentMotorMaxAccLimit().current_motor_max_acc_limit,
                lambda o: _attrs(o, ("joint_motor_num", "max_joint_acc")),
                lambda m: m.arm_feedback_current_motor_max_acc_limit, None)
    S[0x47E] = ("GetGripperTeachingPendantParamFeedback().arm_gripper_teaching_param_feedback",
                lambda p: p.GetGripperTeachingPendantParamFeedback().arm_gripper_teaching_param_feedback,
                lambda o: _attrs(o, ("teaching_range_per", "max_range_config", "teaching_friction")),
                lambda m: m.arm_gripper_teaching_param_feedback, None)
    # frames a leader arm emits, read back through the follower-side getters
    S[0x151] = ("GetArmCtrlCode151().ctrl_151 (== GetArmModeCtrl().mode_ctrl)",
                lambda p: p.GetArmCtrlCode151().ctrl_151,
                lambda o: _attrs(o, ("ctrl_mode", "move_mode", "move_spd_rate_ctrl", "mit_mode", "residence_time")),
                lambda m: m.arm_motion_ctrl_2, None)
    for cid, names in ((0x155, ("joint_1", "joint_2")), (0x156, ("joint_3", "joint_4")), (0x157, ("joint_5", "joint_6"))):
        S[cid] = ("GetArmJointCtrl().joint_ctrl", lambda p: p.GetArmJointCtrl().joint_ctrl,
                  (lambda n: lambda o: _attrs(o, n))(names), lambda m: m.arm_joint_ctrl, None)
    S[0x159] = ("GetArmGripperCtrl().gripper_ctrl", lambda p: p.GetArmGripperCtrl().gripper_ctrl,
                lambda o: _attrs(o, ("grippers_angle", "grippers_effort", "status_code", "set_zero")),
                lambda m: m.arm_gripper_ctrl, None)
    return S


def _be(n, v, signed=True):
    return int(v).to_bytes(n, "big", signed=signed)


def _structured_payloads(cid, rng):
    """A few meaningful payloads per ID: (bytes, note)."""
    out = []
    if cid == 0x2A1:
        out += [
            (bytes([0x01, 0x00, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00]), "CAN ctrl, normal, MOVE J, reached"),
            (bytes([0x01, 0x00, 0x04, 0x00, 0x01, 0x00, 0x00, 0x00]), "MOVE M (MIT), not reached"),
            (bytes([0x00, 0x01, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00]), "standby, e-stop"),
            (bytes([0x02, 0x0B, 0x01, 0x01, 0x01, 0x07, 0x00, 0x00]), "teach mode, teach record"),
            (bytes([0x07, 0x0C, 0x05, 0x03, 0x01, 0xFF, 0x00, 0x00]), "offline trajectory, MOVE CPV, point 255"),
            (bytes([0x06, 0x0F, 0x02, 0x07, 0x00, 0x00, 0x00, 0x00]), "linkage teach input, max defined values"),
            (bytes([0x01, 0x00, 0x01, 0x00, 0x00, 0x00, 0x01, 0x00]), "byte6 bit0: J1 angle limit"),
            (bytes([0x01, 0x00, 0x01, 0x00, 0x00, 0x00, 0x00, 0x01]), "byte7 bit0: J1 comm error"),
            (bytes([0x01, 0x00, 0x01, 0x00, 0x00, 0x00, 0x20, 0x00]), "byte6 bit5: J6 angle limit"),
            (bytes([0x01, 0x05, 0x01, 0x00, 0x00, 0x00, 0x00, 0x20]), "byte7 bit5: J6 comm error"),
            (bytes([0x01, 0x04, 0x01, 0x00, 0x01, 0x00, 0x15, 0x2A]), "mixed fault bits"),
            (bytes([0x01, 0x00, 0x01, 0x00, 0x00, 0x00, 0xC0, 0xC0]), "reserved bits 6-7 of bytes 6 and 7"),
            (bytes([0x08, 0x10, 0x06, 0x08, 0x02, 0x00, 0x00, 0x00]), "first undefined value of every enum"),
            (bytes([0x01, 0x00, 0x06, 0x00, 0x00, 0x00, 0x00, 0x00]), "mode 0x06 = MIT on fw >= S-V1.8-8"),
        ]
    elif 0x2A2 <= cid <= 0x2A7:
        # SDK abnormal-data filter thresholds (|v| > threshold drops the frame)
        th = {0x2A2: (1000000, 1000000), 0x2A3: (1000000, 361000), 0x2A4: (361000, 361000)}.get(
            cid, (3000000, 3000000))
        plaus = {0x2A2: (600000, 600000), 0x2A3: (600000, 180000), 0x2A4: (90000, 180000)}.get(
            cid, (180000, 180000))
        a, b = _ri(rng, -plaus[0], plaus[0]), _ri(rng, -plaus[1], plaus[1])
        out += [
            (_be(4, a) + _be(4, b), "plausible values"),
            (_be(4, -a) + _be(4, -b), "plausible values, negated"),
            (_be(4, 1) + _be(4, -1), "+1 / -1"),
            (_be(4, th[0]) + _be(4, -th[1]), "exactly at the SDK abnormal-data thresholds"),
            (_be(4, th[0] + 1) + _be(4, 0), "first value one above its threshold"),
            (_be(4, 0) + _be(4, -(th[1] + 1)), "second value one beyond its threshold"),
        ]
    elif cid == 0x2A8:
        out += [
            (_be(4, 70000) + _be(2, 1000) + bytes([0x40, 0x00]), "70 mm, 1 N*m, enabled"),
            (_be(4, 0) + _be(2, -500) + bytes([0xC0, 0x00]), "closed, negative effort, enabled + homed"),
            (_be(4, 150000) + _be(2, 0) + bytes([0x3F, 0x00]), "at abnormal-data threshold, all faults"),
            (_be(4, 150001) + _be(2, 0) + bytes([0x00, 0x00]), "one above threshold"),
            (_be(4, -150001) + _be(2, 0) + bytes([0x80, 0x00]), "one below -threshold"),
            (_be(4, 35000) + _be(2, 2500) + bytes([0x41, 0x01]), "byte7 = 0x01 (pyAgxArm: angle mode)"),
        ]
    elif 0x251 <= cid <= 0x256:
        out += [
            (_be(2, 1234) + _be(2, -2000) + _be(4, -1570), "speed +, current -, pos -"),
            (_be(2, -32768) + _be(2, 32767) + _be(4, INT32_MAX), "extremes"),
            (_be(2, 0) + _be(2, 1000) + _be(4, 0), "1 A"),
        ]
    elif 0x261 <= cid <= 0x266:
        out += [
            (_be(2, 240, False) + _be(2, 35) + _be(1, 40) + bytes([0x40]) + _be(2, 1500, False), "24.0 V, enabled"),
            (_be(2, 65535, False) + _be(2, -20) + _be(1, -10) + bytes([0x80]) + _be(2, 65535, False), "negative temps, stall"),
            (_be(2, 0, False) + _be(2, 0) + _be(1, 0) + bytes([0x10]) + _be(2, 0, False), "collision bit"),
            (_be(2, 260, False) + _be(2, 70) + _be(1, 127) + bytes([0x2F]) + _be(2, 0, False), "fault bits 0-3 and 5"),
        ]
    elif cid == 0x473:
        out += [
            (bytes([1]) + _be(2, 1500) + _be(2, -1500) + _be(2, 3000, False) + b"\x00", "J1 +-150 deg, 3 rad/s"),
            (bytes([2]) + _be(2, 1800) + _be(2, 0) + _be(2, 300, False) + b"\x00", "J2 0..180 deg, raw 300"),
            (bytes([3]) + _be(2, 0) + _be(2, -1700) + _be(2, 3000, False) + b"\x00", "J3 -170..0 deg"),
            (bytes([6]) + _be(2, -100) + _be(2, -32768) + _be(2, 65535, False) + b"\x00", "negative max"),
        ]
    elif cid == 0x476:
        out += [
            (bytes([0x71, 0x00, 0, 0, 0, 0, 0, 0]), "ack of 0x471"),
            (bytes([0x75, 0x01, 0, 0, 0, 0, 0, 0]), "ack of 0x475 set-zero, success"),
            (bytes([0x50, 0x00, 0x07, 0xAE, 0x12, 0x34, 0xAB, 0xCD]), "trajectory point ack (bytes 2-7 used)"),
            (bytes([0x50, 0x00, 0x08, 0xEE, 0x00, 0x01, 0x00, 0x00]), "trajectory CRC failed"),
        ]
    elif cid == 0x478:
        out += [(_be(2, 500, False) + _be(2, 13000, False) + _be(2, 500, False) + _be(2, 13000, False), "typical")]
    elif cid == 0x47B:
        out += [(bytes([0, 1, 2, 3, 4, 8, 0, 0]), "levels 0..8"), (bytes([9, 255, 0, 0, 0, 0, 0, 0]), "undefined levels")]
    elif cid == 0x47C:
        out += [(bytes([1]) + _be(2, 500, False) + bytes(5), "J1 500"), (bytes([6]) + _be(2, 0xFFFF, False) + bytes(5), "J6 max")]
    elif cid == 0x47E:
        out += [(bytes([100, 70, 1, 0, 0, 0, 0, 0]), "100 %, 70 mm, friction 1"),
                (bytes([200, 100, 10, 0, 0, 0, 0, 0]), "200 %, 100 mm, friction 10")]
    elif cid == 0x151:
        out += [
            (bytes([0x01, 0x01, 0x64, 0xAD, 0x00, 0x00, 0x00, 0x00]), "leader frame: CAN ctrl, MOVE J, 100 %, 0xAD"),
            (bytes([0x01, 0x04, 0x32, 0xAD, 0x00, 0x01, 0x00, 0x00]), "MIT mode, installation byte 0x01"),
            (bytes([0x02, 0x06, 0xFF, 0x12, 0x00, 0x03, 0x00, 0x00]), "values the encoder would refuse"),
        ]
    elif 0x155 <= cid <= 0x157:
        out += [(_be(4, 12345) + _be(4, -67890), "plausible"), (_be(4, INT32_MIN) + _be(4, INT32_MAX), "i32 extremes")]
    elif cid == 0x159:
        out += [
            (_be(4, 50000) + _be(2, 1000, False) + bytes([0x01, 0x00]), "leader gripper: 50 mm, 1 N*m, enable"),
            (_be(4, 0) + _be(2, 0, False) + bytes([0x00, 0xAE]), "set zero"),
            (_be(4, -1000) + _be(2, 40000, False) + bytes([0x03, 0x00]), "effort > 0x7FFF"),
        ]
    return out


def _random_count(cid):
    if 0x251 <= cid <= 0x256 or 0x261 <= cid <= 0x266:
        return 10
    if cid in (0x2A1,):
        return 14
    return 12


class DecodeHarness:
    CHANNEL = "hvla-golden-decode"

    def __init__(self):
        self.raw, self.raw_tap = _make_decoder_iface("hvla-golden-decode-raw", self.CHANNEL, False)
        self.flt, self.flt_tap = _make_decoder_iface("hvla-golden-decode-filtered", self.CHANNEL, True)
        self.inj = can.Bus(channel=self.CHANNEL, interface="virtual", preserve_timestamps=True)
        self.specs = _decode_specs()
        self.stamp = 0.0  # deterministic frame timestamps: 1.0, 2.0, ...

    def close(self):
        for p in (self.raw, self.flt):
            p.DisconnectPort()  # C_STD_CAN.Close() shuts down both SDK endpoints
        self.inj.shutdown()

    def _send(self, cid, data):
        self.stamp += 1.0
        n_raw, n_flt = self.raw_tap.count, self.flt_tap.count
        self.inj.send(can.Message(arbitration_id=cid, data=data, dlc=len(data), is_extended_id=False,
                                  timestamp=self.stamp))
        ok = self.raw_tap.wait(n_raw + 1) and self.flt_tap.wait(n_flt + 1)
        return ok, n_raw

    def vector(self, cid, data, tag, note=None):
        desc, view, fields, pview, flt_stamp = self.specs[cid]
        v = {"id": cid, "dlc": len(data), "data": data.hex(), "tag": tag, "sdk_getter": desc}
        if note:
            v["note"] = note
        # The parser is stateless: run it once directly to learn whether this
        # payload makes the SDK raise (the SDK reader thread swallows errors).
        probe_err = None
        try:
            C_PiperParserV2().DecodeMessage(can.Message(arbitration_id=cid, data=data, is_extended_id=False),
                                            PiperMessage())
        except Exception as e:
            probe_err = _err(e)
        ok, n_raw = self._send(cid, data)
        if ok:
            v["path"] = "bus"
            err = self.raw_tap.errors.get(n_raw)
            if err:
                v["sdk_error"] = err
            else:
                v["fields"] = fields(view(self.raw))
                if cid == 0x151:
                    other = _attrs(self.raw.GetArmModeCtrl().mode_ctrl, tuple(v["fields"]))
                    assert other == v["fields"], "GetArmModeCtrl disagrees with GetArmCtrlCode151"
            if flt_stamp is not None:
                v["sdk_filter_accepts"] = flt_stamp(self.flt) == self.stamp
        else:
            v["path"] = "parser.DecodeMessage"
            if probe_err:
                v["sdk_error"] = probe_err
            else:
                msg = PiperMessage()
                C_PiperParserV2().DecodeMessage(can.Message(arbitration_id=cid, data=data, is_extended_id=False), msg)
                obj = pview(msg)
                if hasattr(obj, "cal_effort"):
                    obj.cal_effort()
                v["fields"] = fields(obj)
        return v

    def firmware_case(self, name, frames, note, clear=True):
        if clear:
            self.raw.SearchPiperFirmwareVersion()  # sends the query (to the sink) and clears the SDK buffer
        ok_all = True
        for fr in frames:
            ok, _ = self._send(0x4AF, fr)
            ok_all = ok_all and ok
        res = self.raw.GetPiperFirmwareVersion()
        return {
            "case": name,
            "note": note,
            "cleared_by_SearchPiperFirmwareVersion": clear,
            "path": "bus" if ok_all else "bus (timeout)",
            "frames": [{"id": 0x4AF, "dlc": len(f), "data": f.hex()} for f in frames],
            "stream_ascii": b"".join(frames).decode("latin-1").replace("\x00", "."),
            "sdk_getter": "GetPiperFirmwareVersion()",
            "result": res if isinstance(res, str) else int(res),
        }


def build_decode(rng):
    h = DecodeHarness()
    vectors = []
    try:
        ids = sorted(h.specs)
        for cid in ids:
            vectors.append(h.vector(cid, bytes(8), "zeros"))
            vectors.append(h.vector(cid, b"\xff" * 8, "ones"))
            for data, note in _structured_payloads(cid, rng):
                vectors.append(h.vector(cid, data, "structured", note))
            for _ in range(_random_count(cid)):
                vectors.append(h.vector(cid, bytes(rng.getrandbits(8) for _ in range(8)), "random"))
        fw = build_firmware(h)
    finally:
        h.close()
    return vectors, fw


def _chunks(b, n=8):
    return [b[i:i + n] for i in range(0, len(b), n)]


def _fw_stream(hw="H-V1.2-1", sw="S-V1.8-6"):
    """88-byte reply laid out as pyAgxArm's get_firmware reads it: hardware
    version at 0-7, motor ratio/batch 16-17, node type 32-37, software version
    60-67, production date 68-73, node number 76-77.  Filler bytes are synthetic."""
    buf = bytearray(b" " * 88)

    def put(off, s):
        buf[off:off + len(s)] = s.encode("ascii")

    put(0, hw)
    put(16, "01")
    put(32, "ARM_MC")
    put(60, sw)
    put(68, "250101")
    put(76, "01")
    return bytes(buf)


def build_firmware(h):
    cases = []
    s = _fw_stream()
    cases.append(h.firmware_case("realistic_88_bytes", _chunks(s),
                                 "11 frames, H-V1.2-1 hardware text first, S-V1.8-6 at bytes 60-67"))
    s2 = b"H-V1.2-1" + b" " * 6 + b"S-V1.7-4" + b" " * 2
    cases.append(h.firmware_case("version_split_across_frames", _chunks(s2),
                                 "'S-V' starts at byte 14: the version spans frames 1 and 2"))
    cases.append(h.firmware_case("no_software_version", _chunks(b"H-V1.2-1" + b" " * 8 + b"ARM_MC  "),
                                 "no 'S-V' in the buffer: SDK returns -0x4AF"))
    cases.append(h.firmware_case("truncated", _chunks(b"H-V1.2-1" + b" " * 4 + b"S-V1"),
                                 "buffer ends 4 bytes after 'S-V': SDK returns the short string"))
    cases.append(h.firmware_case("short_last_frame", [b"H-V1.2-1", b"S-V1.8-", b"6"],
                                 "DLC 7 then DLC 1: the SDK appends msg.data as received (synthetic)"))
    cases.append(h.firmware_case("stale_then_new_without_clear_part1", _chunks(_fw_stream(sw="S-V1.7-4")),
                                 "first reply, buffer cleared before"))
    cases.append(h.firmware_case("stale_then_new_without_clear_part2", _chunks(_fw_stream(sw="S-V1.8-6")),
                                 "second reply appended WITHOUT SearchPiperFirmwareVersion(): the first "
                                 "'S-V' (old reply) wins", clear=False))
    return cases


# --------------------------------------------------------------------------- output


def _dump_compact(v):
    return json.dumps(v, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)


def render(doc):
    """JSON with sorted keys, one vector per line (small, diff-friendly, stable)."""
    lines = ["{"]
    keys = sorted(doc)
    for i, k in enumerate(keys):
        val = doc[k]
        end = "," if i < len(keys) - 1 else ""
        if isinstance(val, list) and val and isinstance(val[0], dict):
            lines.append(f"{json.dumps(k)}:[")
            for j, item in enumerate(val):
                lines.append(_dump_compact(item) + ("," if j < len(val) - 1 else ""))
            lines.append("]" + end)
        else:
            lines.append(f"{json.dumps(k)}:{_dump_compact(val)}{end}")
    lines.append("}")
    return "\n".join(lines) + "\n"


def _summary(doc):
    enc, dec = {}, {}
    for v in doc["encode"]:
        for fid in sorted({f["id"] for f in v["frames"]}) or ["none"]:
            key = f"0x{fid:03X}" if fid != "none" else "no frame"
            enc[key] = enc.get(key, 0) + 1
    for v in doc["decode"]:
        key = f"0x{v['id']:03X}"
        dec[key] = dec.get(key, 0) + 1
    return enc, dec


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="fixture path (JSON)")
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED)
    args = ap.parse_args(argv)

    rng = random.Random(args.seed)
    encode = build_encode(rng)
    decode, firmware = build_decode(rng)
    doc = {
        "generator": GENERATOR,
        "regenerate": REGENERATE,
        "piper_sdk": PIPER_SDK_VERSION,
        "python_can": PYTHON_CAN_VERSION,
        "seed": args.seed,
        "harness": {
            "encode": "C_PiperInterface_V2 on a python-can virtual bus; frames captured by a second virtual endpoint",
            "decode": "frames sent over a python-can virtual bus into running C_PiperInterface_V2 reader threads; "
                      "fields from the instance with DisableFilterAbnormalData(); sdk_filter_accepts from a second "
                      "instance with the SDK default (filter on); start_sdk_joint_limit=False, "
                      "start_sdk_gripper_limit=False (SDK defaults)",
            "tags": {
                "boundary": "edge or default values inside the SDK's accepted range",
                "random": "seeded random arguments / payload",
                "grid": "MIT float exactly on a quantisation step, evaluated in float64",
                "structured": "hand-made meaningful payload (see note)",
                "zeros": "all-zero payload",
                "ones": "all-0xFF payload",
                "out_of_range": "accepted by the SDK although outside the documented range",
                "rejected": "SDK raised (sdk_error) or refused; frames lists whatever it sent before",
            },
        },
        "unsupported": [
            {"id": 0x121, "what": "LED control: piper_msgs/msg_v2/transmit/arm_light_ctrl.py is empty; "
                                  "CanIDPiper.ARM_LIGHT_CTRL exists but EncodeMessage has no branch"},
            {"id": 0x422, "what": "CAN-upgrade silent mode: ID defined, no encoder"},
            {"id": 0x481, "what": "0x481-0x486 per-link V/acc feedback: IDs mapped, DecodeMessage has no branch"},
            {"id": 0x181, "what": "0x181-0x187 CPV channel: not in the V2 parser"},
        ],
        "encode": encode,
        "decode": decode,
        "firmware_string": firmware,
    }
    text = render(doc)
    json.loads(text)  # must be valid JSON
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w", encoding="ascii", newline="\n") as f:
        f.write(text)
    enc, dec = _summary(doc)
    print(f"wrote {args.out}: {len(text)} bytes, {len(encode)} encode, {len(decode)} decode, "
          f"{len(firmware)} firmware_string vectors")
    print("encode vectors per frame id:", ", ".join(f"{k}={enc[k]}" for k in sorted(enc)))
    print("decode vectors per id:", ", ".join(f"{k}={dec[k]}" for k in sorted(dec)))
    paths = sorted({v["path"] for v in decode})
    print("decode paths:", paths)
    return 0


if __name__ == "__main__":
    sys.exit(main())
