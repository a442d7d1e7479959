"""End-to-end test of a Python world: run `kairos demo` with the MuJoCo cart-pole
(examples/mujoco/cartpole.py, served by kairos_world.py) as each run's world, and check the
demo's report (`kairos demo --json`).

1. Virtual clock, twice (plants/cartpole.toml, the self-triggered run and its periodic
   baseline): both demos exit 0 with status ok, settled, world "external"; the two demos'
   trajectory hashes are equal (the world is deterministic, lockstep), and so are their
   baselines'; the world published as many states as the actuator received, read every input
   the actuator sent but its last (the WORLD_END it leaves on), and had none refused; the
   self-triggered run takes fewer samples than the baseline (ratio > 2) at not much more cost
   (main / baseline < 1.2). The ratios are measured, printed, not held to the paper's figure.
2. A short realtime demo (5 s, default speed, no baseline) through the same world: exit 0,
   status ok, not lost, every sample and command sent was received, every state the world
   published was received.

Then the bad worlds of docs/world.md ("Bad worlds"), as tests/external_world.rs does them for
the Rust example world, each a short realtime demo (no baseline). The world is either the
cart-pole or a small pendulum world this test writes into its temp dir (kairos's pendulum
preset by RK4 on kairos_world.py, `--plant pendulum`; `--nan-at K`, `--n N`):

3. Killed, no restart (pendulum, `--fault kill-world@4`): exit 1, status failed, faults[0]
   kill-world, safe within 0.1 s (plant time) of the kill, the errors say "the world process:
   it left".
4. Killed and restarted (cart-pole, `--trigger periodic --restart on-failure`): exit 0, status
   ok, one restart (the report's and world_process's), steps_without_world > 0, one world-lost
   safe event from the kill to after the restart (ended), states_received <= states_published,
   every step of the run booked (received + missed + without a world).
5. Stopped for 1 s (pendulum, speed 2; SIGSTOP and SIGCONT from here to the pid in the world's
   claim, once it is stepping: there is no stall-world `--fault`): exit 0, status ok, not lost,
   one fault stall-world lasting 0.8-5 s, overruns at least half the steps due while stopped,
   no world-lost event.
6. A NaN state once (pendulum `--nan-at 2500`): exit 0, status ok, world_process.refused 1, one
   world-refused safe event at 2.5-3 s that ended.
7. Two worlds on one run (the cart-pole started by hand twice): the second exits 2 with one
   line, "already running (pid <the first>)"; the first still alive, still holding its claim
   (the lock is held, its pid in it) and its /dev/shm files untouched; SIGTERM: it exits 0 and
   leaves nothing.
8. A world of other dimensions (pendulum `--n 3` for `--plant pendulum`): exit 2, nothing on
   stdout, one line on stderr naming both, "states 3 (the model 2)".

After each demo (and case 7) nothing of its run may be left: no process of it alive, no file
with its prefix `kairos_<id>` in /dev/shm, no file under its root.

    python3 python/test_world.py [path/to/kairos]     (default: target/release/kairos)

Needs `pip install iceoryx2==0.10.0 numpy mujoco` in the Python that runs it (the world runs
under the same interpreter). Prints one line, `world: ok …` or `world: FAILED …`, and exits 0
or 1. Each demo is killed (its whole process group and session) after a hard timeout, and the
whole test stays within TOTAL_S.
"""

from __future__ import annotations

import fcntl
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
WORLD = REPO / "examples" / "mujoco" / "cartpole.py"
PLANT = REPO / "plants" / "cartpole.toml"

VIRTUAL_TIMEOUT_S = 75  # one virtual demo (two runs of 20 s plant time): ~25 s on a 2-core host
REALTIME_TIMEOUT_S = 45  # the 5 s realtime run, with startup
BAD_TIMEOUT_S = 45  # one bad-world demo (2-10 s wall), with startup
TOTAL_S = 265  # the whole test (the bad worlds ~25-30 s of it, each cut at BAD_TIMEOUT_S)

