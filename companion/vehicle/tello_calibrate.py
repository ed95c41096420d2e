"""`vlfly tello calibrate`: measure how the Tello's `rc` sticks turn into velocity.

The drone takes off, holds each stick value for `hold_s` and reads the steady velocity from its
state datagrams (the mean of the last half of the hold), forward then back so it ends near where
it started; then up/down and yaw the same way. The fit per axis: the dead band is the largest
stick that moved it less than `moving_m_s`; the gain (rc per m/s, per rad/s) is a least-squares
line through the origin over the sticks beyond it. The result is the profile's
`vehicle.calibration`. Needs about 3 m of clear space ahead and behind, and 1.5 m above; takes
about 90 s. The state reports velocity in 0.1 m/s steps, so the sticks go up to full, where
that rounding is small beside the speed; holds shorter than about 1.5 s end before the velocity
settles (both would overstate the gain).
"""

from __future__ import annotations

import argparse
import asyncio
import math
from dataclasses import dataclass

from companion.types import VelocityCommand
from companion.vehicle.tello import TelloVehicle

STICKS = (4, 5, 6, 8, 15, 30, 60, 100)  # dense near the dead band, up to full stick
AXES = ("horizontal", "vertical", "yaw")
YAW_MAX_STICK = 60


@dataclass(frozen=True)
class AxisFit:
    gain: float  # rc units per m/s (or per rad/s)
    dead_band: int
    residual: float  # rms of velocity - stick / gain over the fitted points


def fit_axis(samples: list[tuple[int, float]], moving: float) -> AxisFit:
    """(stick, steady velocity) pairs -> gain and dead band. Signs are folded (|stick|, |v|)."""
    folded = sorted((abs(s), abs(v)) for s, v in samples)
    dead = max((s for s, v in folded if v < moving), default=0)
    used = [(s, v) for s, v in folded if s > dead and v >= moving]
    if len(used) < 2:
        raise ValueError(f"too few moving samples to fit ({len(used)}): {folded}")
    # v = s / gain: least squares for 1/gain through the origin.
    inverse = sum(s * v for s, v in used) / sum(s * s for s, _ in used)
    gain = 1.0 / inverse
    rms = math.sqrt(sum((v - s / gain) ** 2 for s, v in used) / len(used))
    return AxisFit(round(gain, 2), dead, round(rms, 4))


def _velocity(vehicle: TelloVehicle, axis: str) -> float:
    t = vehicle.telemetry
    if t.velocity_ned is None or t.attitude is None:
        raise RuntimeError("no Tello state received yet (velocity and attitude)")
    if axis == "horizontal":
        v, yaw = t.velocity_ned, t.attitude.yaw_rad
        return v.north_m_s * math.cos(yaw) + v.east_m_s * math.sin(yaw)  # along the nose
    if axis == "vertical":
        return -t.velocity_ned.down_m_s
    return t.attitude.yaw_rate_rad_s


async def _hold(vehicle: TelloVehicle, sticks: tuple[int, int, int, int], axis: str,
                hold_s: float) -> float:  # fmt: skip
    """Send `sticks` at 20 Hz for `hold_s`; the mean velocity over the second half."""
    readings: list[float] = []
    loop = asyncio.get_running_loop()
    start = loop.time()
    while (elapsed := loop.time() - start) < hold_s:
        vehicle.send_sticks(*sticks)
        if elapsed >= hold_s / 2:
            readings.append(_velocity(vehicle, axis))
        await asyncio.sleep(0.05)
    return sum(readings) / max(1, len(readings))


async def calibrate(
    vehicle: TelloVehicle, hold_s: float = 2.0, sticks: tuple[int, ...] = STICKS
) -> dict[str, AxisFit]:
    """Take off, measure each axis at each stick value, land; the fits by axis."""
    await vehicle.wait_ready(20)
    await vehicle.arm()
    await vehicle.takeoff(1.2)
    await vehicle.start_velocity_control()
    samples: dict[str, list[tuple[int, float]]] = {axis: [] for axis in AXES}
    try:
        for stick in sticks:
            for sign in (1, -1):  # there and back: it ends near where it began
                s = sign * stick
                samples["horizontal"].append(
                    (s, await _hold(vehicle, (0, s, 0, 0), "horizontal", hold_s))
                )
                samples["vertical"].append(
                    (s, await _hold(vehicle, (0, 0, s, 0), "vertical", hold_s))
                )
                # Yaw stops at 60: beyond, the turn rate saturates (the emulator's body at
                # 1.5 rad/s; the drone near 100 deg/s) and the point would bend the line.
                turn = sign * min(stick, YAW_MAX_STICK)
                samples["yaw"].append((turn, await _hold(vehicle, (0, 0, 0, turn), "yaw", hold_s)))
                await vehicle.send_velocity(VelocityCommand.hover(0.0))
                await asyncio.sleep(0.5)
    finally:
        await vehicle.land()
    return {
        "horizontal": fit_axis(samples["horizontal"], 0.03),
        "vertical": fit_axis(samples["vertical"], 0.03),
        "yaw": fit_axis(samples["yaw"], math.radians(2.0)),
    }


def profile_snippet(fits: dict[str, AxisFit]) -> str:
    dead = max(f.dead_band for f in fits.values())
    return (
        "vehicle:\n  calibration:\n"
        f"    rc_per_m_s: {fits['horizontal'].gain}\n"
        f"    rc_per_m_s_vertical: {fits['vertical'].gain}\n"
        f"    rc_per_rad_s: {fits['yaw'].gain}\n"
        f"    dead_band: {dead}\n"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="vlfly tello calibrate", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--host", default="192.168.10.1")
    parser.add_argument("--command-port", type=int, default=8889)
    parser.add_argument("--state-port", type=int, default=8890)
    parser.add_argument("--hold", type=float, default=2.0, help="seconds per stick value")
    args = parser.parse_args(argv)

    async def run() -> dict[str, AxisFit]:
        async with TelloVehicle(args.host, command_port=args.command_port,
                                state_port=args.state_port) as vehicle:  # fmt: skip
            return await calibrate(vehicle, args.hold)

    fits = asyncio.run(run())
    for axis, fit in fits.items():
        unit = "rad/s" if axis == "yaw" else "m/s"
        print(f"{axis:>10}: {fit.gain} rc per {unit}, dead band {fit.dead_band}, "
              f"rms error {fit.residual} {unit}")  # fmt: skip
    print("\nfor the mission profile:\n" + profile_snippet(fits))
    return 0
