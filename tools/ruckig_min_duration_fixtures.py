#!/usr/bin/env python3
"""Writes daemon/tests/fixtures/ruckig_min_duration.json: official Ruckig (PyPI ruckig 0.19.4) with a minimum duration.

The official Rust crate (`ruckig` 0.19.4, the oracle of daemon/tests/ruckig_oracle.rs) cannot set
`minimum_duration`, but the control loop always sets one (SPEC section 5 step 1: the lookahead T_la), so the
Python binding of the same C++ release produces these reference trajectories. daemon/tests/ruckig_min_duration.rs
checks rsruckig (through hvla's ArmTrajectory) against them.

Deterministic: seeded `random.Random`, inputs rounded to 6 decimals and sample times to 9 (so a JSON reader
gets exactly the doubles Ruckig got), outputs rounded to 12 decimals, sorted keys, one case per line. A rerun
with the same ruckig build is byte-identical.

Usage (from the repository root; see tools/README.md):
    python3 -m venv /tmp/rvenv && /tmp/rvenv/bin/pip install ruckig==0.19.4
    /tmp/rvenv/bin/python tools/ruckig_min_duration_fixtures.py --out daemon/tests/fixtures/ruckig_min_duration.json
"""

import argparse
import json
import random
import sys
from importlib import metadata

REQUIRED_RUCKIG = "0.19.4"
DOFS = 6
DT_S = 0.005  # the control period (200 Hz)
LOOKAHEAD_S = 0.02  # SPEC T_la: the minimum duration the control loop passes every tick

try:
    import ruckig
except ImportError:
    sys.exit(f"ruckig is not installed: pip install ruckig=={REQUIRED_RUCKIG} (into a venv)")

if metadata.version("ruckig") != REQUIRED_RUCKIG:
    sys.exit(f"need ruckig=={REQUIRED_RUCKIG}, found {metadata.version('ruckig')}: the fixture pins that release")


def r_in(x):
    """Inputs: 6 decimals, exactly representable by the shortest repr and exactly parsed back."""
    return round(x, 6)


def r_out(x):
    """Outputs: 12 decimals, far inside the test's 1e-9 tolerance and stable across builds of the wheel."""
    return round(x, 12)


def solve(limits, current, target, min_duration_s):
    """Official Ruckig: position interface, synchronization Time, duration Continuous, no position limits."""
    inp = ruckig.InputParameter(DOFS)
    inp.synchronization = ruckig.Synchronization.Time
    inp.duration_discretization = ruckig.DurationDiscretization.Continuous
    inp.current_position = current["q"]
    inp.current_velocity = current["qd"]
    inp.current_acceleration = current["qdd"]
    inp.target_position = target["q"]
    inp.target_velocity = target["qd"]
    inp.target_acceleration = [0.0] * DOFS
    inp.max_velocity = [limits["v"]] * DOFS
    inp.max_acceleration = [limits["a"]] * DOFS
    inp.max_jerk = [limits["j"]] * DOFS
    if min_duration_s is not None:
        inp.minimum_duration = min_duration_s
    otg = ruckig.Ruckig(DOFS, DT_S)
    traj = ruckig.Trajectory(DOFS)
    result = otg.calculate(inp, traj)
    if result != ruckig.Result.Working:
        raise RuntimeError(f"ruckig refused a generated case ({result}): {current} -> {target}")
    return traj


def random_limits(rng):
    # Around the SPEC's 1.5 rad/s, 4 rad/s², 50 rad/s³, inside the hardware's 3 rad/s and 5 rad/s²; some cases
    # at the 0.3 rad/s park speed.
    v = 0.3 if rng.random() < 0.15 else rng.uniform(0.8, 3.0)
    return {"v": r_in(v), "a": r_in(rng.uniform(1.0, 5.0)), "j": r_in(rng.uniform(20.0, 100.0))}


def random_state(rng, limits, v_frac, a_frac):
    return {
        "q": [r_in(rng.uniform(-2.5, 2.5)) for _ in range(DOFS)],
        "qd": [r_in(rng.uniform(-v_frac, v_frac) * limits["v"]) for _ in range(DOFS)],
        "qdd": [r_in(rng.uniform(-a_frac, a_frac) * limits["a"]) for _ in range(DOFS)],
    }


