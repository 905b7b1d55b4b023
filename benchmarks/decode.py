"""Decode throughput of the skin CAN receiver (drivers.skin_can.SkinDecoder.feed).

Builds a realistic stream for 162 sensors on 3 buses (6 units per bus with 8..12 sensors, PROX
at 50 Hz per bank, STATUS at 10 Hz, two units per bus streaming IMU at 100 Hz, 0.5 % frames
with a corrupted CRC), then feeds it bus by bus in batches of 10 ms of bus time, as the control
loop's readers would, on one core. Prints the median and the p99 (slowest 1 % of batches)
per-batch rate in checked frames/s.

Usage: /work/venv/bin/python benchmarks/decode.py [--frames N] [--batch-frames M]
"""

from __future__ import annotations

import argparse
import gc
import random
import statistics
import sys
import time
from pathlib import Path

import can
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.skin_can import (
    SkinDecoder,
    UnitSpec,
    accel_message,
    gyro_message,
    prox_message,
    status_message,
)

BUS_SENSORS = (12, 9, 9, 8, 8, 8)  # 54 sensors per bus, 162 on 3 buses
N_BUSES = 3
IMU_UNITS_PER_BUS = 2
BAD_CRC_FRACTION = 0.005


def build_bus_stream(
    units: list[UnitSpec], duration: float, t0: float, rng: random.Random
) -> list[tuple[can.Message, float]]:
    """Time-ordered (message, time) pairs of one bus for ``duration`` seconds."""
    events: list[tuple[float, int, can.Message]] = []
    seq = 0
    n_prox = round(duration / 0.020)
    for u in units:
        for bank in range((u.n_sensors + 2) // 3):
            for k in range(n_prox):
                t = t0 + k * 0.020 + rng.uniform(0.0, 0.019)
                dist = [rng.randrange(0, 0xFFFE) for _ in range(3)]
                for s in range(3):
                    if 3 * bank + s >= u.n_sensors:
                        dist[s] = 0xFFFE
                events.append((t, seq, prox_message(u.unit_id, bank, k & 15, dist, t)))
                seq += 1
        for k in range(round(duration / 0.100)):
            t = t0 + k * 0.100 + rng.uniform(0.0, 0.099)
            events.append((t, seq, status_message(u.unit_id, k & 15, 0, u.n_sensors, 0x0102, 0, t)))
            seq += 1
    for u in units[:IMU_UNITS_PER_BUS]:
        for k in range(round(duration / 0.010)):
            t = t0 + k * 0.010 + rng.uniform(0.0, 0.009)
            acc = [rng.uniform(-20, 20) for _ in range(3)]
            gyr = [rng.uniform(-5, 5) for _ in range(3)]
            events.append((t, seq, accel_message(u.unit_id, k & 15, acc, t)))
            events.append((t, seq + 1, gyro_message(u.unit_id, k & 15, gyr, t)))
            seq += 2
    events.sort()
    out: list[tuple[can.Message, float]] = []
    for t, _, msg in events:
        if rng.random() < BAD_CRC_FRACTION:
            msg.data[rng.randrange(8)] ^= 1 << rng.randrange(8)
        out.append((msg, t))
    return out


def main() -> int:
    """Run the benchmark and print the figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300_000, help="total frames (all buses)")
    ap.add_argument("--batch-frames", type=int, default=2_000, help="frames per timed batch")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()

    rng = random.Random(args.seed)
    n_total = N_BUSES * sum(BUS_SENSORS)
    raw_mm = np.full(n_total, 0xFFFE, dtype=np.uint16)
    t_rx = np.full(n_total, -np.inf)
    frames_per_s_per_bus = sum(((n + 2) // 3) * 50 + 10 for n in BUS_SENSORS)
    frames_per_s_per_bus += IMU_UNITS_PER_BUS * 200
    duration = args.frames / (N_BUSES * frames_per_s_per_bus)
    decoders: list[SkinDecoder] = []
    streams: list[list[tuple[can.Message, float]]] = []
    first = 0
    for _bus in range(N_BUSES):
        units = []
        for i, n in enumerate(BUS_SENSORS):
            units.append(UnitSpec(unit_id=10 + i, n_sensors=n, first_index=first))
            first += n
        decoders.append(SkinDecoder(units, n_total, raw_mm=raw_mm, t_rx=t_rx))
        streams.append(build_bus_stream(units, duration, 1000.0, rng))

    # Batches: equal slices of every bus's stream (a few loop cycles' worth of frames).
    total = sum(len(s) for s in streams)
    n_batches = max(1, total // args.batch_frames)
    batches: list[list[list[tuple[can.Message, float]]]] = []
    for b in range(n_batches):
        batches.append(
            [s[b * len(s) // n_batches : (b + 1) * len(s) // n_batches] for s in streams]
        )

    rates: list[float] = []
    gc.collect()
    for batch in batches:
        n = 0
        start = time.perf_counter_ns()
        for dec, pairs in zip(decoders, batch, strict=True):
            feed = dec.feed
            for msg, t in pairs:
                feed(msg, t)
            n += len(pairs)
        elapsed = time.perf_counter_ns() - start
        rates.append(n / (elapsed * 1e-9))

    rates.sort()
    median = statistics.median(rates)
    p99 = rates[max(0, int(0.01 * len(rates)) - 1)] if len(rates) >= 100 else rates[0]
    acc = sum(d.counters.accepted for d in decoders)
    frames = sum(d.counters.frames for d in decoders)
    crc = sum(d.counters.crc for d in decoders)
    lost = sum(d.counters.lost for d in decoders)
    print(
        f"skin_can decode: {frames} frames ({acc} accepted, {crc} bad CRC, {lost} lost) "
        f"on {N_BUSES} buses, "
        f"{n_total} sensors, {len(rates)} batches of ~{total // n_batches} frames"
    )
    print(f"  median {median:,.0f} frames/s   p99 (slowest 1 % of batches) {p99:,.0f} frames/s")
    print(f"  mean per frame {1e6 / median:.2f} us (median batch)")
    target = 50_000
    print(f"  target >= {target:,} frames/s: {'OK' if p99 >= target else 'BELOW TARGET'}")
    return 0 if p99 >= target else 1


if __name__ == "__main__":
    raise SystemExit(main())
