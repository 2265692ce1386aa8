"""Which of the controller's wrench limits each wrench stop in a replay log crossed.

Usage: python3 stops.py REPLAY.log [...] [--force-limit N] [--torque-limit NM] [--skip K]

Reads the log's format (`offboard/learner/src/replay_log.rs`: PEGRPLY2, then records of
length, CRC-32 and a postcard payload) and, for every terminal step (a wrench stop: the time
limit's end is not terminal), the wrist force and torque features of the observation that
ended it (`offboard/src/features.rs`: per tick, force ÷ 50 N at features 21-23 and torque ÷
5 N·m at 24-26, three ticks stacked). The largest of the three ticks is the reading that
crossed. Prints how many stops crossed the force limit, the torque limit, or both, and
the deciles of the (force, torque) pairs. `--skip K` leaves out each log's first K stops: a
training run's log begins with the data it reloaded.
"""
import argparse
import collections
import struct
import zlib

FEATURES = 62
FORCE = slice(21, 24)
TORQUE = slice(24, 27)
FORCE_SCALE, TORQUE_SCALE = 50.0, 5.0


def varint(buf, i):
    value = shift = 0
    while True:
        byte = buf[i]
        i += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if byte < 0x80:
            return value, i


def floats(buf, i):
    n, i = varint(buf, i)
    return struct.unpack_from(f"<{n}f", buf, i), i + 4 * n


def terminal_observations(path):
    """The next observation of every terminal step in the log, in order."""
    buf = open(path, "rb").read()
    if buf[:8] != b"PEGRPLY2":
        raise SystemExit(f"{path}: not a version-2 replay log")
    i = 8
    while i + 8 <= len(buf):
        length, crc = struct.unpack_from("<II", buf, i)
        payload = buf[i + 8 : i + 8 + length]
        i += 8 + length
        if len(payload) < length or zlib.crc32(payload) != crc:
            break  # a torn tail, as the log's own reader cuts it
        variant, j = varint(payload, 0)
        _episode, j = varint(payload, j)
        if variant == 0:  # Start
            continue
        _action, j = floats(payload, j)
        j += 4  # log_behaviour
        _rewards, j = floats(payload, j)
        terminal = payload[j]
        j += 2  # terminal, last
        next_observation, _ = floats(payload, j)
        if terminal:
            yield next_observation


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("logs", nargs="+")
    parser.add_argument("--force-limit", type=float, default=15.0)
    parser.add_argument("--torque-limit", type=float, default=2.0)
    parser.add_argument("--skip", type=int, default=0, metavar="K", help="leave out each log's first K stops")
    args = parser.parse_args()
    for path in args.logs:
        kinds = collections.Counter()
        readings = []
        for n, obs in enumerate(terminal_observations(path)):
            if n < args.skip:
                continue
            ticks = [obs[k * FEATURES : (k + 1) * FEATURES] for k in range(len(obs) // FEATURES)]
            force = max(abs(x) * FORCE_SCALE for t in ticks for x in t[FORCE])
            torque = max(abs(x) * TORQUE_SCALE for t in ticks for x in t[TORQUE])
            crossed = [name for name, over in [("force", force > args.force_limit), ("torque", torque > args.torque_limit)] if over]
            kinds["+".join(crossed) or "neither"] += 1
            readings.append((round(force, 1), round(torque, 2)))
        readings.sort()
        deciles = [readings[min(len(readings) - 1, k * len(readings) // 10)] for k in range(11)] if readings else []
        print(f"{path}: {sum(kinds.values())} stops, {dict(kinds)}")
        print(f"  (force N, torque N·m) by force, deciles: {deciles}")


if __name__ == "__main__":
    main()
