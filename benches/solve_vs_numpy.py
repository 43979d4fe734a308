#!/usr/bin/env python3
"""Whole-process timing of `northbench solve` against a numpy script of the paper's method
(benches/paper_method.py) on the same recorded 10-min session, alternated, medians and their
ratio measured in one run (issue: "as fast from disk as in memory").

    cargo build --release
    python3 benches/solve_vs_numpy.py [--rounds 9] [--keep DIR] [--northbench PATH]

The sessions are written by `northbench simulate` (600 000 rows, 1 kHz, 10 degrees/s, the
paper's eq. 12 turntable, ARW 0.0003 deg/sqrt(h) not stated in the session, so the noise is
estimated as a device's session needs). `simulate` writes the binary twin `samples.bin` beside
`samples.csv`, as `run` does, and the solves read it; the script reads the CSV. Cases: plain,
with `--calibration`, and a joint CW + CCW solve against the script twice over: once run on both
sessions in one process (one interpreter and numpy import for the two), and once run twice, one
process a session, as the issue's acceptance states it; then the plain solve once more on a copy
of the CW session without its twin (the CSV parsed).
"""
import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NB = os.path.join(ROOT, "target", "release", "northbench")
PEER = [sys.executable, os.path.join(ROOT, "benches", "paper_method.py")]
CAL = os.path.join(ROOT, "calibrations", "paper-eq12.toml")


def wall(cmds):
    """Seconds to run `cmds` (a command, or a list of commands run one after the other)."""
    if isinstance(cmds[0], str):
        cmds = [cmds]
    t0 = time.perf_counter()
    for cmd in cmds:
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


# The sessions' gyro noise (the simulator's default is none): what the solve estimates.
ARW_DEG_PER_SQRT_H = 0.0003
SCENARIO = f"[rlg]\nangle_random_walk_deg_per_sqrt_h = {ARW_DEG_PER_SQRT_H}\n"


def simulate(nb, out, direction, seed):
    scenario = out + ".scenario.toml"
    with open(scenario, "w") as f:
        f.write(SCENARIO)
    subprocess.run(
        [nb, "simulate", "--out", out, "--scenario", scenario, "--duration-s", "600",
         "--direction", direction, "--seed", str(seed), "--encoder-error", CAL],
        check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--keep", help="write the sessions here (kept)")
    ap.add_argument("--northbench", help=f"the binary to time (default {NB})")
    a = ap.parse_args()
    nb = a.northbench or NB
    if not os.path.exists(nb):
        sys.exit(f"{nb} is missing: cargo build --release first")
    base = a.keep or tempfile.mkdtemp(prefix="nb-bench-")
    # Named by their noise, so that sessions kept from a run at another level are not reused.
    tag = f"arw{ARW_DEG_PER_SQRT_H}"
    cw, ccw = os.path.join(base, f"cw-{tag}"), os.path.join(base, f"ccw-{tag}")
    for d, direction, seed in [(cw, "cw", 1), (ccw, "ccw", 2)]:
        if not os.path.exists(d):
            simulate(nb, d, direction, seed)
    for d in (cw, ccw):
        if not os.path.exists(os.path.join(d, "samples.bin")):
            print(f"note: {d} has no samples.bin (written by an older build?): the CSV is parsed")
    csv_only = os.path.join(base, f"cw-{tag}-csv-only")
    if not os.path.exists(csv_only):
        os.makedirs(csv_only)
        for f in ("session.toml", "samples.csv"):
            shutil.copy(os.path.join(cw, f), csv_only)
    cases = [
        ("solve DIR --json", [nb, "solve", cw, "--json"], PEER + [cw]),
        ("solve DIR --calibration paper-eq12.toml --json",
         [nb, "solve", cw, "--calibration", CAL, "--json"], PEER + [cw]),
        ("solve CW CCW --json (joint) vs script on both",
         [nb, "solve", cw, ccw, "--json"], PEER + [cw, ccw]),
        ("solve CW CCW --json (joint) vs script run twice",
         [nb, "solve", cw, ccw, "--json"], [PEER + [cw], PEER + [ccw]]),
        ("solve DIR --json, samples.csv only (no twin)",
         [nb, "solve", csv_only, "--json"], PEER + [csv_only]),
    ]
    versions = subprocess.run(
        PEER[:1] + ["-c", "import numpy, sys; print(numpy.__version__, sys.version.split()[0])"],
        check=True, capture_output=True, text=True).stdout.split()
    # The script's time depends on the numpy build (on one machine: 1.1-1.5 s with the one
    # installed before 2026-12-17, 0.74-0.86 s with 2.4.6): state it with the figures.
    print(f"sessions in {base}; {a.rounds} rounds, alternated; medians; "
          f"numpy {versions[0]}, Python {versions[1]}")
    print("| case | northbench | numpy script | ratio |")
    print("|---|---|---|---|")
    for name, ours, peer in cases:
        wall(ours), wall(peer)  # warm the page cache and the interpreters
        t_ours, t_peer = [], []
        for _ in range(a.rounds):
            t_ours.append(wall(ours))
            t_peer.append(wall(peer))
        mo, mp = statistics.median(t_ours), statistics.median(t_peer)
        print(f"| `{name}` | {mo*1e3:.0f} ms | {mp*1e3:.0f} ms | {mp/mo:.1f}x |")


if __name__ == "__main__":
    main()