# A small world for the bad cases (written into the test's temp dir): kairos's pendulum preset
# (core/src/plant/presets.rs: x1' = x2, x2' = -a sin x1 - b x2 + c u, x0 = [1, -1]) by RK4,
# served by kairos_world.py. `--nan-at K` returns NaN once, at step K; `--n N` reports N states
# (the pendulum's two, then zeros).
PENDULUM_WORLD = """import math, sys
sys.path.insert(0, {python!r})
import kairos_world

J = 4.0 / 3.0 * (1.0 / 3.0) * (2.0 / 3.0) ** 2
A, B, C = (1.0 / 3.0) * 9.8 * (2.0 / 3.0) / J, 0.2 / J, 1.0 / J


class Pendulum:
    m = 1

    def __init__(self, n, nan_at):
        self.n, self.nan_at = n, nan_at

    def reset(self):
        self.x, self.k = (1.0, -1.0), 0
        return self.out(self.x)

    def out(self, x):
        return list(x) + [0.0] * (self.n - 2)

    def step(self, u, dt):
        c = C * float(u[0])
        f = lambda a, b: (b, -A * math.sin(a) - B * b + c)
        x1, x2 = self.x
        k1 = f(x1, x2)
        k2 = f(x1 + dt / 2 * k1[0], x2 + dt / 2 * k1[1])
        k3 = f(x1 + dt / 2 * k2[0], x2 + dt / 2 * k2[1])
        k4 = f(x1 + dt * k3[0], x2 + dt * k3[1])
        self.x = (x1 + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]), x2 + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]))
        self.k += 1
        return self.out((math.nan, math.nan) if self.k == self.nan_at else self.x)


ap = kairos_world.arg_parser("A pendulum world (python/test_world.py)")
ap.add_argument("--n", type=int, default=2)
ap.add_argument("--nan-at", type=int, default=None)
args = ap.parse_args()
sys.exit(kairos_world.main(Pendulum(args.n, args.nan_at), parser=ap))
"""


class Failed(Exception):
    pass


def kairos_bin() -> str:
    if len(sys.argv) > 1:
        return sys.argv[1]
    target = os.environ.get("CARGO_TARGET_DIR", str(REPO / "target"))
    return str(Path(target) / "release" / "kairos")


def proc_ids(pid: int):
    """(pgid, sid, state) of a live process, or None (gone, or a zombie: it has exited)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2 :].split()  # after "pid (comm) "
    state, pgid, sid = fields[0], int(fields[2]), int(fields[3])
    return None if state in ("Z", "X") else (pgid, sid, state)


def members(leader: int) -> list:
    """Live processes in the demo's process group or session (it leads both)."""
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            ids = proc_ids(int(p.name))
            if ids and leader in (ids[0], ids[1]):
                out.append(int(p.name))
    return out


def kill_all(leader: int):
    """SIGKILL the demo's process group, and any process of its session by id (a child that
    made a group of its own)."""
    try:
        os.killpg(leader, signal.SIGKILL)
    except ProcessLookupError:
        pass
    for pid in members(leader):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def leftovers(run_id: str, root: Path) -> list:
    """Files of the demo's runs (`kairos_<id>-st…`, `kairos_<id>-pe…`) in /dev/shm and under
    its root."""
    shm = [p for p in Path("/dev/shm").iterdir() if p.name.startswith((f"kairos_{run_id}-", f"kairos_{run_id}."))]
    return shm + ([p for p in root.rglob("*") if not p.is_dir()] if root.exists() else [])