def lookahead_case(rng, smooth):
    """The control loop's shape: moving, the target one lookahead ahead, minimum duration T_la. `smooth`: the state
    follows a smooth reference (small acceleration, the target where that motion leads; the minimum usually
    binds); otherwise the reference turns (velocity change up to 0.3 rad/s; the limits bind)."""
    limits = random_limits(rng)
    v = limits["v"]
    current = random_state(rng, limits, 0.9, 0.02 if smooth else 0.6)
    dv, dq = (0.001, 2e-5) if smooth else (0.3, 0.003)
    qd_f = [
        r_in(max(-v, min(v, qd + qdd * LOOKAHEAD_S + rng.uniform(-dv, dv))))
        for qd, qdd in zip(current["qd"], current["qdd"])
    ]
    q_f = [
        r_in(q + 0.5 * (qd + vf) * LOOKAHEAD_S + rng.uniform(-dq, dq))
        for q, qd, vf in zip(current["q"], current["qd"], qd_f)
    ]
    return limits, current, {"q": q_f, "qd": qd_f}, LOOKAHEAD_S


def wide_target(rng, limits, current):
    """Anywhere in the arms' range; about one joint in five does not move (same position, zero velocity)."""
    q_f, qd_f = [], []
    for q in current["q"]:
        if rng.random() < 0.2:
            q_f.append(q)
            qd_f.append(0.0)
        else:
            q_f.append(r_in(rng.uniform(-2.5, 2.5)))
            qd_f.append(r_in(rng.uniform(-1.0, 1.0) * limits["v"]))
    return {"q": q_f, "qd": qd_f}


def scaled_case(rng, lo, hi):
    """A wide case whose minimum duration is the natural (time-optimal) duration times U(lo, hi)."""
    limits = random_limits(rng)
    current = random_state(rng, limits, 1.0, 1.0)
    target = wide_target(rng, limits, current)
    natural = solve(limits, current, target, None).duration
    return limits, current, target, r_in(natural * rng.uniform(lo, hi))


def hold_case(rng):
    """At rest on the target: the minimum duration alone sets the (motionless) trajectory's length."""
    limits = random_limits(rng)
    q = [r_in(rng.uniform(-2.5, 2.5)) for _ in range(DOFS)]
    zero = [0.0] * DOFS
    return limits, {"q": q, "qd": zero, "qdd": zero}, {"q": q, "qd": zero}, r_in(rng.uniform(0.01, 0.5))


def make_case(name, kind, limits, current, target, min_duration_s):
    natural = solve(limits, current, target, None).duration
    traj = solve(limits, current, target, min_duration_s)
    duration = traj.duration
    samples = []
    for t in (DT_S, round(0.5 * duration, 9), round(duration, 9)):
        q, qd, qdd = traj.at_time(t)
        sample = {"t_s": t, "q": [r_out(x) for x in q], "qd": [r_out(x) for x in qd]}
        if t == DT_S:
            # The control loop keeps the whole state after one period; later samples need only q and q̇.
            sample["qdd"] = [r_out(x) for x in qdd]
        samples.append(sample)
    return {
        "name": name,
        "kind": kind,
        "limits": limits,
        "current": current,
        "target": target,
        "min_duration_s": min_duration_s,
        "natural_duration_s": r_out(natural),
        "duration_s": r_out(duration),
        "samples": samples,
    }


def smoothstep_reference(t, start, goal, move_s):
    """A smooth reference from `start` to `goal` over `move_s`, then held: r = start + (goal − start)·(3s² − 2s³).
    Plain arithmetic in a fixed order, so the Rust test computes the same doubles."""
    s = min(max(t / move_s, 0.0), 1.0)
    r = [a + (b - a) * (s * s * (3.0 - 2.0 * s)) for a, b in zip(start, goal)]
    rd = [(b - a) * (6.0 * s * (1.0 - s)) / move_s for a, b in zip(start, goal)]
    return r, rd


