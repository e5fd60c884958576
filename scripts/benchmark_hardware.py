"""Benchmarks of the hardware path on loopback (issue 12, "Goals"):

1. ``ft``: F/T latency. A FakeHexE streams at 1 kHz to the HexE driver over UDP on
   127.0.0.1; latency = arrival time in the driver's receiver thread minus the fake's send
   time (same monotonic clock), and the achieved rate.
2. ``gripper``: Modbus RTU round trips (status reads, 50 Hz) to the 2F-85 fake of the
   loopback's devices process, over its pseudo-terminal null modem: latencies, and how
   many exceed the default 0.1 s timeout.
3. ``jitter``: the 10 Hz decision loop of a paced loopback episode (plug insertion, the
   ``--controller``, default nominal, which stays in contact on the rim until the limit,
   or a prior, whose chunks are computed in the MotionPrior's worker thread; ``--seconds``
   long): lateness of each decision tick behind the wall clock, interval jitter, overruns
   (a tick more than one period late), and a prior's chunk latencies.
4. ``faults``: every fault of item 5 injected ``--trials`` times into short loopback
   episodes; counts of detections within one decision (100 ms; the gripper's Modbus
   timeout on top), missed detections and unhandled exceptions.

    .venv/bin/python scripts/benchmark_hardware.py [ft] [gripper] [jitter] [faults]
        [--seconds 60] [--controller nominal] [--seed 1000] [--set KEY=VALUE] [--trials 5]
        [--out FILE.json]

Prints one JSON document (and writes it to --out).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import traceback
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
LOOPBACK = ROOT / "diagrams/hardware_loopback/plug_insertion.yaml"


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def bench_ft(seconds: float = 5.0) -> dict:
    from forcerft_drake.hardware.fake_hexe import FakeHexE
    from forcerft_drake.hardware.hexe import HexE

    wrench = np.array([1.0, 2.0, 3.0, 0.1, 0.2, 0.3])
    with FakeHexE(lambda: wrench, log_sends=True) as fake, \
            HexE("127.0.0.1", fake.port) as sensor:
        sensor.latencies = []
        sensor.connect(speed_ms=1)
        time.sleep(seconds)
        arrivals = dict(sensor.latencies)
        sent = dict(fake.sent)
    common = sorted(set(arrivals) & set(sent))
    latency = np.array([arrivals[s] - sent[s] for s in common]) * 1000
    times = np.array([arrivals[s] for s in common])
    gaps = np.diff(times) * 1000
    return {"samples": len(common), "rate_hz": len(common) / (times[-1] - times[0]),
            "latency_ms": {"p50": float(np.percentile(latency, 50)),
                           "p99": float(np.percentile(latency, 99)),
                           "max": float(latency.max())},
            "gap_ms": {"p99": float(np.percentile(gaps, 99)), "max": float(gaps.max())}}


def bench_gripper(requests: int = 300) -> dict:
    import multiprocessing

    from pymodbus import FramerType
    from pymodbus.client import ModbusSerialClient

    from forcerft_drake.hardware.loopback_link import LoopbackLink, run_devices
    from forcerft_drake.hardware.robotiq import DEVICE_ID, STATUS_REGISTER

    context = multiprocessing.get_context("spawn")
    link = LoopbackLink(context, None)
    end, child = context.Pipe()
    process = context.Process(target=run_devices, args=(link, 0.02, child), daemon=True)
    process.start()
    try:
        _, _, port = end.recv()
        client = ModbusSerialClient(port, framer=FramerType.RTU, baudrate=115200,
                                    timeout=1.0, retries=0)
        client.connect()
        times = []
        for _ in range(requests):
            started = time.perf_counter()
            client.read_holding_registers(STATUS_REGISTER, count=3, device_id=DEVICE_ID)
            times.append(time.perf_counter() - started)
            time.sleep(0.02)
        client.close()
    finally:
        link.shutdown()
        process.join(timeout=5.0)
    ms = np.array(times) * 1000
    return {"requests": requests, "round_trip_ms": {
        "p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)),
        "max": float(ms.max())}, "over_100_ms": int(np.sum(ms > 100))}


def bench_jitter(seconds: float, controller: str, seed: int, overrides=None) -> dict:
    import torch

    torch.set_num_threads(1)  # the prior's worker thread; a second one only contends here
    from forcerft_drake.episode import run_episode
    from forcerft_drake.scenario import load_scenario
    from forcerft_drake.tasks import make_task

    overrides = dict(overrides or {})
    scenario = load_scenario(LOOPBACK, {"controller": controller, **overrides})
    task = make_task("plug_insertion")
    task.time_limit = seconds
    result, _ = run_episode(scenario, seed, task=task)
    return {"controller": controller, "seed": seed, "overrides": overrides,
            "seconds": result.duration,
            "success": result.success, "stop_cause": result.stop_cause,
            "stop_detail": result.stop_detail, "final_task_state": result.final_task_state,
            **result.timing}


FAULT_NAMES = ("ft_pause", "ft_reorder", "ft_status", "ft_saturated", "robot_reflex",
               "robot_connection", "gripper_timeout", "gripper_fault", "camera_stale",
               "operator_device")


def one_fault(name: str) -> dict:
    from forcerft_drake.episode import run_paced
    from forcerft_drake.hardware import loopback_link as L
    from forcerft_drake.scenario import load_scenario
    from forcerft_drake.stations.impedance import STATUS_STOP_CAUSE, StopCause
    from forcerft_drake.tasks import make_task

    injections = {"ft_pause": (L.F_FT_PAUSE, 0.5), "ft_reorder": (L.F_FT_REORDER, 1),
                  "ft_status": (L.F_FT_STATUS, 0x20), "ft_saturated": (L.F_FT_SATURATE, 1),
                  "robot_reflex": (L.F_ROBOT_REFLEX, 1),
                  "robot_connection": (L.F_ROBOT_DISCONNECT, 1),
                  "gripper_timeout": (L.F_GRIPPER_SILENT, 1),
                  "gripper_fault": (L.F_GRIPPER_FAULT, 0x0E),
                  "camera_stale": (L.F_CAMERA_FREEZE, 1)}
    overrides = {"controller": "expert"}
    lost = {"now": False}
    if name == "operator_device":
        overrides = {"controller": "force_prior", "operator.kind": "spacemouse"}
        from forcerft_drake import episode
        from forcerft_drake.hardware.teleop_devices import RecordedReports

        class Vanishing(RecordedReports):
            def __call__(self):
                if lost["now"]:
                    raise OSError("device disconnected")
                return super().__call__()

        episode.open_operator_device = lambda section: Vanishing([(np.zeros(6), (0, 0))])
    scenario = load_scenario(LOOPBACK, overrides)
    task = make_task("plug_insertion")
    task.time_limit = 2.5 if name == "camera_stale" else 1.5

    def inject(station):
        if name == "operator_device":
            lost["now"] = True
        else:
            station.inject(*injections[name])

    station, status, _, injected = run_paced(scenario, task, inject, at=0.5)
    latched = [f for f in station.faults if f["latched"]]
    cause = StopCause.NAMES[int(status[STATUS_STOP_CAUSE])]
    if latched and not injected:  # a stop before anything was injected: a false alarm
        return {"detected": False, "spurious": True, "cause": cause,
                "detail": latched[0]["detail"]}
    if not latched:
        return {"detected": False, "cause": cause}
    delay = latched[0]["wall"] - injected["wall"]
    return {"detected": True, "cause": cause, "delay_s": delay,
            "sim_delay_s": latched[0]["t"] - injected["t"]}


def bench_faults(trials: int) -> dict:
    # The gripper's Modbus timeout (loopback 0.5 s), the camera's 0.2 s + 1 s and the
    # stand-in's 0.1 s connection timeout come on top of one decision.
    budget = {"gripper_timeout": 0.1 + 0.5, "camera_stale": 1.0 + 0.2 + 0.1,
              "robot_connection": 0.1 + 0.1}
    results = {}
    for name in FAULT_NAMES:
        counts = {"trials": trials, "detected_in_time": 0, "late": 0, "missed": 0,
                  "unhandled_exceptions": 0, "delays_ms": []}
        for _ in range(trials):
            try:
                outcome = one_fault(name)
            except Exception:  # noqa: BLE001 - counted, that is the point
                counts["unhandled_exceptions"] += 1
                counts.setdefault("errors", []).append(traceback.format_exc(limit=2))
                continue
            if outcome.get("spurious"):
                counts["stopped_before_injection"] = counts.get(
                    "stopped_before_injection", 0) + 1
                counts.setdefault("spurious_causes", []).append(
                    f"{outcome['cause']}: {outcome['detail']}")
                continue
            if not outcome["detected"]:
                counts["missed"] += 1
                continue
            counts["delays_ms"].append(round(1000 * outcome["delay_s"], 1))
            if outcome["delay_s"] <= budget.get(name, 0.1):
                counts["detected_in_time"] += 1
            else:
                counts["late"] += 1
        counts["budget_ms"] = 1000 * budget.get(name, 0.1)
        results[name] = counts
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", nargs="*", choices=["ft", "gripper", "jitter", "faults"],
                        help="default: all")
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--controller", default="nominal",
                        choices=["expert", "nominal", "idle", "force_prior",
                                 "smolvla_sft"])
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--trials", type=int, default=5)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a scenario override for the jitter episode (repeatable), "
                        "e.g. station.hardware.gripper_timeout=2.0")
    parser.add_argument("--out")
    args = parser.parse_args()
    args.what = args.what or ["ft", "gripper", "jitter", "faults"]
    import os

    report = {"cpu": cpu_name(), "cores": os.cpu_count(),
              "load_average_at_start": os.getloadavg()}
    if "ft" in args.what:
        report["ft"] = bench_ft()
    if "gripper" in args.what:
        report["gripper"] = bench_gripper()
    if "jitter" in args.what:
        from forcerft_drake.scenario import parse_override

        overrides = dict(parse_override(item) for item in args.set)
        report["jitter"] = bench_jitter(args.seconds, args.controller, args.seed, overrides)
    if "faults" in args.what:
        report["faults"] = bench_faults(args.trials)
    report["load_average_at_end"] = os.getloadavg()
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