def run_demo(binary: str, work: Path, run_id: str, extra: list, timeout_s: float, world_cmd: str = None, plant: str = None, during=None) -> tuple:
    """Run one demo through a world (default the cart-pole, on plants/cartpole.toml), calling
    `during(root)` while it runs; return (exit code, report or None, stderr, wall seconds) once
    nothing of it is left (no process alive, no file)."""
    root = work / run_id
    world_cmd = world_cmd or f"{shlex.quote(sys.executable)} {shlex.quote(str(WORLD))}"
    args = [binary, "demo", "--json", "--run-id", run_id, "--root", str(root), "--plant", plant or str(PLANT)]
    args += extra + ["--world-cmd", world_cmd]
    what = f"{run_id} ({' '.join(extra)})"
    t0 = time.monotonic()
    # Its output to files, not pipes: nothing blocks on a full pipe while `during` runs.
    with open(work / f"{run_id}.out", "w+b") as out_f, open(work / f"{run_id}.err", "w+b") as err_f:
        p = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=out_f, stderr=err_f, start_new_session=True, cwd=REPO)
        try:
            if during is not None:
                during(root)
            p.wait(timeout=max(1.0, timeout_s - (time.monotonic() - t0)))
        except subprocess.TimeoutExpired:
            raise Failed(f"{what}: timed out after {timeout_s:.0f} s, process group killed")
        finally:
            if p.poll() is None:
                kill_all(p.pid)
                p.wait()
        out_f.seek(0)
        err_f.seek(0)
        out, err = out_f.read(), err_f.read().decode(errors="replace").strip()
    wall = time.monotonic() - t0
    report = None
    if out.strip():
        try:
            report = json.loads(out)
        except ValueError as e:
            raise Failed(f"{what}: exit {p.returncode}, --json output is not JSON ({e}): {out[:200]!r} {err[-300:]}")
    # Nothing of the run alive (the roles and the world are the demo's children, reaped by it)…
    deadline = time.monotonic() + 2.0
    while True:
        alive = members(p.pid)
        for r in (report or {}, (report or {}).get("baseline") or {}):
            alive += [pid for pid in list((r.get("pids") or {}).values()) + [(r.get("world_process") or {}).get("pid")] if pid and proc_ids(pid)]
        if not alive or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    if alive:
        kill_all(p.pid)
        raise Failed(f"{run_id}: processes of the run still alive after the demo: {sorted(set(alive))}")
    # … and no file.
    left = leftovers(run_id, root)
    if left:
        raise Failed(f"{run_id}: files of the run left behind: {[str(f) for f in left[:5]]}")
    return p.returncode, report, err, wall


def demo(binary: str, work: Path, run_id: str, extra: list, timeout_s: float, code: int = 0, **kw) -> tuple:
    """Run one demo (as `run_demo`) that must exit `code` and print its report; return
    (report, wall seconds)."""
    rc, report, err, wall = run_demo(binary, work, run_id, extra, timeout_s, **kw)
    if rc != code:
        raise Failed(f"{run_id}: demo exited {rc} after {wall:.1f} s, not {code}: {err[-400:]}")
    if not isinstance(report, dict):
        raise Failed(f"{run_id}: demo exited {rc} without a report: {err[-400:]}")
    return report, wall


def check_run(name: str, r: dict, bad: list, settled: bool = True):
    """What every run through the world must show."""
    if r.get("status") != "ok":
        bad.append(f"{name}: status {r.get('status')!r} ({r.get('errors')})")
    if settled and r.get("settled") is not True:
        bad.append(f"{name}: not settled (final state {r.get('final_state')})")
    if r.get("world") != "external":
        bad.append(f"{name}: world {r.get('world')!r}, not 'external'")
    wp = r.get("world_process")
    if not isinstance(wp, dict):
        bad.append(f"{name}: no world_process in the report")
        return
    if wp.get("states_published") != wp.get("states_received"):
        bad.append(f"{name}: the world published {wp.get('states_published')} states, the actuator received {wp.get('states_received')}")
    if wp.get("inputs_read") is None or wp.get("inputs_sent") is None or wp["inputs_read"] + 1 != wp["inputs_sent"]:
        bad.append(f"{name}: the world read {wp.get('inputs_read')} inputs, the actuator sent {wp.get('inputs_sent')} (want read + 1 = sent: all but the WORLD_END)")
    if wp.get("refused") != 0:
        bad.append(f"{name}: {wp.get('refused')} world states refused")


def virtual(binary: str, work: Path, run_id: str, timeout_s: float, bad: list) -> tuple:
    report, wall = demo(binary, work, run_id, ["--clock", "virtual"], timeout_s)
    check_run(f"{run_id}-st", report, bad)
    base = report.get("baseline")
    if not isinstance(base, dict):
        bad.append(f"{run_id}: no baseline in the report")
        base = {}
    else:
        check_run(f"{run_id}-pe", base, bad)
        if base.get("trigger") != "periodic":
            bad.append(f"{run_id}-pe: trigger {base.get('trigger')!r}, not periodic")
    return report, base, wall


# -- bad worlds (docs/world.md, "Bad worlds"; tests/external_world.rs for the Rust world) ------


