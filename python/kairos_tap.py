"""Tap a running kairos loop from Python: its samples (x_k at t_k) and commands (u_k, t_{k+1}),
as NumPy arrays, read zero-copy from the loop's own iceoryx2 services.

    import kairos_tap
    with kairos_tap.Tap("demo123-st", wait_s=10) as tap:   # the run id, as the roles got it
        for kind, rec in tap.follow():                      # until the run ends
            if kind == "sample":
                print(rec["seq"], rec["t_s"], rec["x"][: rec["n"]])
        x = tap.states()      # (N, n) float64: every x_k seen, in order
        u = tap.inputs()      # (N, m) float64: every u_k seen

It needs the upstream binding (`pip install iceoryx2==0.10.0 numpy`) — the same wire version as
the Rust crate kairos is built on. Nothing of kairos is imported: the payloads are mirrored
below with ctypes, byte for byte as `link/src/payload.rs` lays them out, and the test
`link/tests/layout.rs` pins those sizes and offsets (and reads this file's `_fields_`), so the
two cannot drift apart silently.

The tap is a passive extra subscriber, as `kairos watch` is (src/cmd/watch/mod.rs): it publishes
nothing, opens no event service, claims no role, and joins a service only when joining cannot
change what a role does (see `_may_join`). A tap that stops reading does not
hold the loop up (its publishers skip a full subscriber queue, link/src/channel.rs `Tx::open`):
after 256 messages of one service it misses messages, which the `seq` gaps show. `follow()` and
`poll()` read everything pending.
"""

from __future__ import annotations

import argparse
import ctypes
import fcntl
import os
import sys
import time
from pathlib import Path
from typing import Iterator, Optional

import numpy as np

# kairos_core::{MAX_N, MAX_M} (core/src/plant/mod.rs): the payloads' fixed array bounds.
MAX_N = 16
MAX_M = 4
# kairos_core::integrate::MAX_MOMENTS: ∫x (MAX_N) and ∫x_i x_j, i ≤ j (MAX_N(MAX_N+1)/2) of `irl`.
MAX_MOMENTS = MAX_N + MAX_N * (MAX_N + 1) // 2

# link/src/lib.rs, `names`.
SAMPLE = "kairos/sample"
COMMAND = "kairos/command"
SCHEDULE = "kairos/schedule"
PLANT = "kairos/plant"

ROLES = ("sensor", "controller", "actuator")

# link/src/scope.rs: MAX_RUN_ID; link/src/channel.rs: Qos::QUEUE's buffer.
MAX_RUN_ID = 24
QUEUE_DEPTH = 256


class Sample(ctypes.Structure):
    """sensor -> controller: the state x_k read at t_k (link/src/payload.rs, `Sample`)."""

    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("step", ctypes.c_uint64),
        ("t_s", ctypes.c_double),
        ("x", ctypes.c_double * MAX_N),
        ("n", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("t_wake_ns", ctypes.c_uint64),
        ("t_pub_ns", ctypes.c_uint64),
        ("cost", ctypes.c_double),
        ("moments", ctypes.c_double * MAX_MOMENTS),
    ]

    @staticmethod
    def type_name() -> str:
        return "kairos.sample.v3"


