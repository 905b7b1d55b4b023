"""Run franky-sim (a libfranka-protocol FR3 simulator) as a separate process on loopback.

franky-sim binds its TCP servers (robot 1337, gripper 1338) to the address given with
``--hostname``; each server gets its own loopback address (127.x.y.z) so concurrent test runs
do not collide. franky-sim 1.0.4 binds its per-client UDP socket to ``0.0.0.0``; with
``loopback_only`` (the default) the process is started through a two-line shim that maps such
binds to the server's loopback address, so nothing listens beyond loopback. The shim then runs
franky-sim's own ``main()``, i.e. exactly::

    franky-sim --simulator mujoco --hostname 127.x.y.z

(``--simulator mujoco`` is needed: franky-sim 1.0.4's ``auto`` fails when genesis is missing.)
Without ``--render`` MuJoCo runs headless; no display is needed.

The process gets its own session (``start_new_session=True``) and is stopped by its process id:
SIGTERM, then SIGKILL. Readiness: the banner franky-sim prints just before its loop starts
("Press Ctrl+C"), then a TCP connection that the loop itself accepts and closes (see
:func:`loop_serving`). A bare connect is not enough: the port listens (backlog 1) before the
loop accepts anything, and early connections overflow that backlog (libfranka then fails with
"Connection timeout").
"""

from __future__ import annotations

import contextlib
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from hal.interface import RobotSpec

ROBOT_PORT = 1337
GRIPPER_PORT = 1338
#: printed by franky-sim's main() right before its server loop runs.
READY_BANNER = "Press Ctrl+C"

#: FR3 joint names and limits (franky-sim simulates an FR3, not a Panda); positions and
#: velocities as in franky-sim's fr3.urdf, acceleration and jerk from Franka's FR3 datasheet.
FR3_JOINTS = tuple(f"fr3_joint{i}" for i in range(1, 8))
FR3_Q_MIN = (-2.9007, -1.8361, -2.9007, -3.077, -2.8763, 0.4398, -3.0508)
FR3_Q_MAX = (2.9007, 1.8361, 2.9007, -0.1169, 2.8763, 4.6216, 3.0508)
FR3_DQ_MAX = (2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26)
FR3_DDQ_MAX = (10.0,) * 7
FR3_DDDQ_MAX = (5000.0,) * 7
#: franky-sim's start configuration (franky_sim.constants.DEFAULT_INITIAL_JOINT_POS).
FR3_Q_START = (0.0, 0.0, 0.0, -1.57, 0.0, 1.57, 0.785)

_SHIM = """\
import socket, sys
_host = sys.argv[sys.argv.index("--hostname") + 1]
_bind = socket.socket.bind
def _loopback_bind(self, address):
    if isinstance(address, tuple) and address and address[0] in ("0.0.0.0", ""):
        address = (_host, *address[1:])
    return _bind(self, address)
socket.socket.bind = _loopback_bind
sys.argv[0] = "franky-sim"
from franky_sim.run_server import main
main()
"""


def franky_sim_available() -> bool:
    """True if franky-sim and MuJoCo can be imported by this interpreter."""
    try:
        import franky_sim.mujoco_simulator  # noqa: F401
    except Exception:
        return False
    return True


def _bindable(ip: str) -> bool:
    for port in (ROBOT_PORT, GRIPPER_PORT):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind((ip, port))
            except OSError:
                return False
    return True


def free_loopback_ip(rng: random.Random | None = None) -> str:
    """A random 127.x.y.z address whose ports 1337 and 1338 are free (never 127.0.0.1)."""
    rng = rng or random.Random()
    for _ in range(200):
        ip = f"127.{rng.randint(100, 254)}.{rng.randint(0, 255)}.{rng.randint(1, 254)}"
        if _bindable(ip):
            return ip
    raise RuntimeError("no free loopback address for franky-sim")


def unused_loopback_ip() -> str:
    """A loopback address where nothing listens on 1337 (for connection-refused tests)."""
    return free_loopback_ip()


def tcp_ready(ip: str, port: int = ROBOT_PORT, timeout: float = 0.2) -> bool:
    """True if a TCP connect to ``ip:port`` succeeds."""
    try:
        with socket.create_connection((ip, port), timeout=timeout):
            return True
    except OSError:
        return False


def loop_serving(ip: str, port: int = ROBOT_PORT, timeout: float = 2.0) -> bool:
    """True once franky-sim's loop serves connections, not just its port listens.

    Connects, half-closes and waits for the server to close its side, which franky-sim does
    when its loop accepts the connection and reads the end of stream.
    """
    try:
        with socket.create_connection((ip, port), timeout=timeout) as s:
            s.shutdown(socket.SHUT_WR)
            return s.recv(1) == b""
    except OSError:
        return False