def num(v) -> float:
    """A number of the report, NaN when it is missing (every comparison with it fails)."""
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else float("nan")


def safe_events(r: dict, why: str) -> list:
    return [e for e in r.get("safe_events") or [] if isinstance(e, dict) and e.get("why") == why]


def world_claim(root: Path, run_id: str):
    """The world's claim file of run `run_id` under `root` (membership.rs `claim_file`), or None."""
    for d in root.glob("kairos-*"):
        f = d / f"kairos_{run_id}.world.lock"
        if f.is_file():
            return f
    return None


def claim_pid(root: Path, run_id: str, timeout_s: float) -> int:
    """The pid written in the world's claim, once there (waiting up to `timeout_s`)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        f = world_claim(root, run_id)
        try:
            pid = json.loads(f.read_text()).get("pid") if f else None
        except (OSError, ValueError):
            pid = None
        if isinstance(pid, int):
            return pid
        time.sleep(0.01)
    raise Failed(f"{run_id}: no world claimed the run within {timeout_s:.0f} s")


def claim_held(path: Path) -> bool:
    """Whether a live process holds the claim (a brief shared-lock probe, as peers do)."""
    fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return True
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


def cpu_s(pid: int) -> float:
    """utime + stime of a process, s (0 once it is gone)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return 0.0
    fields = stat[stat.rindex(")") + 2 :].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def shm_files(run_id: str) -> set:
    return {f.name for f in Path("/dev/shm").iterdir() if f.name.startswith((f"kairos_{run_id}-", f"kairos_{run_id}."))}


def pendulum_cmd(world: Path, *flags: str) -> str:
    return " ".join(shlex.quote(a) for a in (sys.executable, str(world)) + flags)


def killed(binary: str, work: Path, run_id: str, world: Path, timeout_s: float, bad: list) -> str:
    """A world SIGKILLed mid-run, not restarted: the run fails saying so, safe at once."""
    extra = ["--clock", "realtime", "--t-end", "10", "--speed", "5", "--no-baseline", "--fault", "kill-world@4"]
    r, wall = demo(binary, work, run_id, extra, timeout_s, code=1, world_cmd=pendulum_cmd(world), plant="pendulum")
    if r.get("status") != "failed":
        bad.append(f"kill-world: status {r.get('status')!r}, not failed")
    f = (r.get("faults") or [{}])[0]
    at, safe = num(f.get("at_s")), num(f.get("safe_state_at_s"))
    if f.get("what") != "kill-world":
        bad.append(f"kill-world: faults[0] is {f.get('what')!r} ({r.get('faults')})")
    if not abs(safe - at) < 0.1:
        bad.append(f"kill-world: killed at {at} s, safe at {safe} s (want within 0.1 s)")
    if r.get("restarts") != 0 or f.get("restarted_at_s") is not None:
        bad.append(f"kill-world: restarted without --restart ({r.get('restarts')} restarts, at {f.get('restarted_at_s')})")
    if "the world process: it left" not in json.dumps(r.get("errors")):
        bad.append(f"kill-world: the errors do not say the world left: {r.get('errors')}")
    return f"killed at {at:.3f} safe at {safe:.3f} ({wall:.1f} s)"


