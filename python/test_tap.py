"""End-to-end test of kairos_tap: run a short realtime `kairos demo` under its own run id and
root, tap its self-triggered run from the first sample to the end, and check that what the tap
saw is what the demo recorded.

The demo's own record of its samples is its report (`kairos demo --json`): the message counts
per service, and the controller's `trajectory_hash`, an FNV-1a over the bit patterns of
(step, x_k, u_k) of every sample it processed (core/src/hash.rs). The tap recomputes that hash
from the bytes it read: equal hashes and equal counts mean every sample the tap saw has the
demo's k, step and x_k (and u_k) bit for bit, and that it saw all of them.

    python3 python/test_tap.py [path/to/kairos]     (default: target/release/kairos)

Prints one line, `tap: ok …` or `tap: FAILED …`, and exits 0 or 1. The demo is killed after
a hard timeout; its run id and root are the test's own and are removed afterwards.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import kairos_tap  # noqa: E402

TIMEOUT_S = 120


def kairos_bin() -> str:
    if len(sys.argv) > 1:
        return sys.argv[1]
    target = os.environ.get("CARGO_TARGET_DIR", str(Path(__file__).resolve().parent.parent / "target"))
    return str(Path(target) / "release" / "kairos")


def check_layout() -> list:
    """The ctypes mirror's sizes and offsets, against the table of link/tests/layout.rs."""
    want = {
        kairos_tap.Sample: (1400, {"seq": 0, "step": 8, "t_s": 16, "x": 24, "n": 152, "flags": 156, "t_wake_ns": 160, "t_pub_ns": 168, "cost": 176, "moments": 184}),
        kairos_tap.Command: (96, {"seq": 0, "step": 8, "interval_steps": 16, "next_t_s": 24, "u": 32, "m": 64, "refusal": 68, "t_sample_pub_ns": 72, "t_pub_ns": 80, "wait": 88, "flags": 92}),
        kairos_tap.Schedule: (72, {"seq": 0, "next_step": 8, "next_t_s": 16, "u": 24, "m": 56, "flags": 60, "t_pub_ns": 64}),
        kairos_tap.PlantState: (1392, {"seq": 0, "step": 8, "x": 16, "n": 144, "flags": 148, "cost": 152, "epoch_ns": 160, "t_pub_ns": 168, "moments": 176}),
    }
    bad = []
    for t, (size, offs) in want.items():
        import ctypes

        if ctypes.sizeof(t) != size:
            bad.append(f"{t.__name__} is {ctypes.sizeof(t)} bytes, not {size}")
        for f, off in offs.items():
            if getattr(t, f).offset != off:
                bad.append(f"{t.__name__}.{f} at {getattr(t, f).offset}, not {off}")
        if kairos_tap.dtype_of(t).itemsize != size:
            bad.append(f"{t.__name__}'s dtype is not {size} bytes")
    return bad


def run(binary: str, work: Path) -> tuple:
    """Start the demo, tap its self-triggered run, and return (report, tap)."""
    run_id = f"py{os.getpid()}"
    root = work / "root"
    args = [binary, "demo", "--json", "--no-baseline", "--run-id", run_id, "--root", str(root)]
    args += ["--t-end", "20", "--speed", "5"]
    demo = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        tap = kairos_tap.Tap(f"{run_id}-st", root, wait_s=30)
        with tap:
            for _ in tap.follow(timeout_s=TIMEOUT_S):
                pass
        out, err = demo.communicate(timeout=TIMEOUT_S)
    finally:
        if demo.poll() is None:
            os.killpg(demo.pid, signal.SIGKILL)
            demo.wait()
    if demo.returncode != 0:
        raise AssertionError(f"demo exited {demo.returncode}: {err.decode(errors='replace')}")
    left = leftovers(run_id, root)
    if left:
        raise AssertionError(f"files of the run left behind: {left[:5]}")
    return json.loads(out), tap


def leftovers(run_id: str, root: Path) -> list:
    """Files of the demo's runs in /dev/shm and under its root (tests/common/mod.rs)."""
    shm = [p for p in Path("/dev/shm").iterdir() if p.name.startswith((f"kairos_{run_id}-", f"kairos_{run_id}."))]
    return shm + [p for p in root.rglob("*") if p.is_file()]


def compare(report: dict, tap: kairos_tap.Tap) -> list:
    bad = []
    samples = kairos_tap.np.array(tap.samples_seen, dtype=kairos_tap.SAMPLE_DTYPE)
    commands = kairos_tap.np.array(tap.commands_seen, dtype=kairos_tap.COMMAND_DTYPE)
    sent = report["messages"]["sample"]["sent"]
    # A loaded host can stall the controller: it then answers the newest sample and skips the
    # older (messages.sample.skipped). Those have no command, and are in neither hash.
    answered = {int(c["seq"]) for c in commands}
    if sum(int(s["seq"]) in answered for s in samples) != report["samples"]:
        bad.append(f"{len(answered)} samples answered by a command the tap saw, the controller answered {report['samples']}")
    if len(samples) != sent:
        bad.append(f"the tap saw {len(samples)} samples, the sensor sent {sent}")
    ks = [int(k) for k in samples["seq"]]
    if ks != list(range(len(ks))):
        bad.append(f"the samples' k are not 0, 1, 2, …: {ks[:5]}…")
    if len(commands) != report["messages"]["command"]["sent"]:
        bad.append(f"the tap saw {len(commands)} commands, the controller sent {report['messages']['command']['sent']}")
    h = kairos_tap.trajectory_hash(samples, commands)
    if h != report["trajectory_hash"]:
        bad.append(f"trajectory hash of what the tap saw {h} != the demo's {report['trajectory_hash']}")
    x = tap.states()
    if len(samples) and x.shape != (len(samples), int(samples["n"][0])):
        bad.append(f"states() is {x.shape}")
    for s in samples:
        if abs(s["t_s"] - s["step"] * 1e-3) > 1e-9:
            bad.append(f"sample {s['seq']}: t_s {s['t_s']} is not step × dt")
            break
    return bad


def late(tap: kairos_tap.Tap) -> bool:
    """Whether the tap came after the run's first sample: it joins the sample service as soon
    as it exists, but a loaded host can keep it off the CPU for longer than the roles take to
    start. Nothing the test checks can be compared then; the test runs once more."""
    return bool(tap.samples_seen) and int(tap.samples_seen[0]["seq"]) != 0


def main() -> int:
    binary = kairos_bin()
    bad = check_layout()
    note = ""
    for attempt in (1, 2):
        work = Path(tempfile.mkdtemp(prefix="kairos-tap-"))
        try:
            report, tap = run(binary, work)
            if attempt == 1 and late(tap):
                note = f" (second demo: the tap came at k = {int(tap.samples_seen[0]['seq'])} to the first)"
                continue
            bad += compare(report, tap)
        except Exception as e:  # one line whatever failed
            bad.append(f"{type(e).__name__}: {e}")
            report, tap = None, None
        finally:
            shutil.rmtree(work, ignore_errors=True)
        break
    if bad:
        print("tap: FAILED " + "; ".join(bad))
        return 1
    skipped = report["messages"]["sample"]["skipped"]
    print(
        f"tap: ok, {len(tap.samples_seen)} samples and {len(tap.commands_seen)} commands seen "
        f"({skipped} skipped by the controller), trajectory_hash {report['trajectory_hash']} equal to "
        f"the demo's, services {','.join(tap.joined())}{note}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
