#!/usr/bin/env python3
"""How much scheduling an intention changes its own task's return, from a run's metrics.csv.

For each task T, over the episodes that ran all their ticks, fit by least squares
    return_T = a + b * n_T
where n_T (0 to 3) is how many of the episode's segments the scheduler gave to T's intention.
The slope b is the return one more segment of T's intention adds to T's own reward: at most
the segment's length (200 ticks of rewards in [0, 1]) if the intention fully served its task.

Usage: separation.py METRICS_CSV [--from EPISODE] [--ticks 600]
Only the standard library is needed.
"""
import argparse
import csv
import math
import sys

TASKS = ["reach", "open", "grasp", "lift", "push", "align", "insert"]


def full_episodes(path, first, ticks):
    """The rows from episode `first` on whose replay count grew by `ticks` (not stopped)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    missing = {"episode", "replay", "intentions", *TASKS} - set(rows[0] if rows else {})
    if missing:
        raise ValueError(f"no column {', '.join(sorted(missing))} (a SAC-X run's metrics.csv has them)")
    kept = []
    for before, row in zip(rows, rows[1:]):
        if int(row["episode"]) < first:
            continue
        if int(row["replay"]) - int(before["replay"]) == ticks:
            kept.append(row)
    return kept


def slope(xs, ys):
    """Least-squares slope of ys on xs with its standard error, or None where xs do not vary."""
    n = len(xs)
    if n < 3:
        return None
    mx, my = sum(xs) / n, sum(ys) / n
    sxx = sum((x - mx) ** 2 for x in xs)
    if sxx == 0:
        return None
    b = sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sxx
    residual = sum((y - my - b * (x - mx)) ** 2 for x, y in zip(xs, ys))
    return b, math.sqrt(residual / (n - 2) / sxx)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("metrics")
    parser.add_argument("--from", dest="first", type=int, default=1, help="first episode kept")
    parser.add_argument("--ticks", type=int, default=600, help="ticks of an episode not stopped")
    args = parser.parse_args()
    try:
        rows = full_episodes(args.metrics, args.first, args.ticks)
    except (OSError, KeyError, ValueError) as error:
        sys.exit(f"{args.metrics}: {error}")
    print(f"{len(rows)} full episodes from episode {args.first}")
    if not rows:
        return
    segments = sum(len(row["intentions"].split("+")) for row in rows)
    print("task     share  mean return  slope per segment (± s.e.)")
    for task in TASKS:
        counts = [row["intentions"].split("+").count(task) for row in rows]
        returns = [float(row[task]) for row in rows]
        share = sum(counts) / segments
        fit = slope(counts, returns)
        mean = sum(returns) / len(returns)
        text = "n/a" if fit is None else f"{fit[0]:+7.1f} ± {fit[1]:.1f}"
        print(f"{task:<8} {share:5.2f} {mean:12.1f}  {text}")


if __name__ == "__main__":
    main()
