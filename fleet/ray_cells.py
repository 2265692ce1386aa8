#!/usr/bin/env python3
"""Runs `peg train` on a fleet of cells that Ray keeps alive.

Starts N `peg cell` workers as Ray actors (one CPU each), spread over the cluster's nodes and
pinned there, each listening on a port of its own; writes their addresses to a file; runs
`peg train --cells-file FILE` with the arguments after `--`; and stops the fleet when training
ends, exiting with its status. A worker that dies (its Ray worker process, or the `peg cell` it
runs) is restarted by Ray on the same node and port, so it comes back at the same address, and
`peg train` reconnects to it.

Ray's token authentication is used, never turned off: RAY_AUTH_MODE=token is set unless the
environment sets it, and the token comes from RAY_AUTH_TOKEN, RAY_AUTH_TOKEN_PATH or Ray's own
file (a local cluster makes one).

    python3 fleet/ray_cells.py --cells 2 -- --episodes 100 --out runs/fleet
    python3 fleet/ray_cells.py --address auto --cells 32 --key link.key -- --episodes 5000 --out runs/fleet
"""

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading

PR_SET_PDEATHSIG = 1


def die_with_parent():
    """In the child, before exec: the kernel kills it when the worker that started it dies."""
    import ctypes

    ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)


def parse_args(argv):
    parser = argparse.ArgumentParser(
        description="peg train on cells served by Ray actors",
        usage="%(prog)s --cells N [options] -- PEG_TRAIN_ARGS...",
    )
    parser.add_argument("--cells", type=int, required=True, help="number of `peg cell` workers")
    parser.add_argument("--address", help="Ray cluster to join (e.g. auto); default: start a local one")
    parser.add_argument("--peg", default="target/release/peg", help="the peg binary, at this path on every node")
    parser.add_argument("--port", type=int, default=7100, help="first port; worker i listens on PORT + i")
    parser.add_argument("--key", help="link key file (`peg keygen`), at this path on every node; needed off one machine")
    parser.add_argument("--log-dir", help="append each worker's log to LOG_DIR/cell-I.log (default: a temporary directory)")
    parser.add_argument("--episode-ticks", help="passed to `peg cell` and `peg train`")
    parser.add_argument("--config", help="controller configuration, passed to `peg cell` and `peg train`")
    args, rest = parser.parse_known_args(argv)
    if rest[:1] == ["--"]:
        rest = rest[1:]
    if args.cells < 1:
        parser.error("--cells must be at least 1")
    if not 0 < args.port <= 65535 - args.cells:
        parser.error(f"--port {args.port}: the workers' ports must lie within 1 to 65535")
    if not os.access(args.peg, os.X_OK):
        parser.error(f"--peg {args.peg}: not an executable (build it: cargo build --release --bin peg)")
    if "--cells" in rest or "--cells-file" in rest:
        parser.error("the cells are this launcher's: do not pass --cells or --cells-file to peg train")
    return args, rest


def shared_rig_args(args):
    """What `peg cell` and `peg train` must agree on."""
    shared = []
    for flag, value in (("--episode-ticks", args.episode_ticks), ("--config", args.config)):
        if value is not None:
            shared += [flag, value]
    return shared


def main(argv):
    args, train_args = parse_args(argv)
    os.environ.setdefault("RAY_AUTH_MODE", "token")
    if os.environ["RAY_AUTH_MODE"] != "token":
        sys.exit("ray_cells: RAY_AUTH_MODE must be token: this launcher does not run Ray without authentication")
    import ray

    if args.address:
        ray.init(address=args.address)
    else:
        # A local cluster for this run: on this machine's loopback interface only.
        ray.init(num_cpus=max(os.cpu_count() or 1, args.cells), include_dashboard=False, _node_ip_address="127.0.0.1")

    log_dir = args.log_dir or tempfile.mkdtemp(prefix="peg-fleet-")
    os.makedirs(log_dir, exist_ok=True)
    cell_args = shared_rig_args(args) + (["--key", args.key] if args.key else [])

    @ray.remote(num_cpus=1, max_restarts=-1)
    class CellWorker:
        """One `peg cell`; the actor exits when its cell does, so that Ray starts both again."""

        def __init__(self, index):
            host = "127.0.0.1" if ray.util.get_node_ip_address() == "127.0.0.1" else "0.0.0.0"
            log = open(os.path.join(log_dir, f"cell-{index}.log"), "a")
            self.cell = subprocess.Popen(
                [args.peg, "cell", "--listen", f"{host}:{args.port + index}"] + cell_args,
                stdout=subprocess.PIPE,
                stderr=log,
                text=True,
                preexec_fn=die_with_parent,
            )
            first = self.cell.stdout.readline().strip()
            if not first.startswith("listening on "):
                raise RuntimeError(f"peg cell {index} did not start: {first!r} (see {log.name})")
            port = first.rsplit(":", 1)[1]
            self.address = f"{ray.util.get_node_ip_address()}:{port}"
            threading.Thread(target=self._exit_with_cell, daemon=True).start()

        def _exit_with_cell(self):
            self.cell.wait()
            os._exit(1)

        def describe(self):
            return self.address, os.getpid(), self.cell.pid

    nodes = [n["NodeID"] for n in ray.nodes() if n["Alive"] and n["Resources"].get("CPU", 0) >= 1]
    if not nodes:
        sys.exit("ray_cells: no live Ray node has a CPU for a cell")
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    # Each worker pinned to its node, so that a restart brings it back at the same address.
    workers = [
        CellWorker.options(
            name=f"peg-cell-{i}",
            scheduling_strategy=NodeAffinitySchedulingStrategy(nodes[i % len(nodes)], soft=False),
        ).remote(i)
        for i in range(args.cells)
    ]
    described = ray.get([w.describe.remote() for w in workers])
    cells_file = os.path.join(log_dir, "cells.txt")
    with open(cells_file, "w") as f:
        f.write("# peg cells served by Ray actors\n")
        for address, _, _ in described:
            f.write(f"{address}\n")
    for i, (address, worker_pid, cell_pid) in enumerate(described):
        print(f"cell {i} at {address} (ray worker pid {worker_pid}, peg cell pid {cell_pid})", flush=True)
    print(f"logs in {log_dir}", flush=True)

    train = [args.peg, "train", "--cells-file", cells_file] + shared_rig_args(args)
    train += (["--key", args.key] if args.key else []) + train_args
    status = subprocess.call(train)
    for w in workers:
        ray.kill(w, no_restart=True)
    ray.shutdown()
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