def restarted(binary: str, work: Path, run_id: str, timeout_s: float, bad: list) -> str:
    """The cart-pole SIGKILLed and restarted: the actuator meets the new world, the loop goes on."""
    t_end = 10
    extra = ["--clock", "realtime", "--t-end", str(t_end), "--no-baseline", "--trigger", "periodic", "--restart", "on-failure", "--fault", "kill-world@4"]
    r, wall = demo(binary, work, run_id, extra, timeout_s)
    if r.get("status") != "ok":
        bad.append(f"restart: status {r.get('status')!r} ({r.get('errors')})")
    if r.get("restarts") != 1:
        bad.append(f"restart: the report's restarts {r.get('restarts')!r}, not 1")
    f = (r.get("faults") or [{}])[0]
    at, back = num(f.get("at_s")), num(f.get("restarted_at_s"))
    if f.get("what") != "kill-world" or not back > at:
        bad.append(f"restart: faults[0] {f.get('what')!r} at {at}, restarted at {back} ({r.get('faults')})")
    wp = r.get("world_process") or {}
    if wp.get("restarts") != 1:
        bad.append(f"restart: world_process.restarts {wp.get('restarts')!r}, not 1")
    if not num(wp.get("steps_without_world")) > 0:
        bad.append(f"restart: steps_without_world {wp.get('steps_without_world')!r}, not > 0")
    if not num(wp.get("states_received")) <= num(wp.get("states_published")):
        bad.append(f"restart: received {wp.get('states_received')} states, the worlds published {wp.get('states_published')}")
    booked = num(wp.get("states_received")) + num(wp.get("states_missed")) + num(wp.get("steps_without_world"))
    if not booked >= t_end / 0.001:
        bad.append(f"restart: {booked} steps booked (received + missed + without a world), not the run's {t_end / 0.001:.0f}")
    ev = safe_events(r, "world-lost")
    frm, until = (num(ev[0].get("at_s")), num(ev[0].get("until_s"))) if len(ev) == 1 else (float("nan"),) * 2
    if len(ev) != 1:
        bad.append(f"restart: {len(ev)} world-lost safe events, not 1 ({r.get('safe_events')})")
    elif not (abs(frm - at) < 0.1 and back - 0.05 <= until < t_end):
        bad.append(f"restart: killed at {at}, back at {back}, safe from {frm} until {until} (want from the kill, ended after the restart)")
    return f"restarted at {back:.3f}, safe {frm:.3f}-{until:.3f}, {wp.get('steps_without_world')} steps without a world ({wall:.1f} s)"


def stalled(binary: str, work: Path, run_id: str, world: Path, timeout_s: float, bad: list) -> str:
    """The world SIGSTOPped for 1 s mid-run (the pid in its claim, once it steps), then SIGCONT."""
    speed, dt = 2.0, 0.001
    stop = {}

    def during(root: Path):
        pid = claim_pid(root, f"{run_id}-st", timeout_s / 2)
        # Stepping: the world burns CPU in realtime (2000 steps/s), not while it waits for the
        # actuator's hello or the first sample.
        c0, deadline = cpu_s(pid), time.monotonic() + timeout_s / 2
        while cpu_s(pid) < c0 + 0.15:
            if time.monotonic() > deadline or not proc_ids(pid):
                raise Failed(f"stall: the world (pid {pid}) did not start stepping")
            time.sleep(0.02)
        time.sleep(0.3)
        os.kill(pid, signal.SIGSTOP)
        try:
            stop["pid"] = pid
            time.sleep(1.0)
        finally:
            os.kill(pid, signal.SIGCONT)

    extra = ["--clock", "realtime", "--t-end", "10", "--speed", str(speed), "--no-baseline"]
    r, wall = demo(binary, work, run_id, extra, timeout_s, world_cmd=pendulum_cmd(world), plant="pendulum", during=during)
    if r.get("status") != "ok" or r.get("lost") is not False:
        bad.append(f"stall: status {r.get('status')!r}, lost {r.get('lost')!r} ({r.get('errors')})")
    stalls = [f for f in r.get("faults") or [] if f.get("what") == "stall-world"]
    d = num(stalls[0].get("duration_s")) if stalls else float("nan")
    if len(stalls) != 1 or not 0.8 <= d < 5.0:
        bad.append(f"stall: {len(stalls)} stall-world faults, lasting {d} s (want one, 0.8-5 s): {r.get('faults')}")
    wp = r.get("world_process") or {}
    # Every step due while it was stopped comes late, at once: at least half of them overran
    # (a free-running Python world at speed 2 overruns a few % of its steps on a 2-core host).
    want = 0.5 * (d if d > 0 else 1.0) * speed / dt
    if not num(wp.get("overruns")) >= want:
        bad.append(f"stall: {wp.get('overruns')!r} overruns, want >= {want:.0f} (half the steps due in a {d} s stop)")
    if wp.get("pid") != stop.get("pid") or wp.get("restarts") != 0 or safe_events(r, "world-lost"):
        bad.append(f"stall: the stopped world (pid {stop.get('pid')}) was lost or replaced: world_process {wp}, safe events {r.get('safe_events')}")
    # The catch-up may overflow the actuator's 256-deep queue: those states are missed, booked.
    got, missed, pub = num(wp.get("states_received")), num(wp.get("states_missed")), num(wp.get("states_published"))
    if not (got <= pub and got + missed >= 10 / dt):
        bad.append(f"stall: the world published {pub:.0f} states, the actuator received {got:.0f} and missed {missed:.0f} (want received <= published, received + missed >= the run's 10000 steps)")
    return f"stopped {d:.2f} s, {wp.get('overruns')} overruns, {wp.get('states_missed')} states missed ({wall:.1f} s)"


