"""A MAVSDK-Python ground station that drives the vehicle and reports what it saw.

Run as ``python mavsdk_client.py PORT``: it listens on UDP 127.0.0.1:PORT
for the vehicle, then goes through discovery, telemetry, stream rates,
parameters and arm / hold / disarm, printing one JSON object per step on
stdout (``{"step": name, ...}``; a failed step prints ``"error"`` and the
client exits 1). MAVSDK's native calls block in C, so the test runs this
in a subprocess under a timeout; MAVSDK's own log goes to stderr.
"""

from __future__ import annotations

import asyncio
import json
import sys
import time
from collections.abc import AsyncIterator, Callable, Coroutine
from typing import Any

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError, ActionResult
from mavsdk.asyncio.plugins.param import ParamAsync, ParamError
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

DISCOVERY_TIMEOUT_S = 30.0
UPDATE_TIMEOUT_S = 20.0
ARM_RETRY_S = 30.0
ARM_RETRY_PAUSE_S = 0.5
RATE_SAMPLES = 8
SLOW_ATTITUDE_HZ = 2.0
SET_SPD_P = 0.75
# Refusals that mean "not yet" while the pre-arm checks settle.
ARM_NOT_YET = {ActionResult.COMMAND_DENIED, ActionResult.FAILED, ActionResult.BUSY}


def report(step: str, **fields: Any) -> None:
    """One step's findings as a JSON line."""
    print(json.dumps({"step": step, **fields}), flush=True)


async def first_match(updates: AsyncIterator[Any], cond: Callable[[Any], bool] = lambda _: True,
                      timeout_s: float = UPDATE_TIMEOUT_S) -> Any:
    """The first update satisfying `cond` (TimeoutError after `timeout_s` wall seconds)."""
    async def scan() -> Any:
        async for update in updates:
            if cond(update):
                return update
        raise AssertionError("subscription ended")
    try:
        return await asyncio.wait_for(scan(), timeout_s)
    finally:
        await updates.aclose()


async def attitude_rate_hz(tel: TelemetryAsync, skip: int = 1) -> float:
    """ATTITUDE rate in updates per simulated second, from the vehicle's own timestamps."""
    updates = tel.subscribe_attitude_euler()
    stamps_us: list[int] = []
    try:
        async with asyncio.timeout(UPDATE_TIMEOUT_S):
            async for euler in updates:
                stamps_us.append(euler.timestamp_us)
                if len(stamps_us) == skip + RATE_SAMPLES:
                    break
    finally:
        await updates.aclose()
    stamps_us = stamps_us[skip:]
    return (len(stamps_us) - 1) / ((stamps_us[-1] - stamps_us[0]) * 1e-6)


async def arm_when_ready(action: ActionAsync) -> int:
    """arm(), retried while the vehicle refuses it; the number of attempts."""
    deadline = time.monotonic() + ARM_RETRY_S
    attempts = 0
    while True:
        attempts += 1
        try:
            await action.arm()
            return attempts
        except ActionError as e:
            if e.result not in ARM_NOT_YET or time.monotonic() > deadline:
                raise
        await asyncio.sleep(ARM_RETRY_PAUSE_S)


async def run(port: int) -> None:
    t0 = time.monotonic()
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await mavsdk.first_autopilot(timeout_s=DISCOVERY_TIMEOUT_S)
        if system is None:
            raise AssertionError(f"no autopilot within {DISCOVERY_TIMEOUT_S} s")
        report("discovered", sysid=await system.get_system_id(),
               autopilot=(await system.autopilot_type()).name, vehicle=(await system.vehicle_type()).name,
               wall_s=time.monotonic() - t0)

        tel, action, param = TelemetryAsync(system), ActionAsync(system), ParamAsync(system)
        att = await first_match(tel.subscribe_attitude_euler())
        pos = await first_match(tel.subscribe_position())
        bat = await first_match(tel.subscribe_battery())
        report("telemetry", roll_deg=att.roll_deg, pitch_deg=att.pitch_deg, yaw_deg=att.yaw_deg,
               lat_deg=pos.latitude_deg, lon_deg=pos.longitude_deg, alt_m=pos.absolute_altitude_m,
               rel_alt_m=pos.relative_altitude_m, voltage_v=bat.voltage_v,
               remaining_percent=bat.remaining_percent,
               in_air=await first_match(tel.subscribe_in_air()),
               landed_state=(await first_match(tel.subscribe_landed_state())).name,
               flight_mode=(await first_match(tel.subscribe_flight_mode())).name,
               armed=await first_match(tel.subscribe_armed()))

        default_hz = await attitude_rate_hz(tel)
        await tel.set_rate_attitude_euler(SLOW_ATTITUDE_HZ)
        await tel.set_rate_battery(1.0)
        await tel.set_rate_position(2.0)
        slow_hz = await attitude_rate_hz(tel)
        report("rates", default_attitude_hz=default_hz, slow_attitude_hz=slow_hz)

        wrong = {}
        for getter, name in (("get_param_float", "SR0_EXTRA1"), ("get_param_int", "GRND_SPD_P")):
            try:
                await getattr(param, getter)(name)
                wrong[f"{getter}:{name}"] = "SUCCESS"
            except ParamError as e:
                wrong[f"{getter}:{name}"] = e.result.name
        sr0_extra1 = await param.get_param_int("SR0_EXTRA1")
        spd_p_before = await param.get_param_float("GRND_SPD_P")
        await param.set_param_float("GRND_SPD_P", SET_SPD_P)
        report("params", sr0_extra1=sr0_extra1, grnd_spd_p=spd_p_before,
               grnd_spd_p_after=await param.get_param_float("GRND_SPD_P"), wrong_getter=wrong)

        health = await first_match(tel.subscribe_health(), lambda h: h.is_armable, timeout_s=ARM_RETRY_S)
        attempts = await arm_when_ready(action)
        # hold() sends the armed flag in its base mode once MAVSDK has seen the vehicle armed.
        await first_match(tel.subscribe_armed(), lambda armed: armed)
        report("armed", attempts=attempts, is_armable=health.is_armable, wall_s=time.monotonic() - t0)

        await action.hold()
        mode = await first_match(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD)
        report("hold", flight_mode=mode.name)

        await action.disarm()
        await first_match(tel.subscribe_armed(), lambda armed: not armed)
        report("disarmed", wall_s=time.monotonic() - t0)
        tel.destroy()
        action.destroy()
        param.destroy()


def run_client(client: Coroutine[Any, Any, None]) -> int:
    """Run one client to its end: "done", or "error" naming what failed; the exit code."""
    try:
        asyncio.run(client)
    except Exception as e:  # the report names the step that failed
        report("error", error=f"{type(e).__name__}: {e}")
        return 1
    report("done")
    return 0


def main() -> int:
    return run_client(run(int(sys.argv[1])))


if __name__ == "__main__":
    sys.exit(main())