class FrankySim:
    """One franky-sim process on a loopback address; start/kill/restart keep the address.

    Args:
        ip: loopback address to serve on (None picks a free 127.x.y.z).
        loopback_only: start through the shim that keeps the UDP socket on loopback too.
        start_timeout: longest wait (s) for the TCP port to accept connections.
    """

    def __init__(
        self, ip: str | None = None, loopback_only: bool = True, start_timeout: float = 30.0
    ) -> None:
        self.ip = ip or free_loopback_ip()
        if not self.ip.startswith("127."):
            raise ValueError(f"franky-sim must run on loopback, got {self.ip}")
        self.loopback_only = loopback_only
        self.start_timeout = start_timeout
        self.proc: subprocess.Popen[bytes] | None = None
        self._log_dir = Path(tempfile.mkdtemp(prefix="franky-sim-"))
        self._log: Path | None = None
        self.starts = 0

    @property
    def pid(self) -> int | None:
        """Process id of the running simulator, None when stopped."""
        return None if self.proc is None else self.proc.pid

    def command(self) -> list[str]:
        """The command line that starts the simulator."""
        args = ["--simulator", "mujoco", "--hostname", self.ip]
        if self.loopback_only:
            return [sys.executable, "-c", _SHIM, *args]
        exe = shutil.which("franky-sim") or str(Path(sys.executable).with_name("franky-sim"))
        return [exe, *args]

    def start(self) -> None:
        """Start the process and wait until its TCP port accepts connections."""
        if self.proc is not None:
            raise RuntimeError("franky-sim already running")
        self.starts += 1
        self._log = self._log_dir / f"run{self.starts}.log"
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env.pop("DISPLAY", None)  # headless
        with open(self._log, "wb") as log:
            self.proc = subprocess.Popen(
                self.command(),
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                env=env,
                start_new_session=True,
            )
        deadline = time.monotonic() + self.start_timeout
        while READY_BANNER not in self.log_text() or not loop_serving(self.ip):
            if self.proc.poll() is not None:
                out = self.log_text()
                self.proc = None
                raise RuntimeError(f"franky-sim exited at start:\n{out}")
            if time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"franky-sim not ready after {self.start_timeout} s")
            time.sleep(0.05)

    def log_text(self) -> str:
        """The current run's output (stdout and stderr)."""
        if self._log is None or not self._log.exists():
            return ""
        return self._log.read_text(errors="replace")

    def _signal(self, sig: signal.Signals) -> None:
        proc = self.proc
        if proc is None or proc.poll() is not None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)  # its own session: the group id is its pid

    def kill(self) -> None:
        """SIGKILL the simulator (a crash, as seen from the client) and reap it."""
        proc = self.proc
        if proc is None:
            return
        self._signal(signal.SIGKILL)
        proc.wait(timeout=10)
        self.proc = None

    def stop(self, timeout: float = 5.0) -> None:
        """SIGTERM, then SIGKILL after ``timeout`` (s); reaps the process. Idempotent."""
        proc = self.proc
        if proc is None:
            return
        self._signal(signal.SIGTERM)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self._signal(signal.SIGKILL)
            proc.wait(timeout=10)
        self.proc = None

    def restart(self) -> None:
        """Start again on the same address (after ``kill`` or ``stop``)."""
        self.stop()
        self.start()

    def close(self) -> None:
        """Stop the process and remove its logs."""
        self.stop()
        shutil.rmtree(self._log_dir, ignore_errors=True)


@contextlib.contextmanager
def franky_sim_server(
    ip: str | None = None, loopback_only: bool = True, start_timeout: float = 30.0
) -> Iterator[FrankySim]:
    """Start franky-sim on loopback, yield it, always stop it by its pid afterwards."""
    sim = FrankySim(ip, loopback_only=loopback_only, start_timeout=start_timeout)
    try:
        sim.start()
        yield sim
    finally:
        sim.close()


def fr3_spec(period: float = 0.001) -> RobotSpec:
    """The HAL's description of franky-sim's FR3 (no URDF: the robot itself has the model)."""
    return RobotSpec(
        name="fr3",
        urdf="",
        joints=FR3_JOINTS,
        q_min=FR3_Q_MIN,
        q_max=FR3_Q_MAX,
        dq_max=FR3_DQ_MAX,
        ddq_max=FR3_DDQ_MAX,
        dddq_max=FR3_DDDQ_MAX,
        q_home=FR3_Q_START,
        period=period,
    )