def nan_once(binary: str, work: Path, run_id: str, world: Path, timeout_s: float, bad: list) -> str:
    """A world that publishes NaN once (at step 2500, 2.5 s): refused, safe until the next command."""
    extra = ["--clock", "realtime", "--t-end", "10", "--speed", "5", "--no-baseline"]
    r, wall = demo(binary, work, run_id, extra, timeout_s, world_cmd=pendulum_cmd(world, "--nan-at", "2500"), plant="pendulum")
    if r.get("status") != "ok":
        bad.append(f"nan: status {r.get('status')!r} ({r.get('errors')})")
    wp = r.get("world_process") or {}
    if wp.get("refused") != 1:
        bad.append(f"nan: world_process.refused {wp.get('refused')!r}, not 1")
    ev = safe_events(r, "world-refused")
    at, until = (num(ev[0].get("at_s")), num(ev[0].get("until_s"))) if len(ev) == 1 else (float("nan"),) * 2
    if len(ev) != 1:
        bad.append(f"nan: {len(ev)} world-refused safe events, not 1 ({r.get('safe_events')})")
    elif not (2.5 <= at <= 3.0 and at < until <= 10.0):
        bad.append(f"nan: safe from {at} until {until} s (want from 2.5-3 s, ended by a command)")
    if wp.get("states_published") != wp.get("states_received"):
        bad.append(f"nan: the world published {wp.get('states_published')} states, the actuator received {wp.get('states_received')}")
    return f"NaN: {wp.get('refused')} refused, safe {at:.3f}-{until:.3f} ({wall:.1f} s)"


def two_worlds(work: Path, run_id: str, timeout_s: float, bad: list) -> str:
    """Two cart-poles on one run, started by hand: the second is refused, the first untouched."""
    root = work / run_id
    cmd = [sys.executable, str(WORLD), "--run-id", run_id, "--root", str(root)]
    t0 = time.monotonic()
    procs = []
    try:
        with open(work / f"{run_id}.err1", "w+b") as err1:
            first = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err1, start_new_session=True, cwd=REPO)
            procs.append(first)
            pid = claim_pid(root, run_id, timeout_s / 2)
            if pid != first.pid:
                raise Failed(f"two worlds: the claim names pid {pid}, the world is {first.pid}")
            # Its ports open after its claim: wait until its files in /dev/shm stay the same.
            before, same_since = shm_files(run_id), time.monotonic()
            while not before or time.monotonic() - same_since < 0.3:
                if time.monotonic() - t0 > timeout_s / 2 or first.poll() is not None:
                    raise Failed(f"two worlds: the first did not open its ports (exit {first.poll()}, files {sorted(before)})")
                time.sleep(0.05)
                now = shm_files(run_id)
                if now != before:
                    before, same_since = now, time.monotonic()
            second = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True, cwd=REPO)
            procs.append(second)
            try:
                _, err2 = second.communicate(timeout=max(1.0, timeout_s - (time.monotonic() - t0)))
            except subprocess.TimeoutExpired:
                raise Failed(f"two worlds: the second world still runs after {timeout_s:.0f} s")
            err2 = err2.decode(errors="replace").strip()
            if second.returncode != 2 or len(err2.splitlines()) != 1 or "already running" not in err2 or f"pid {first.pid}" not in err2:
                bad.append(f"two worlds: the second exited {second.returncode}, stderr {err2!r} (want 2, one line: already running (pid {first.pid}))")
            # The first is untouched: alive, holding its claim with its pid, its files there.
            claim = world_claim(root, run_id)
            try:
                held = claim is not None and claim_held(claim) and json.loads(claim.read_text()).get("pid") == first.pid
            except (OSError, ValueError):
                held = False
            if first.poll() is not None or not held:
                bad.append(f"two worlds: after the second, the first (exit {first.poll()}) does not hold its claim {claim}")
            after = shm_files(run_id)
            if after != before:
                bad.append(f"two worlds: the second changed the first one's files in /dev/shm: {sorted(before ^ after)[:4]}")
            first.send_signal(signal.SIGTERM)
            try:
                first.wait(timeout=10)
            except subprocess.TimeoutExpired:
                raise Failed("two worlds: the first did not leave within 10 s of SIGTERM")
            err1.seek(0)
            if first.returncode != 0:
                bad.append(f"two worlds: the first exited {first.returncode} on SIGTERM, not 0: {err1.read().decode(errors='replace').strip()[-300:]}")
    finally:
        for p in procs:
            if p.poll() is None:
                kill_all(p.pid)
                p.wait()
    deadline = time.monotonic() + 2.0
    while (leftovers(run_id, root) or any(proc_ids(p.pid) for p in procs)) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = leftovers(run_id, root)
    if left:
        raise Failed(f"two worlds: files of the run left behind: {[str(f) for f in left[:5]]}")
    return f"the second exit {second.returncode} ({time.monotonic() - t0:.1f} s)"