def closed_loop_trace(name, limits, velocity_limit, start_state, goal, move_s, ticks, every):
    """The control loop without projection: each tick k Ruckig goes from its own last state toward the reference
    one lookahead ahead, (r(k·dt + T_la), ṙ(k·dt + T_la), 0), minimum duration T_la. Every `every`-th tick is
    recorded: the exact state it started from (as repr strings, which any correct parser turns back into the
    same doubles), the state after it (rounded like every output), and whether the reference still moved."""
    q, qd, qdd = list(start_state["q"]), list(start_state["qd"]), list(start_state["qdd"])
    lim = dict(limits, v=velocity_limit)
    records = []
    for k in range(ticks):
        t_ref = k * DT_S + LOOKAHEAD_S
        r, rd = smoothstep_reference(t_ref, start_state["q"], goal, move_s)
        rd = [max(-velocity_limit, min(velocity_limit, x)) for x in rd]
        traj = solve(lim, {"q": q, "qd": qd, "qdd": qdd}, {"q": r, "qd": rd}, LOOKAHEAD_S)
        after = [list(x) for x in traj.at_time(DT_S)]
        if (k + 1) % every == 0:
            records.append({
                "k": k,
                "reference_moving": t_ref < move_s,
                "before": {"q": [repr(x) for x in q], "qd": [repr(x) for x in qd], "qdd": [repr(x) for x in qdd]},
                "after": {"q": [r_out(x) for x in after[0]], "qd": [r_out(x) for x in after[1]],
                          "qdd": [r_out(x) for x in after[2]]},
            })
        q, qd, qdd = after
    return {"name": name, "limits": limits, "velocity_limit": velocity_limit, "start": start_state, "goal": goal,
            "move_s": move_s, "ticks": ticks, "every": every, "records": records}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="the fixture file to write")
    parser.add_argument("--seed", type=int, default=20240917)
    args = parser.parse_args()

    rng = random.Random(args.seed)
    plan = [("lookahead_smooth", 55, lambda r: lookahead_case(r, True)),
            ("lookahead_turning", 45, lambda r: lookahead_case(r, False)),
            ("binding", 55, lambda r: scaled_case(r, 1.05, 3.0)),
            ("not_binding", 40, lambda r: scaled_case(r, 0.1, 0.95)),
            ("barely_binding", 10, lambda r: scaled_case(r, 1.0005, 1.002)),
            ("hold", 10, hold_case)]
    cases = []
    for kind, count, generate in plan:
        for i in range(count):
            cases.append(make_case(f"{kind}_{i:03}", kind, *generate(rng)))

    zero = [0.0] * DOFS
    traces = [
        # A 2 s move at the SPEC limits, then 1 s holding its end (where Ruckig's hold jitter lives).
        closed_loop_trace("smoothstep_then_hold", {"v": 1.5, "a": 4.0, "j": 50.0}, 1.5,
                          {"q": [0.1, -0.5, 1.2, 0.0, -1.0, 2.0], "qd": zero, "qdd": zero},
                          [1.1, 0.2, 0.4, -0.9, 0.5, 1.2], 2.0, 600, 20),
        # Parking at the 0.3 rad/s park speed from a moving state (the stop just ended with speed left),
        # the reference a 2 s smoothstep to the rest pose, then held.
        closed_loop_trace("park_from_moving", {"v": 1.5, "a": 4.0, "j": 50.0}, 0.3,
                          {"q": [0.4, -0.3, 0.2, 0.25, -0.1, 0.3], "qd": [1.2, -0.8, 0.5, 0.0, -0.3, 1.0],
                           "qdd": [1.0, 0.5, -2.0, 0.0, 0.0, -1.0]}, zero, 2.0, 600, 20),
    ]

    header = {"generator": "tools/ruckig_min_duration_fixtures.py", "ruckig": REQUIRED_RUCKIG, "seed": args.seed,
              "dt_s": DT_S, "interface": "position", "synchronization": "Time", "duration_discretization":
              "Continuous", "note": "inputs rounded to 6 decimals, outputs to 12; samples at dt (with qdd), T/2, T"}
    lines = [json.dumps(case, sort_keys=True, separators=(",", ":")) for case in cases]
    trace_lines = [json.dumps(trace, sort_keys=True, separators=(",", ":")) for trace in traces]
    text = ('{"header":' + json.dumps(header, sort_keys=True, separators=(",", ":")) + ',\n"cases":[\n'
            + ",\n".join(lines) + '\n],\n"closed_loop":[\n' + ",\n".join(trace_lines) + "\n]}\n")
    with open(args.out, "w", encoding="utf-8", newline="\n") as f:
        f.write(text)
    print(f"wrote {len(cases)} cases, {len(text)} bytes to {args.out}")


if __name__ == "__main__":
    main()
