#!/usr/bin/env python3
"""Run a command and sample its resident memory, open file descriptors and threads.

For long runs (a `peg train` of hours): one CSV row every --every seconds, with the episodes
done so far when --progress names the run's metrics.csv. At the end (the command exits, or is
stopped by --for), it prints the first and last samples after --warmup seconds and whether each
stayed within --tolerance of its first value.

    python3 benches/soak/watch.py --every 60 --for 7200 --out runs/scratch-soak.csv \
        --progress runs/scratch/metrics.csv -- target/release/peg train --out runs/scratch ...

Linux only (it reads /proc). Children of the command are not counted: `peg` is one process.
"""

import argparse
import csv
import os
import signal
import subprocess
import sys
import time

FIELDS = ["seconds", "episodes", "rss_kib", "fds", "threads"]


def sample(pid):
    """(rss_kib, fds, threads) of a live process, or None once it has gone."""
    try:
        status = {}
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                key, _, value = line.partition(":")
                status[key] = value.strip()
        fds = len(os.listdir(f"/proc/{pid}/fd"))
        return int(status["VmRSS"].split()[0]), fds, int(status["Threads"])
    except (FileNotFoundError, ProcessLookupError, KeyError, ValueError):
        return None


def episodes_done(progress):
    """Data rows of a metrics.csv (one per episode), or -1 when there is none yet."""
    if not progress:
        return -1
    try:
        with open(progress) as f:
            return max(sum(1 for _ in f) - 1, 0)
    except OSError:
        return -1


def verdict(rows, warmup, tolerance):
    """Lines comparing the first sample after the warm-up with the last."""
    steady = [r for r in rows if r["seconds"] >= warmup] or rows
    if len(steady) < 2:
        return ["fewer than two samples after the warm-up: nothing to compare"]
    first, last = steady[0], steady[-1]
    lines = [f"compared: {first['seconds']:.0f} s (episode {first['episodes']}) "
             f"with {last['seconds']:.0f} s (episode {last['episodes']})"]
    for key in ("rss_kib", "fds", "threads"):
        change = (last[key] - first[key]) / max(first[key], 1)
        flat = "flat" if abs(change) <= tolerance else "NOT flat"
        peak = max(r[key] for r in steady)
        lines.append(f"{key}: {first[key]} -> {last[key]} ({change:+.1%}, peak {peak}): {flat}")
    return lines


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--every", type=float, default=60.0, help="seconds between samples")
    parser.add_argument("--for", dest="duration", type=float, default=None,
                        help="stop the command (SIGTERM, then SIGKILL after 60 s) after this many seconds")
    parser.add_argument("--warmup", type=float, default=600.0,
                        help="seconds before the samples that are compared (replay and buffers fill)")
    parser.add_argument("--tolerance", type=float, default=0.05, help="allowed relative change")
    parser.add_argument("--progress", help="a metrics.csv whose data rows count episodes")
    parser.add_argument("--out", required=True, help="CSV file of samples")
    parser.add_argument("command", nargs=argparse.REMAINDER, help="-- COMMAND ARGS...")
    args = parser.parse_args()
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        parser.error("no command to run (give it after --)")
    if args.every <= 0:
        parser.error("--every must be positive")

    child = subprocess.Popen(command)
    start = time.monotonic()
    rows = []
    stopping_since = None
    with open(args.out, "w", newline="") as out:
        writer = csv.DictWriter(out, fieldnames=FIELDS)
        writer.writeheader()
        while child.poll() is None:
            now = time.monotonic() - start
            measured = sample(child.pid)
            if measured is not None:
                row = dict(zip(FIELDS, (round(now, 1), episodes_done(args.progress), *measured)))
                rows.append(row)
                writer.writerow(row)
                out.flush()
            if args.duration is not None and now >= args.duration:
                if stopping_since is None:
                    stopping_since = now
                    child.send_signal(signal.SIGTERM)
                elif now - stopping_since > 60:
                    child.kill()
            try:
                child.wait(timeout=args.every)
            except subprocess.TimeoutExpired:
                pass
    for line in verdict(rows, args.warmup, args.tolerance):
        print(line)
    stopped = stopping_since is not None
    print(f"command {'stopped after --for' if stopped else 'exited'} with status {child.returncode}")
    return 0 if stopped or child.returncode == 0 else child.returncode


if __name__ == "__main__":
    sys.exit(main())
