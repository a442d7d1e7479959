"""A kairos world in Python: a plant that lives outside kairos (a MuJoCo model, a rig's driver,
a simulator you trust) serving the actuator of a run over the world protocol.

    import kairos_world

    class Pendulum:
        n, m = 2, 1
        def reset(self):
            self.x = [0.3, 0.0]
            return self.x
        def step(self, u, dt):          # u: the first m entries of the held input
            ...                         # advance self.x by dt under u
            return self.x

    kairos_world.serve("lab", Pendulum(), root=None)   # until the actuator says the run is over

The protocol is link/src/world.rs's (the Rust side of the same thing; the actuator's side is
actuator/src/world.rs, the sequence docs/world.md). The actuator publishes a `WorldInput` on
`kairos/world/input`: "advance to step `to_step`, holding `u`, with steps of `dt`". The world
steps once per step of the run, publishing a `WorldState` on `kairos/world/state` after each
(and notifying `kairos/world/state/event`); an input that asks for no step (`to_step` at or
before the world's step) gets one answer, the current state. The actuator's first input,
seq 0 with to_step 0, is its hello: the answer is the reset state at step 0. An input with
`flags & WORLD_END` says the run is over, and the world leaves.

Nothing of kairos is imported: the payloads are mirrored with ctypes, byte for byte as
link/src/payload.rs lays them out (link/tests/layout.rs reads this file's `_fields_` and type
names against the Rust ones). The transport is the upstream binding, `pip install
iceoryx2==0.10.0 numpy`, the wire version kairos is built on. The run's scope (the iceoryx2
prefix `kairos_<run id>.` and root `<root>/kairos-<6 hex>/`) and its helpers come from
kairos_tap.py, next to this file.

The world is one per run: it holds an exclusive flock on `<run dir>/kairos_<id>.world.lock`
for its lifetime (link/src/membership.rs, `claim_file`), with {"pid", "config": {"n", "m"}} in
it. A second world of the same run is refused (exit 2, one line on stderr).

It leaves (exit 0) when the actuator says the run is over, when the actuator was there and no
input came for `idle_s` (30 s), or on SIGTERM / SIGINT. It waits on the input service's event listener (no
polling): the actuator notifies it after each input.
"""

from __future__ import annotations

import argparse
import ctypes
import fcntl
import json
import math
import os
import signal
import stat
import sys
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterator, Optional, Sequence

import numpy as np

# The run's scope, shared with the tap (one definition of the id check, the run directory's
# name and the default root; the payload bounds are link/tests/layout.rs-checked there).
from kairos_tap import MAX_M, MAX_N, MAX_RUN_ID, QUEUE_DEPTH, ROLES, TapError, check_run_id, default_root, run_dir_name

# link/src/lib.rs, `names`; each data service has its event service `<name>/event`.
WORLD_INPUT = "kairos/world/input"
WORLD_STATE = "kairos/world/state"

# link/src/payload.rs: WorldInput::flags bit 0, the run is over; bit 1, realtime: the world
# paces itself (step k at due_ns + (k - to_step) * dt / speed), holding u until the next input,
# and holds still after WORLD_FREE_HOLD_S without one (the actuator re-sends it every 0.1 s).
WORLD_END = 1
WORLD_FREE = 2
WORLD_FREE_HOLD_S = 0.5

# link/src/world.rs: the role name a world claims (one per run), and its input wait.
WORLD = "world"
WAIT_S = 0.1