def other_dims(binary: str, work: Path, run_id: str, world: Path, timeout_s: float, bad: list) -> str:
    """A world of 3 states for the pendulum's 2: the demo's refusal, one line naming both."""
    rc, report, err, wall = run_demo(binary, work, run_id, ["--clock", "realtime", "--no-baseline"], timeout_s, world_cmd=pendulum_cmd(world, "--n", "3"), plant="pendulum")
    if rc != 2 or report is not None or len(err.splitlines()) != 1 or "states 3 (the model 2)" not in err:
        bad.append(f"dimensions: exit {rc}, {'a report' if report is not None else 'no report'}, stderr {err[-300:]!r} (want 2, one line naming 'states 3 (the model 2)')")
    return f"n 3: exit {rc} ({wall:.1f} s)"


def main() -> int:
    binary = kairos_bin()
    start = time.monotonic()
    bad: list = []
    figures = ""
    # A short temp dir: a root and the run's prefix must fit iceoryx2's 107-byte socket paths.
    work = Path(tempfile.mkdtemp(prefix="kw-"))
    ids = [f"w{os.getpid()}{c}" for c in "abc"]
    bad_ids = {case: f"{case}{os.getpid()}" for case in ("wk", "wr", "ws", "wn", "w2", "wd")}
    ids += list(bad_ids.values())

    def budget(want: float) -> float:
        left = TOTAL_S - (time.monotonic() - start)
        if left < 5:
            raise Failed(f"the test's {TOTAL_S} s are used up ({time.monotonic() - start:.0f} s)")
        return min(want, left)

    try:
        if not WORLD.is_file() or not PLANT.is_file():
            raise Failed(f"{WORLD} or {PLANT} missing")
        # 1. Virtual clock, twice: deterministic, and fewer samples than periodic.
        r1, b1, w1 = virtual(binary, work, ids[0], budget(VIRTUAL_TIMEOUT_S), bad)
        r2, b2, w2 = virtual(binary, work, ids[1], budget(VIRTUAL_TIMEOUT_S), bad)
        if r1.get("trajectory_hash") != r2.get("trajectory_hash"):
            bad.append(f"virtual trajectory hashes differ: {r1.get('trajectory_hash')} != {r2.get('trajectory_hash')} ({r1.get('samples')} / {r2.get('samples')} samples)")
        if b1.get("trajectory_hash") != b2.get("trajectory_hash"):
            bad.append(f"virtual baselines' trajectory hashes differ: {b1.get('trajectory_hash')} != {b2.get('trajectory_hash')}")
        n, nb = r1.get("samples") or 0, b1.get("samples") or 0
        c, cb = r1.get("cost"), b1.get("cost")
        if not (n and nb and c is not None and cb):
            raise Failed(f"virtual: samples {n} / baseline {nb}, cost {c} / baseline {cb}")
        ratio, cost_ratio = nb / n, c / cb
        if not n < nb:
            bad.append(f"virtual: {n} samples, not fewer than the baseline's {nb}")
        if not ratio > 2:
            bad.append(f"virtual: baseline/main samples {ratio:.2f}, not > 2")
        if not cost_ratio < 1.2:
            bad.append(f"virtual: cost main/baseline {cost_ratio:.3f}, not < 1.2")
        figures = (
            f"virtual ×2: {n} samples cost {c:.2f} hash {r1.get('trajectory_hash')}, "
            f"baseline {nb} samples cost {cb:.2f} hash {b1.get('trajectory_hash')}; "
            f"samples baseline/main {ratio:.2f}, cost main/baseline {cost_ratio:.3f} "
            f"({w1:.1f} s, {w2:.1f} s)"
        )
        # 2. Realtime, short, no baseline.
        r3, w3 = demo(binary, work, ids[2], ["--clock", "realtime", "--t-end", "5", "--no-baseline"], budget(REALTIME_TIMEOUT_S))
        check_run(f"{ids[2]}-st", r3, bad, settled=False)
        if r3.get("lost") is not False:
            bad.append(f"realtime: lost {r3.get('lost')!r}")
        if r3.get("baseline") is not None:
            bad.append("realtime: a baseline ran despite --no-baseline")
        msgs = r3.get("messages") or {}
        for svc in ("sample", "command"):
            m = msgs.get(svc) or {}
            if m.get("sent") is None or m.get("sent") != m.get("received"):
                bad.append(f"realtime: {svc} sent {m.get('sent')}, received {m.get('received')}")
        wp = r3.get("world_process") or {}
        figures += (
            f"; realtime 5 s: {r3.get('samples')} samples cost {r3.get('cost', float('nan')):.2f}, "
            f"{wp.get('states_published')} world states ({w3:.1f} s)"
        )
    except Failed as e:
        bad.append(str(e))
    except Exception as e:  # one line whatever failed
        bad.append(f"{type(e).__name__}: {e}")
    try:
        # 3-8. The bad worlds, each on its own (one that fails does not hide the others).
        pendulum = work / "pendulum_world.py"
        pendulum.write_text(PENDULUM_WORLD.format(python=str(REPO / "python")))
        cases = [
            ("kill", lambda: killed(binary, work, bad_ids["wk"], pendulum, budget(BAD_TIMEOUT_S), bad)),
            ("restart", lambda: restarted(binary, work, bad_ids["wr"], budget(BAD_TIMEOUT_S), bad)),
            ("stall", lambda: stalled(binary, work, bad_ids["ws"], pendulum, budget(BAD_TIMEOUT_S), bad)),
            ("nan", lambda: nan_once(binary, work, bad_ids["wn"], pendulum, budget(BAD_TIMEOUT_S), bad)),
            ("two worlds", lambda: two_worlds(work, bad_ids["w2"], budget(BAD_TIMEOUT_S), bad)),
            ("dimensions", lambda: other_dims(binary, work, bad_ids["wd"], pendulum, budget(BAD_TIMEOUT_S), bad)),
        ]
        done = []
        for name, case in cases:
            try:
                done.append(f"{name}: {case()}")
            except Failed as e:
                bad.append(f"{name}: {e}")
            except Exception as e:  # one line whatever failed
                bad.append(f"{name}: {type(e).__name__}: {e}")
        figures += ("; " if figures else "") + "bad worlds: " + ", ".join(done)
    except Failed as e:
        bad.append(str(e))
    except Exception as e:  # one line whatever failed
        bad.append(f"{type(e).__name__}: {e}")
    finally:
        # Whatever a failed or killed run left: only files with this test's own prefixes.
        for run_id in ids:
            for f in Path("/dev/shm").iterdir():
                if f.name.startswith((f"kairos_{run_id}-", f"kairos_{run_id}.")):
                    try:
                        f.unlink()
                    except OSError:
                        pass
        shutil.rmtree(work, ignore_errors=True)
    total = time.monotonic() - start
    if bad:
        print(f"world: FAILED ({total:.0f} s) " + "; ".join(bad) + (f" [{figures}]" if figures else ""))
        return 1
    print(f"world: ok, {figures}; {total:.0f} s in all")
    return 0


if __name__ == "__main__":
    sys.exit(main())