class Command(ctypes.Structure):
    """controller -> actuator: u_k and t_{k+1} (link/src/payload.rs, `Command`)."""

    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("step", ctypes.c_uint64),
        ("interval_steps", ctypes.c_uint64),
        ("next_t_s", ctypes.c_double),
        ("u", ctypes.c_double * MAX_M),
        ("m", ctypes.c_uint32),
        ("refusal", ctypes.c_uint32),
        ("t_sample_pub_ns", ctypes.c_uint64),
        ("t_pub_ns", ctypes.c_uint64),
        ("wait", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "kairos.command.v2"


class Schedule(ctypes.Structure):
    """controller -> sensor: t_{k+1} and u_k (link/src/payload.rs, `Schedule`)."""

    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("next_step", ctypes.c_uint64),
        ("next_t_s", ctypes.c_double),
        ("u", ctypes.c_double * MAX_M),
        ("m", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("t_pub_ns", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        return "kairos.schedule.v2"


class PlantState(ctypes.Structure):
    """actuator -> sensor, latest value: the plant (link/src/payload.rs, `PlantState`)."""

    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("step", ctypes.c_uint64),
        ("x", ctypes.c_double * MAX_N),
        ("n", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("cost", ctypes.c_double),
        ("epoch_ns", ctypes.c_uint64),
        ("t_pub_ns", ctypes.c_uint64),
        ("moments", ctypes.c_double * MAX_MOMENTS),
    ]

    @staticmethod
    def type_name() -> str:
        return "kairos.plant.v3"


def dtype_of(t: type) -> np.dtype:
    """The NumPy structured dtype with exactly the ctypes struct's offsets and size."""
    names, formats, offsets = [], [], []
    for name, ct in t._fields_:
        names.append(name)
        offsets.append(getattr(t, name).offset)
        if issubclass(ct, ctypes.Array):
            base = "<f8" if ct._type_ is ctypes.c_double else "<u8"
            formats.append((base, ct._length_))
        else:
            formats.append({ctypes.c_uint64: "<u8", ctypes.c_uint32: "<u4", ctypes.c_double: "<f8"}[ct])
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": ctypes.sizeof(t)})


SAMPLE_DTYPE = dtype_of(Sample)
COMMAND_DTYPE = dtype_of(Command)
SCHEDULE_DTYPE = dtype_of(Schedule)
PLANT_DTYPE = dtype_of(PlantState)
DTYPES = {SAMPLE: SAMPLE_DTYPE, COMMAND: COMMAND_DTYPE, SCHEDULE: SCHEDULE_DTYPE, PLANT: PLANT_DTYPE}


class TapError(Exception):
    """The run cannot be tapped (bad id or root, no such run, the binding refused)."""


def default_root() -> Path:
    """The roles' default root (src/options.rs, `default_root`): <tmp>/kairos-<uid>."""
    return Path(os.environ.get("TMPDIR", "/tmp")) / f"kairos-{os.geteuid()}"


def check_run_id(run_id: str) -> None:
    """As link/src/scope.rs `check_run_id`: 1-24 of [A-Za-z0-9_-], not starting with '-'."""
    ok = (
        0 < len(run_id) <= MAX_RUN_ID
        and not run_id.startswith("-")
        and all(c.isascii() and (c.isalnum() or c in "_-") for c in run_id)
    )
    if not ok:
        raise TapError(f"run id '{run_id}': 1-{MAX_RUN_ID} of [A-Za-z0-9_-], not starting with '-'")


def run_dir_name(run_id: str) -> str:
    """link/src/root.rs `dir_name`: kairos- and 6 hex digits of the id's FNV-1a hash."""
    h = 0xCBF29CE484222325
    for b in run_id.encode():
        h ^= b
        h = (h * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return f"kairos-{h & 0xFFFFFF:06x}"


def _held(path: Path) -> bool:
    """Whether a live process holds the lock file `path` (link/src/membership.rs claims)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    except OSError:
        return True
    finally:
        os.close(fd)


class Tap:
    """A passive view of the run `run_id` under `root` (the roles' --run-id and --root).

    Waits up to `wait_s` for the run to appear; raises TapError when it does not.
    """

    def __init__(self, run_id: str, root: Optional[os.PathLike] = None, wait_s: float = 5.0):
        import iceoryx2 as iox2  # imported here: `--help` works without the binding

        self._iox2 = iox2
        check_run_id(run_id)
        root = Path(root) if root is not None else default_root()
        if not root.is_absolute():
            raise TapError(f"root '{root}' must be an absolute path")
        self.run_id = run_id
        self.prefix = f"kairos_{run_id}."
        self.dir = root / run_dir_name(run_id)
        self._node = None
        self._ports: dict = {}
        self._joined: list = []
        self.samples_seen: list = []
        self.commands_seen: list = []
        self.schedules_seen: list = []
        self.plant_last: Optional[np.void] = None
        self._saw_roles = False
        deadline = time.monotonic() + wait_s
        while not self.live_roles():
            if time.monotonic() > deadline:
                raise TapError(f"no run '{run_id}' under {root} (waited {wait_s:g} s)")
            time.sleep(0.001)
        self._saw_roles = True
        iox2.set_log_level(iox2.LogLevel.Fatal)
        cfg = iox2.config.default()
        cfg.global_cfg.prefix = iox2.FileName.new(self.prefix)
        cfg.global_cfg.root_path = iox2.Path.new(str(self.dir) + "/")
        self._node = (
            iox2.NodeBuilder.new()
            .name(iox2.NodeName.new(f"tap{os.getpid()}"))
            .config(cfg)
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )
        self._join()

    # -- the run ----------------------------------------------------------------------------

    def live_roles(self) -> list:
        """The roles of the run whose process is alive (they hold their claim's lock)."""
        return [r for r in ROLES if _held(self.dir / f"{self.prefix}{r}.lock")]

    def ended(self) -> bool:
        """Whether the run is over: every role that was there has left."""
        return self._saw_roles and not self.live_roles()

    # -- joining ----------------------------------------------------------------------------

    @staticmethod
    def _may_join(name: str, subscribers: int) -> bool:
        """Whether subscribing to `name` now leaves every role's start-up unchanged.

        Each role waits until its services have their peers (sensor/src/driver.rs
        `connected`, controller and actuator `await_peers`) by counting subscribers, so an
        early subscriber can end a role's wait sooner. For `sample`, `command` and `schedule`
        that changes nothing: nothing is published on them before the sensor's first sample,
        and the sensor sends it only once the controller's schedule publisher (opened after
        its sample subscriber, controller/src/driver.rs `Ports::open`) and the actuator's plant
        publisher (opened after its command subscriber, actuator/src/driver.rs `Ports::open`)
        are there. So they are joined as soon as they exist, and the tap sees the first
        command too (joined once the actuator was in, it could miss it: the first sample goes
        within a millisecond of that). `plant` only once the sensor is on it: the actuator
        starts stepping its plant when it sees a plant subscriber.
        """
        return name != PLANT or subscribers >= 1

    def _join(self) -> None:
        """Subscribe to every service it may join now (call again until all are joined)."""
        iox2 = self._iox2
        for name, t in ((SAMPLE, Sample), (COMMAND, Command), (SCHEDULE, Schedule), (PLANT, PlantState)):
            if name in self._ports:
                continue
            try:
                svc = self._node.service_builder(iox2.ServiceName.new(name)).publish_subscribe(t).open()
            except Exception:
                continue  # not created yet
            if not self._may_join(name, svc.dynamic_config.number_of_subscribers):
                continue
            depth = 1 if name == PLANT else QUEUE_DEPTH
            try:
                sub = svc.subscriber_builder().buffer_size(depth).create()
            except Exception:
                continue  # the service's subscriber slots are full
            self._ports[name] = (svc, sub, dtype_of(t), ctypes.sizeof(t))
            self._joined.append(name)

    def joined(self) -> list:
        """The services it subscribed to."""
        return sorted(self._joined)

    # -- reading ----------------------------------------------------------------------------

    def _take(self, name: str) -> np.ndarray:
        """Every pending message of `name`, oldest first, copied out as a structured array."""
        if name not in self._ports:
            return np.empty(0, dtype=DTYPES[name])
        _, sub, dt, size = self._ports[name]
        rows = []
        while True:
            s = sub.receive()
            if s is None:
                break
            rows.append(ctypes.string_at(s.payload_ptr, size))
            s.delete()
        return np.frombuffer(b"".join(rows), dtype=dt)

    def poll(self) -> tuple:
        """(samples, commands) that came since the last call, as structured arrays (dtypes
        SAMPLE_DTYPE, COMMAND_DTYPE); also keeps them (see `states`, `inputs`)."""
        if len(self._ports) < 4:
            self._join()
        s, c = self._take(SAMPLE), self._take(COMMAND)
        self.samples_seen.extend(s)
        self.commands_seen.extend(c)
        self.schedules_seen.extend(self._take(SCHEDULE))
        p = self._take(PLANT)
        if len(p):
            self.plant_last = p[-1]
        return s, c

    def follow(self, period_s: float = 0.002, timeout_s: Optional[float] = None) -> Iterator[tuple]:
        """Yield ("sample", rec) and ("command", rec) as they come, until the run ends (or
        `timeout_s` passes). `rec` is a NumPy record: rec["x"][: rec["n"]] is x_k."""
        t0 = time.monotonic()
        while True:
            done = self.ended()  # looked at before the last read: nothing is left behind
            s, c = self.poll()
            for rec in s:
                yield "sample", rec
            for rec in c:
                yield "command", rec
            if done or (timeout_s is not None and time.monotonic() - t0 > timeout_s):
                return
            time.sleep(period_s)

    @property
    def first_seq(self) -> Optional[int]:
        """The k of the first sample this tap saw (None before any): above 0 when it joined a
        run in progress, and samples 0 … first_seq − 1 came before it."""
        return int(self.samples_seen[0]["seq"]) if self.samples_seen else None

    def missed(self) -> int:
        """Samples between the first and the last seen that it did not see (gaps in k): a tap
        that stopped reading while its queue was full (see "Passive" in python/README.md)."""
        if not self.samples_seen:
            return 0
        ks = {int(r["seq"]) for r in self.samples_seen}
        return max(ks) - min(ks) + 1 - len(ks)

    def states(self) -> np.ndarray:
        """Every x_k seen, (N, n)."""
        return _rows(self.samples_seen, "x", "n")

    def inputs(self) -> np.ndarray:
        """Every u_k seen, (N, m)."""
        return _rows(self.commands_seen, "u", "m")

    def close(self) -> None:
        """Drop the subscribers and the node (nothing of the run is removed)."""
        self._ports.clear()
        self._node = None

    def __enter__(self) -> "Tap":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _rows(recs: list, field: str, dim: str) -> np.ndarray:
    if not recs:
        return np.empty((0, 0))
    a = np.array(recs)
    return a[field][:, : int(a[dim].max())].copy()


def trajectory_hash(samples: np.ndarray, commands: np.ndarray) -> str:
    """FNV-1a over (step, x_k, u_k) of every sample the controller answered, as its
    `trajectory_hash` (core/src/hash.rs; controller/src/role.rs records each sample it
    answers): the bit patterns of the numbers, little endian. A sample no command answers was
    skipped by the controller (superseded by a newer one after a stall) and is not in its hash."""
    by_k = {int(c["seq"]): c for c in commands}
    h = 0xCBF29CE484222325
    for s in samples:
        c = by_k.get(int(s["seq"]))
        if c is None:
            continue
        words = [np.uint64(s["step"]).tobytes()]
        words.append(np.ascontiguousarray(s["x"][: int(s["n"])], dtype="<f8").tobytes())
        words.append(np.ascontiguousarray(c["u"][: int(c["m"])], dtype="<f8").tobytes())
        for b in b"".join(words):
            h ^= b
            h = (h * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return f"{h:016x}"


def main(argv: Optional[list] = None) -> int:
    ap = argparse.ArgumentParser(description="Print the samples of a running kairos loop, a line each.")
    ap.add_argument("run_id", help="the run id (a demo's runs are <id>-st and <id>-pe)")
    ap.add_argument("--root", help="the roles' --root (default /tmp/kairos-<uid>)")
    ap.add_argument("--wait", type=float, default=5.0, help="seconds to wait for the run")
    a = ap.parse_args(argv)
    try:
        tap = Tap(a.run_id, a.root, a.wait)
    except TapError as e:
        print(f"kairos_tap: {e}", file=sys.stderr)
        return 2
    with tap:
        for kind, rec in tap.follow():
            if kind == "sample":
                if len(tap.samples_seen) == 1 and rec["seq"] > 0:
                    k = int(rec["seq"])
                    print(f"kairos_tap: joined the run at k = {k} (samples 0-{k - 1} came before it)", file=sys.stderr)
                x = " ".join(f"{v:.6g}" for v in rec["x"][: rec["n"]])
                print(f"k {rec['seq']} t {rec['t_s']:.3f} x {x}", flush=True)
        if tap.missed():
            print(f"kairos_tap: missed {tap.missed()} samples between k = {tap.first_seq} and the last", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
