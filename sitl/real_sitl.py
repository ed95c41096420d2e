"""Real autopilots as child processes: PX4 (SIH) and ArduCopter SITL from a `sitl-bin` folder.

The folder is not part of the project (`../shared/sitl-bin/` on the project's machines, a
user's own build elsewhere): it is found through VLFLY_REAL_SITL_DIR, else `../shared/sitl-bin`
next to the repository. Each autopilot runs in its own temporary working directory (params,
eeprom, logs) and is stopped with SIGTERM. Used by the `real_sitl` tests (which skip without
the folder) and by the real-time evaluation of the flight stacks.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ENV_VAR = "VLFLY_REAL_SITL_DIR"


def sitl_dir() -> Path | None:
    configured = os.environ.get(ENV_VAR)
    candidates = [Path(configured)] if configured else [REPO.parent / "shared" / "sitl-bin"]
    for path in candidates:
        if (path / "px4").is_dir() or (path / "arducopter").is_dir():
            return path
    return None


class RealSitlUnavailable(RuntimeError):
    """No folder with that autopilot's SITL binaries."""


def require(kind: str) -> Path:
    """The SITL folder holding `kind` ("px4" / "arducopter"); raises `RealSitlUnavailable`."""
    path = sitl_dir()
    if path is None or not (path / kind).is_dir():
        raise RealSitlUnavailable(
            f"no real {kind} SITL: set {ENV_VAR} to a folder like ../shared/sitl-bin"
        )
    return path


@dataclass
class RealAutopilot:
    proc: subprocess.Popen[bytes]
    log_path: Path
    workdir: Path

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def wait_for_log(self, text: str, timeout_s: float) -> float:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if text in self.log():
                return time.monotonic()
            if self.proc.poll() is not None:
                break
            time.sleep(0.1)
        raise RuntimeError(f"{text!r} never appeared:\n{self.log()[-3000:]}")

    def stop(self) -> None:
        # The autopilot's side of it (pytest captures it and shows it only for a failed test).
        print(f"--- {self.log_path.name}, last lines:\n{self.log()[-3000:]}")
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        # Then everything it started (its own session): a child still holding PX4's instance
        # lock made the next boot exit with "PX4 server already running for instance 7".
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, signal.SIGKILL)


def _px4_runtime(shared: Path, into: Path) -> Path:
    """PX4's bin folder with its module links as symlinks. In the shared folder the links
    `px4-<module>` arrived flattened into 3-byte files that say "px4", and PX4's start script
    then fails ("px4-param: Permission denied"); here each becomes a symlink to the binary."""
    source = shared / "px4" / "bin"
    bin_dir = into / "bin"
    bin_dir.mkdir(parents=True)
    for item in source.iterdir():
        link = bin_dir / item.name
        flattened = item.name.startswith("px4-") and item.stat().st_size <= 8
        if flattened and item.read_bytes().strip() == b"px4":
            link.symlink_to("px4")
        else:
            link.symlink_to(item.resolve())
    (into / "etc").symlink_to((shared / "px4" / "etc").resolve())
    return into


@contextlib.contextmanager
def px4_sih(instance: int = 7, settle_s: float = 5.0, **params: float) -> Iterator[RealAutopilot]:
    """Real PX4 SIH, instance `instance`: API link to UDP 14540+N, GCS link to UDP 14550."""
    shared = require("px4")
    with tempfile.TemporaryDirectory(prefix="vlfly-px4-") as tmp:
        runtime = _px4_runtime(shared, Path(tmp) / "runtime")
        workdir = Path(tmp) / "work"
        workdir.mkdir()
        env = dict(os.environ)
        env.update(PX4_SYS_AUTOSTART="10040", PX4_SIMULATOR="sihsim", PX4_SIM_MODEL="sihsim_quadx")
        env["PATH"] = f"{runtime / 'bin'}{os.pathsep}{env.get('PATH', '')}"
        for name, value in params.items():
            env[f"PX4_PARAM_{name}"] = str(value)
        log_path = Path(tmp) / "px4.log"
        with log_path.open("wb") as log:
            proc = subprocess.Popen(
                [str(runtime / "bin" / "px4"), "-d", "-i", str(instance), "-w", str(workdir),
                 str(runtime / "etc")],
                cwd=workdir, env=env, stdout=log, stderr=subprocess.STDOUT,
                start_new_session=True,
            )  # fmt: skip
            autopilot = RealAutopilot(proc, log_path, workdir)
            try:
                autopilot.wait_for_log("Ready for takeoff", 60)
                time.sleep(settle_s)  # local position drifts for a few seconds after "Ready"
                yield autopilot
            finally:
                autopilot.stop()


@contextlib.contextmanager
def arducopter(instance: int = 7, speedup: int = 4) -> Iterator[RealAutopilot]:
    """Real ArduCopter SITL: SERIAL0 on TCP 5760+10N, SERIAL1 on 5762+10N (one client each).
    `speedup` runs its simulation faster than real time (arming takes about 42 s of it)."""
    shared = require("arducopter")
    with tempfile.TemporaryDirectory(prefix="vlfly-apm-") as tmp:
        env = dict(os.environ, AP_WORKDIR=tmp, AP_SPEEDUP=str(speedup))
        log_path = Path(tmp) / "arducopter.log"
        with log_path.open("wb") as log:
            proc = subprocess.Popen(
                [str(shared / "arducopter-sitl"), str(instance)],
                env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
            )  # fmt: skip
            autopilot = RealAutopilot(proc, log_path, Path(tmp))
            try:
                _wait_tcp(5760 + 10 * instance, 20)
                yield autopilot
            finally:
                autopilot.stop()


def _wait_tcp(port: int, timeout_s: float) -> None:
    import socket

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    raise RuntimeError(f"nothing listens on TCP {port}")