class WorldInput(ctypes.Structure):
    """actuator -> world: advance to `to_step` under `u` (link/src/payload.rs, `WorldInput`)."""

    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("to_step", ctypes.c_uint64),
        ("dt", ctypes.c_double),
        ("u", ctypes.c_double * MAX_M),
        ("m", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("t_pub_ns", ctypes.c_uint64),
        ("speed", ctypes.c_double),
        ("due_ns", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        return "kairos.world_input.v2"


class WorldState(ctypes.Structure):
    """world -> actuator: the state after a step, or the answer to an input that asks for no
    step (link/src/payload.rs, `WorldState`)."""

    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("inputs_read", ctypes.c_uint64),
        ("input_seq", ctypes.c_uint64),
        ("step", ctypes.c_uint64),
        ("x", ctypes.c_double * MAX_N),
        ("n", ctypes.c_uint32),
        ("m", ctypes.c_uint32),
        ("dt", ctypes.c_double),
        ("applied_ns", ctypes.c_uint64),
        ("t_pub_ns", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        return "kairos.world_state.v1"


class WorldError(Exception):
    """The world cannot join the run: a bad id, root or dimension, or the run has a world."""


class WorldTaken(WorldError):
    """The run's world is already running (another live process holds its claim)."""


def now_ns() -> int:
    """CLOCK_MONOTONIC, ns: the clock of every stamp on the wire (link/src/clock.rs)."""
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


@dataclass(frozen=True)
class Input:
    """One input as the world took it: the wire's fields, `u` cut to its first `m`, and when
    the world took it (`applied_ns`, CLOCK_MONOTONIC ns: the states answering it carry it)."""

    seq: int
    to_step: int
    dt: float
    u: np.ndarray
    m: int
    flags: int
    t_pub_ns: int
    applied_ns: int
    speed: float = 1.0
    due_ns: int = 0

    @property
    def end(self) -> bool:
        """The run is over (flags bit 0, WORLD_END)."""
        return bool(self.flags & WORLD_END)

    @property
    def free(self) -> bool:
        """Realtime: pace yourself under this input (flags bit 1, WORLD_FREE)."""
        return bool(self.flags & WORLD_FREE)

    def due_of(self, step: int) -> int:
        """WORLD_FREE: the CLOCK_MONOTONIC ns at which `step` is due."""
        span = (step - self.to_step) * self.dt / max(self.speed, 1e-9) * 1e9
        return max(0, int(self.due_ns + span))


@dataclass(frozen=True)
class Served:
    """How a world's service ended (link/src/world.rs, `Served`), and why: "end" (the actuator
    said so), "idle" (no input for idle_s), "signal"."""

    inputs_read: int
    states_published: int
    ended: bool
    reason: str


# -- the run's directory and the claim (link/src/root.rs, scope.rs, membership.rs) -----------


def _check_root_path(root: Path) -> None:
    """link/src/scope.rs `check_root_path`: absolute, printable ASCII without " < > | ? * \\."""
    s = str(root)
    if not root.is_absolute():
        raise WorldError(f"--root: '{s.rstrip('/')}' must be an absolute path")
    for c in s:
        if not (c == " " or 0x21 <= ord(c) <= 0x7E) or c in '"<>|?*\\':
            raise WorldError(f"--root: {s!r} has the character {c!r}: a root path is printable ASCII without \" < > | ? * \\")


def _check_socket_room(root: Path, run_id: str) -> None:
    """link/src/scope.rs `check_socket_room`: iceoryx2's event sockets must fit 107 bytes."""
    root_s = str(root).rstrip("/")
    prefix_len = len("kairos_") + len(run_id) + 1
    dir_len = len(root_s) + 1 + len(run_dir_name(run_id)) + 1
    if dir_len + prefix_len + 37 > 107:
        room = 107 - 37 - 8 - len(run_dir_name(run_id)) - 2
        raise WorldError(
            f"--root: '{root_s}' is too long for run id '{run_id}': the two together must stay within {room} bytes (Unix socket paths)"
        )


def prepare_run_dir(root: Path, run_id: str) -> Path:
    """link/src/root.rs `prepare`: check (or create, 0700) the root, create the run's directory
    in it (0700), refuse one that is not this user's, and probe that files can be written."""
    bare = Path(str(root).rstrip("/") or "/")
    try:
        st = os.lstat(bare)
    except FileNotFoundError:
        try:
            os.makedirs(bare, mode=0o700, exist_ok=True)
        except OSError as e:
            raise WorldError(f"--root: cannot create '{root}': {e.strerror}") from None
    except OSError as e:
        raise WorldError(f"--root: cannot use '{root}': {e.strerror}") from None
    else:
        if stat.S_ISLNK(st.st_mode):
            raise WorldError(f"--root: '{root}' is a symbolic link (give the directory itself)")
        if not stat.S_ISDIR(st.st_mode):
            raise WorldError(f"--root: '{root}' is not a directory")
        if st.st_uid != os.geteuid() and st.st_mode & 0o022:
            raise WorldError(
                f"--root: '{root}' is owned by another user (uid {st.st_uid}) and writable by others: pick a directory of your own"
            )
    d = bare / run_dir_name(run_id)
    try:
        os.mkdir(d, 0o700)
    except FileExistsError:
        st = os.lstat(d)
        if stat.S_ISLNK(st.st_mode) or not stat.S_ISDIR(st.st_mode) or st.st_uid != os.geteuid():
            raise WorldError(f"--root: '{d}' exists and is not a directory of this user's: kairos will not use it") from None
    except OSError as e:
        raise WorldError(f"--root: cannot create a directory in '{root}': {e.strerror}") from None
    probe = d / f".kairos-probe-{os.getpid()}"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        try:
            os.rmdir(d)
        except OSError:
            pass
        raise WorldError(f"--root: cannot write in '{root}': {e.strerror}") from None
    return d


def _try_flock(fd: int, op: int) -> bool:
    try:
        fcntl.flock(fd, op | fcntl.LOCK_NB)
        return True
    except OSError:
        return False


def _names(path: Path, fd: int) -> bool:
    """Whether `path` still names the file `fd` has open (membership.rs `names`): a holder
    unlinks its claim with the lock held, and a lock on the unlinked file excludes nobody."""
    try:
        a, b = os.fstat(fd), os.lstat(path)
    except OSError:
        return False
    return (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino)


def _holder(path: Path) -> str:
    """'pid P' of a claim's holder, waiting up to 1 s for a holder that is writing it."""
    t0 = time.monotonic()
    while True:
        try:
            v = json.loads(path.read_text())
            pid = v.get("pid") if isinstance(v, dict) else None
            return f"pid {pid}" if isinstance(pid, int) else "another process"
        except FileNotFoundError:
            return "another process"
        except (OSError, ValueError):
            pass
        if time.monotonic() - t0 > 1.0:
            return "another process"
        time.sleep(0.005)


def claim(path: Path, what: str, config: dict) -> int:
    """membership.rs `claim_file`: the exclusive flock on `path` (created 0600), retried for
    50 ms (peers probe claims with a brief shared lock), with {"pid", "config"} written in it.
    Returns the descriptor (the claim lasts while it is open, or the process lives)."""
    t0 = time.monotonic()
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600)
        except OSError as e:
            raise WorldError(f"--root: cannot create '{path}': {e.strerror}") from None
        while not _try_flock(fd, fcntl.LOCK_EX) and time.monotonic() - t0 < 0.05:
            time.sleep(0.001)
        if not _try_flock(fd, fcntl.LOCK_EX):
            os.close(fd)
            raise WorldTaken(f"{what} is already running ({_holder(path)}); one per run")
        if _names(path, fd):
            break
        os.close(fd)  # the file its last holder unlinked as we waited
    body = json.dumps({"pid": os.getpid(), "config": config}, separators=(",", ":"), sort_keys=True)
    os.ftruncate(fd, 0)
    os.lseek(fd, 0, os.SEEK_SET)
    os.write(fd, body.encode())
    return fd


def _held_by_other(path: Path) -> bool:
    """Whether a live process holds the claim `path` (a brief shared-lock probe)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError:
        return False
    try:
        if _try_flock(fd, fcntl.LOCK_SH):
            fcntl.flock(fd, fcntl.LOCK_UN)
            return False
        return True
    finally:
        os.close(fd)


def _fleet_base(run_id: str) -> Optional[str]:
    """membership.rs `fleet_base`: the fleet id of one of its loops' runs (<id>-s<i>, <id>-p<i>)."""
    base, sep, tail = run_id.rpartition("-")
    if not sep or tail[:1] not in ("s", "p") or not tail[1:].isdigit() or not tail[1:].isascii():
        return None
    return base


def leave_last(run_dir: Path, run_id: str) -> bool:
    """membership.rs `RunScope::leave_last`, after this process dropped its claim: the last
    process to leave the run (no role's claim held any more) removes the run's files in
    /dev/shm and its directory (scope.rs `cleanup`), and a killed demo's stale lock. Leavers
    take turns on `<prefix>leave.lock`. Returns whether this process cleaned up."""
    prefix = f"kairos_{run_id}."
    try:
        fd = os.open(run_dir / f"{prefix}leave.lock", os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)  # blocks until the other leaver is done
        if any(_held_by_other(run_dir / f"{prefix}{r}.lock") for r in ROLES):
            return False
        files = []
        try:
            files += [Path(e.path) for e in os.scandir("/dev/shm") if e.name.startswith(prefix)]
        except OSError:
            pass
        for dirpath, _dirs, names in os.walk(run_dir):
            files += [Path(dirpath) / f for f in names if f.startswith(prefix)]
        for f in files:
            try:
                f.unlink()
            except OSError:
                pass
        for dirpath, _dirs, _names in sorted(os.walk(run_dir), key=lambda w: -len(w[0])):
            try:
                os.rmdir(dirpath)  # only the empty ones go; the run's own last, never the root
            except OSError:
                pass
        _remove_stale_demo_lock(run_dir, run_id)
        return True
    finally:
        os.close(fd)


def _remove_stale_demo_lock(run_dir: Path, run_id: str) -> None:
    """membership.rs `remove_stale_demo_lock`: a killed demo's (or fleet's) lock on its id,
    `<root>/kairos_<id>.lock`, once nobody holds it."""
    import shutil

    base = None
    for suffix in ("-st", "-pe"):
        if run_id.endswith(suffix):
            base = run_id[: -len(suffix)]
    fleet = _fleet_base(run_id)
    base = base or fleet
    if base is None:
        return
    root = run_dir.parent
    path = root / f"kairos_{base}.lock"
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return
    try:
        if _try_flock(fd, fcntl.LOCK_EX) and _names(path, fd):
            if fleet is not None:
                for tag in ("s", "p"):
                    shutil.rmtree(root / f"kairos_{base}-{tag}.fleet", ignore_errors=True)
            try:
                path.unlink()
            except OSError:
                pass
    finally:
        os.close(fd)


# -- the port ----------------------------------------------------------------------------------


class World:
    """A world's ports in run `run_id` under `root` (the roles' --run-id, --root): the input
    subscriber and its event listener, the state publisher and its notifier, and the claim.

    `dt` is the world's own integration step, published in every state (0: it takes the run's;
    the actuator refuses a world whose dt is not the run's). Use it as a context manager, or
    call `close()`. SIGTERM and SIGINT end `inputs()` (when opened in the main thread).
    """

    def __init__(self, run_id: str, n: int, m: int, root: Optional[os.PathLike] = None, dt: float = 0.0):
        import iceoryx2 as iox2  # imported here: `--help` works without the binding

        self._iox2 = iox2
        self._claim_fd: Optional[int] = None
        self._node = None
        self._ports: list = []
        self._old_handlers: dict = {}
        self.stop_requested = False
        try:
            check_run_id(run_id)
        except TapError:
            raise WorldError(f"--run-id: '{run_id}' must be 1–{MAX_RUN_ID} characters of [A-Za-z0-9_-], not starting with '-'") from None
        if not (1 <= n <= MAX_N and 1 <= m <= MAX_M):
            raise WorldError(f"a world of {n} states and {m} inputs: kairos carries 1..={MAX_N} states and 1..={MAX_M} inputs")
        if not (math.isfinite(dt) and dt >= 0.0):
            raise WorldError(f"dt: the world's step must be finite and ≥ 0 (0: the run's), got {dt}")
        root = Path(root) if root is not None else default_root()
        _check_root_path(root)
        _check_socket_room(root, run_id)
        self.run_id, self.n, self.m, self.dt = run_id, int(n), int(m), float(dt)
        self.prefix = f"kairos_{run_id}."
        self.dir = prepare_run_dir(root, run_id)
        self._claim_fd = claim(
            self.dir / f"{self.prefix}{WORLD}.lock", f"the {WORLD} of run '{run_id}'", {"n": self.n, "m": self.m}
        )
        self.inputs_read = 0
        self.states_published = 0
        self.ended = False
        self.reason: Optional[str] = None
        try:
            self._open()
        except BaseException:
            self.close()
            raise
        self._catch_signals()

    def _open(self) -> None:
        iox2 = self._iox2
        iox2.set_log_level(iox2.LogLevel.Error)  # as the roles (link/src/scope.rs `node_of`)
        cfg = iox2.config.default()
        cfg.global_cfg.prefix = iox2.FileName.new(self.prefix)
        cfg.global_cfg.root_path = iox2.Path.new(str(self.dir) + "/")
        self._node = (
            iox2.NodeBuilder.new()
            .name(iox2.NodeName.new(WORLD))
            .config(cfg)
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )
        in_svc, in_ev = self._open_pubsub(WORLD_INPUT, WorldInput)
        st_svc, st_ev = self._open_pubsub(WORLD_STATE, WorldState)
        # link/src/world.rs `WorldPort::open`: Rx::open(input), then Tx::open(state).
        self._sub = in_svc.subscriber_builder().buffer_size(QUEUE_DEPTH).create()
        self._listener = in_ev.listener_builder().create()
        # A full subscriber queue is skipped, never waited on (link/src/channel.rs `Tx::open`).
        self._pub = st_svc.publisher_builder().backpressure_strategy(iox2.BackpressureStrategy.DiscardData).create()
        self._notifier = st_ev.notifier_builder().create()
        self._state_svc = st_svc
        self._ports = [self._pub, self._notifier, self._sub, self._listener]
        self._out = WorldState(n=self.n, m=self.m, dt=self.dt)
        self._services = [in_svc, in_ev, st_svc, st_ev]
        self._tighten_permissions()

    def _open_pubsub(self, name: str, t: type):
        """link/src/channel.rs `open_pubsub` with Qos::QUEUE, and its event service."""
        iox2 = self._iox2
        ps = (
            self._node.service_builder(iox2.ServiceName.new(name))
            .publish_subscribe(t)
            .enable_safe_overflow(False)
            .history_size(0)
            .subscriber_max_buffer_size(QUEUE_DEPTH)
            .max_publishers(2)
            .max_subscribers(4)
            .open_or_create()
        )
        ev = (
            self._node.service_builder(iox2.ServiceName.new(f"{name}/event"))
            .event()
            .max_notifiers(4)
            .max_listeners(4)
            .open_or_create()
        )
        return ps, ev

    def _tighten_permissions(self) -> None:
        """link/src/scope.rs `tighten_permissions`: the run's files in /dev/shm owner-only
        (iceoryx2 creates its management segment 0666)."""
        for d in (Path("/dev/shm"), self.dir):
            try:
                entries = list(os.scandir(d))
            except OSError:
                continue
            for e in entries:
                if not e.name.startswith(self.prefix):
                    continue
                try:
                    mode = e.stat(follow_symlinks=False).st_mode & 0o777
                    if mode & 0o077 and e.is_file(follow_symlinks=False):
                        os.chmod(e.path, mode & 0o700)
                except OSError:
                    pass

    def _catch_signals(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return

        def on_signal(signum, frame):
            self.stop_requested = True

        for s in (signal.SIGTERM, signal.SIGINT):
            self._old_handlers[s] = signal.signal(s, on_signal)

    # -- the protocol ------------------------------------------------------------------------

    def actuator_there(self) -> bool:
        """Whether an actuator subscribes to this world's states now."""
        return self._state_svc.dynamic_config.number_of_subscribers > 0

    def _receive(self) -> Optional[Input]:
        s = self._sub.receive()
        if s is None:
            return None
        try:
            w = WorldInput.from_buffer_copy(ctypes.string_at(s.payload_ptr, ctypes.sizeof(WorldInput)))
        finally:
            s.delete()
        self.inputs_read += 1
        m = min(int(w.m), MAX_M)
        return Input(
            seq=int(w.seq),
            to_step=int(w.to_step),
            dt=float(w.dt),
            u=np.array(w.u[:m], dtype=np.float64),
            m=m,
            flags=int(w.flags),
            t_pub_ns=int(w.t_pub_ns),
            applied_ns=now_ns(),
            speed=float(w.speed),
            due_ns=int(w.due_ns),
        )

    def next_input(self, timeout_s: float = WAIT_S) -> Optional[Input]:
        """The next input, waiting up to `timeout_s` on the input's event (None if none came,
        or a signal came). As link/src/world.rs `next_input`: what is queued first, then the
        coalesced notifications are consumed, then the queue again, then the wait."""
        i = self._receive()
        if i is not None:
            return i
        self._listener.try_wait()
        i = self._receive()
        if i is not None or self.stop_requested:
            return i
        try:
            self._listener.timed_wait(self._iox2.Duration.from_secs_f64(timeout_s))
        except Exception:
            # EINTR (a signal, SIGSTOP/SIGCONT): a spurious wake-up; the caller looks again.
            # Anything else would fail at once each time: pace it rather than spin.
            if not self.stop_requested:
                time.sleep(0.01)
        return self._receive()

    def inputs(self, idle_s: float = 30.0) -> Iterator[Input]:
        """Yield each input as it comes, until the run is over (an input with WORLD_END, not
        yielded), the actuator leaves (no input for `idle_s` once it was there), or
        SIGTERM/SIGINT. `reason` says which."""
        for inp in self.inputs_or_none(idle_s):
            if inp is not None:
                yield inp

    def inputs_or_none(self, idle_s: float = 30.0, wait=lambda: WAIT_S) -> Iterator[Optional[Input]]:
        """As `inputs`, but also yield None each time `wait()` seconds (called before every
        wait; 0: do not wait) passed without one: the loop of a world that paces itself."""
        quiet = time.monotonic()
        seen = False
        subs_since: Optional[float] = None
        while True:
            if self.stop_requested:
                self.reason = "signal"
                return
            w = wait()
            inp = self.next_input(w) if w > 0 else self._receive()
            now = time.monotonic()
            if inp is None:
                # Quiet: is the actuator there, did it leave (link/src/world.rs `serve`)?
                if self.actuator_there():
                    seen = True
                    if subs_since is None:
                        subs_since = now
                else:
                    # The actuator went (it died, or the run ended without the end input): the
                    # world stays for `idle_s`, so that a restarted actuator finds it where the
                    # dead one left it (actuator/src/world.rs `restore`), as the Rust world does.
                    subs_since = None
                if seen and now - quiet > idle_s:
                    self.reason = "idle"
                    return
                yield None
                continue
            quiet = now
            seen = True
            if subs_since is None and self.actuator_there():
                subs_since = now
            if inp.end:
                self.ended = True
                self.reason = "end"
                return
            yield inp

    def publish(self, inp: Input, step: int, x: Sequence[float]) -> int:
        """Publish the state `x` at `step`, after holding `inp` (its seq and applied_ns), then
        notify the actuator. Returns the state's seq. NaN and inf go out as they are (the
        actuator refuses them)."""
        xs = np.asarray(x, dtype=np.float64).ravel()
        if len(xs) != self.n:
            raise ValueError(f"the world's state has {len(xs)} entries, its n is {self.n}")
        s = self._out  # written whole each time: the fields below and x[:n] (the rest stay 0)
        s.seq = self.states_published
        s.inputs_read = self.inputs_read
        s.input_seq = inp.seq
        s.step = int(step)
        s.x[: self.n] = xs.tolist()
        s.applied_ns = inp.applied_ns
        sample = self._pub.loan_uninit()
        s.t_pub_ns = now_ns()
        sample = sample.write_payload(s)
        sample.send()
        self.states_published += 1
        self._notifier.notify()
        return s.seq

    def served(self) -> Served:
        return Served(self.inputs_read, self.states_published, self.ended, self.reason or "")

    def close(self) -> None:
        """Drop the ports, the node and the claim; restore the signal handlers. The last to
        leave the run (no role of it alive) removes the run's files, as a role does."""
        for s, h in self._old_handlers.items():
            try:
                signal.signal(s, h)
            except (ValueError, TypeError):
                pass
        self._old_handlers = {}
        if self.reason in ("idle", "left"):
            # The run may be gone under it (its supervisor removed the files): quiet.
            self._iox2.set_log_level(self._iox2.LogLevel.Fatal)
        for p in self._ports:
            try:
                p.delete()
            except Exception:
                pass
        self._ports = []
        self._services = []
        self._state_svc = self._sub = self._listener = self._pub = self._notifier = None
        self._node = None
        if self._claim_fd is not None:
            os.close(self._claim_fd)
            self._claim_fd = None
            # As link/src/world.rs `serve`: a world that leaves last removes the run's files.
            leave_last(self.dir, self.run_id)

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# -- serving a plant ---------------------------------------------------------------------------


def _state(x, n: Optional[int] = None) -> np.ndarray:
    xs = np.array(x, dtype=np.float64).ravel()
    if n is not None and len(xs) != n:
        raise ValueError(f"the world returned {len(xs)} states, its n is {n}")
    return xs


def serve_world(run_id: str, world, rate_hz: Optional[float] = None, root: Optional[os.PathLike] = None, idle_s: float = 30.0) -> Served:
    """`serve`, raising WorldError instead of leaving with exit 2."""
    if rate_hz is not None and not (math.isfinite(rate_hz) and rate_hz > 0):
        raise WorldError(f"rate_hz: must be finite and > 0, got {rate_hz}")
    if not math.isfinite(idle_s) or idle_s <= 0:
        raise WorldError(f"idle_s: must be finite and > 0, got {idle_s}")
    x = _state(world.reset(), getattr(world, "n", None))
    n = int(getattr(world, "n", len(x)))
    m = getattr(world, "m", None)
    if m is None:
        raise WorldError("the world has no attribute `m` (its input dimension)")
    dt = 1.0 / rate_hz if rate_hz is not None else 0.0
    with World(run_id, n, int(m), root=root, dt=dt) as port:
        step = 0
        free: Optional[Input] = None  # realtime: the input held, the world pacing itself
        last = time.monotonic()

        def wait() -> float:
            # Pacing itself: on the input's event up to a millisecond before the next step is
            # due, then slept to it precisely (below; an input meanwhile is read at the step).
            if free is None:
                return WAIT_S
            left = (free.due_of(step + 1) - now_ns()) / 1e9
            return min(WAIT_S, left - 0.001) if left > 0.002 else 0.0

        greeted = False  # it takes no step before it answered a hello (see link/src/world.rs)
        for inp in port.inputs_or_none(idle_s=idle_s, wait=wait):
            if inp is not None and not greeted and (inp.free or inp.to_step > step):
                continue  # an actuator that met a world before this one: its hello comes next
            if inp is None or inp.free:
                if inp is not None:
                    last = time.monotonic()
                    # The same u again (the actuator's keep-alive) keeps its first read's stamp.
                    same = free is not None and np.array_equal(free.u, inp.u)
                    free = replace(inp, applied_ns=free.applied_ns) if same else inp
                elif free is not None and time.monotonic() - last > WORLD_FREE_HOLD_S:
                    free = None  # the actuator went silent: hold still
                elif free is not None:
                    left = (free.due_of(step + 1) - now_ns()) / 1e9
                    if 0 < left <= 0.002:
                        time.sleep(left)
                # Every step that is due (a world that fell behind catches up at once).
                while free is not None and now_ns() >= free.due_of(step + 1):
                    x = _state(world.step(free.u, free.dt), n)
                    step += 1
                    port.publish(free, step, x)
                continue
            free = None
            last = time.monotonic()
            if inp.to_step <= step:
                port.publish(inp, step, x)
                greeted = True
                continue
            while step < inp.to_step:
                x = _state(world.step(inp.u, inp.dt), n)
                step += 1
                port.publish(inp, step, x)
        return port.served()


def serve(run_id: str, world, rate_hz: Optional[float] = None, root: Optional[os.PathLike] = None, idle_s: float = 30.0) -> Served:
    """Serve `world` to the actuator of run `run_id` under `root` (default the roles' default
    root) until the run is over, the actuator leaves, or SIGTERM/SIGINT.

    `world` has `reset() -> x0` (n floats), `step(u, dt) -> x` (u: a float64 array of the
    input's m entries, held for dt seconds; return the state after it) and `m` (inputs); `n` is
    taken from reset() when the world has none. `rate_hz`: the world's own physics rate; the
    states then carry dt = 1/rate_hz (the run's --dt must be that);
    each step still takes the dt the input asks for. A second world of the run, a bad id or
    root, or dimensions kairos does not carry: one line on stderr and exit 2."""
    try:
        return serve_world(run_id, world, rate_hz=rate_hz, root=root, idle_s=idle_s)
    except WorldError as e:
        print(f"kairos_world: {e}", file=sys.stderr)
        raise SystemExit(2) from None


def arg_parser(description: Optional[str] = None) -> argparse.ArgumentParser:
    """The flags a world takes from kairos: `--run-id ID --root ROOT` (a demo appends exactly
    these to the world's command). Add your own before parsing."""
    ap = argparse.ArgumentParser(description=description or "A kairos world: serves the actuator of a run.")
    ap.add_argument("--run-id", required=True, help=f"the run's id (1-{MAX_RUN_ID} of [A-Za-z0-9_-])")
    ap.add_argument("--root", default=None, help="the roles' --root (default /tmp/kairos-<uid>)")
    ap.add_argument("--idle", type=float, default=30.0, help="leave after this many s without input (default 30)")
    return ap


def main(make_world, argv: Optional[list] = None, parser: Optional[argparse.ArgumentParser] = None, rate_hz: Optional[float] = None) -> int:
    """Parse `--run-id ID --root ROOT` (and `--idle S`, and whatever `parser` adds), build the
    world with `make_world(args)` (or take `make_world` itself when it is a world already) and
    serve it. Returns the exit code: 0 when the service ended, 2 when the world was refused.

        if __name__ == "__main__":
            sys.exit(kairos_world.main(lambda args: Pendulum()))
    """
    args = (parser or arg_parser()).parse_args(argv)
    world = make_world if hasattr(make_world, "step") else make_world(args)
    try:
        serve_world(args.run_id, world, rate_hz=rate_hz, root=args.root, idle_s=args.idle)
    except WorldError as e:
        print(f"kairos_world: {e}", file=sys.stderr)
        return 2
    return 0
