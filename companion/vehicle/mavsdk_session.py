"""MAVSDK's side of the MAVSDK backend: the server, the autopilot's `System`, its plugins, and
one blocking call at a time in a worker thread (MAVSDK's calls wait for the autopilot's ACK)."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable
from typing import Any

from companion.errors import LinkLostError, VehicleRejected, VlflyError

log = logging.getLogger(__name__)


class MavsdkRejected(VehicleRejected):
    """MAVSDK said no (an ActionResult / OffboardResult other than SUCCESS)."""

    def __init__(self, what: str, error: Exception) -> None:
        super().__init__(what, str(error), message=f"MAVSDK {what} failed: {error}")


def import_mavsdk() -> Any:
    """The `mavsdk` package, or a VlflyError saying how to install it."""
    try:
        import mavsdk
    except ImportError as error:  # pragma: no cover - the extra is installed in CI
        raise VlflyError(
            "vehicle type 'mavsdk' needs the mavsdk package: pip install 'vlfly-companion[mavsdk]'"
        ) from error
    return mavsdk


class MavsdkSession:
    """A MAVSDK server connected to one autopilot at `url`; counts into `counts`."""

    def __init__(self, url: str, counts: dict[str, int]) -> None:
        self.url = url
        self.sdk: Any = None
        self.system: Any = None
        self.plugins: dict[str, Any] = {}
        self._counts = counts

    async def open(self, timeout_s: float) -> None:
        """Start the server, wait for the first autopilot and open the plugins the backend uses;
        LinkLostError when none is heard in `timeout_s`."""
        mavsdk = import_mavsdk()
        config = mavsdk.Configuration.create_with_component_type(
            mavsdk.ComponentType.COMPANION_COMPUTER
        )
        self.sdk = mavsdk.Mavsdk(config)
        result = self.sdk.add_any_connection(self.url)
        if result != mavsdk.ConnectionResult.SUCCESS:
            raise LinkLostError(f"MAVSDK cannot open {self.url!r}: {result}")
        system = await asyncio.to_thread(self.sdk.first_autopilot, timeout_s)
        if system is None:
            raise LinkLostError(
                f"no autopilot heard on {self.url} within {timeout_s:.0f} s (MAVSDK); is PX4 "
                "sending to this port?"
            )
        self.system = system
        self._open_plugins()

    def _open_plugins(self) -> None:
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.offboard import Offboard
        from mavsdk.plugins.param import Param
        from mavsdk.plugins.server_utility import ServerUtility
        from mavsdk.plugins.telemetry import Telemetry as MavsdkTelemetry

        system = self.system
        self.plugins = {
            "telemetry": MavsdkTelemetry(system),
            "action": Action(system),
            "offboard": Offboard(system),
            "param": Param(system),
            "server_utility": ServerUtility(system),
        }

    async def close(self) -> None:
        """Destroy the plugins and the server; idempotent."""
        plugins, self.plugins = self.plugins, {}
        for plugin in plugins.values():
            with contextlib.suppress(Exception):
                plugin.destroy()
        if self.sdk is not None:
            sdk, self.sdk = self.sdk, None
            await asyncio.to_thread(sdk.destroy)
        self.system = None

    async def read_float_params(self, names: list[str]) -> dict[str, float]:
        """The float parameters that could be read, by name (the others are logged)."""
        param = self.plugins["param"]
        values: dict[str, float] = {}
        for name in names:
            try:
                values[name] = float(await asyncio.to_thread(param.get_param_float, name))
            except Exception as error:  # ParamError: not answered or no such parameter
                log.warning("MAVSDK could not read %s (%s): using the default", name, error)
        return values

    async def call(self, what: str, fn: Callable[..., Any], *args: Any) -> Any:
        """One blocking MAVSDK call in a thread; its failure as MavsdkRejected."""
        self._counts["commands_sent"] += 1
        try:
            result = await asyncio.to_thread(fn, *args)
        except VlflyError:
            raise
        except Exception as error:  # ActionError, OffboardError: MAVSDK's result codes
            self._counts["commands_rejected"] += 1
            raise MavsdkRejected(what, error) from None
        self._counts["commands_acked"] += 1
        return result
