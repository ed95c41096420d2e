"""VLFly Companion: the onboard asyncio application (vehicles, cameras, control, missions)."""

__version__ = "0.1.0"
