"""The kernel's patches on a local Dask cluster against the local process pool, same run.

For each variant, two fresh processes filter the normal field (``k = 1``) of the same mesh:
one with 2 local worker processes, one as the client of a Dask scheduler with 2
single-threaded ``dask worker --no-nanny`` processes started for it. Printed: the filter's
seconds and their ratio, the bytes that crossed loopback during the filter per vertex, the
client's and the workers' peak memory, the largest difference of R² (relative to its
maximum), and the scheduler's cost per task (no-op tasks through the same seam), from which
the model for a larger cluster is worked out. Usage::

    python benchmarks/cluster.py                                  # the 1.34M scan, t = 10 h²
    python benchmarks/cluster.py --mesh bunny.obj --variants paper
"""

from __future__ import annotations

import argparse
import json
import pickle
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))


def loopback_bytes() -> int:
    """Bytes sent on the loopback interface so far (each byte crosses it once)."""
    for line in Path("/proc/net/dev").read_text().splitlines():
        name, _, counters = line.partition(":")
        if name.strip() == "lo":
            return int(counters.split()[8])
    return 0


def case(where: str, mesh: str, t_edge: float, variant: str, out: str) -> dict:
    import numpy as np
    from run import load

    from pymeshlab_filters import engine
    from pymeshlab_filters.engine import parallel

    vertices, faces, normals = load(mesh)
    h = engine.mean_edge_length(vertices, faces)
    t = t_edge * h * h
    client = parallel.cluster(where) if where != "local" else None
    if client is not None:
        client.wait_for_workers(2, timeout=60)
    started = time.perf_counter()
    solver = engine.MahfSolver(vertices, faces, normals, workers=client or 2)
    setup = time.perf_counter() - started
    totals = []
    sent = loopback_bytes()
    started = time.perf_counter()
    response = solver.responses({"n": normals}, t, 1, variant=variant,
                                progress=lambda done, total: totals.append(total)
                                )["n", float(t), 1]
    filtering = time.perf_counter() - started
    sent = loopback_bytes() - sent
    np.save(out, engine.squared_modulus(response))
    del response
    result = {"vertices": len(vertices), "setup_s": setup, "filter_s": filtering,
              "patches": totals[-1] if totals else 0, "loopback_bytes": sent,
              "client_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    if client is None:
        result["children_mb"] = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        return result
    peaks = client.run(lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    result["worker_mb"] = max(peaks.values())
    # what is scattered to every worker once: the solver (points, frames, operator, tree)
    result["context_bytes"] = len(pickle.dumps(solver, protocol=5))
    # the scheduler's cost per task: no-op tasks through the same seam, one item each
    items = list(range(2000))
    started = time.perf_counter()
    for _ in parallel._map_cluster(_noop, None, items, client, in_flight=8, per_task=1):
        pass
    result["task_s"] = (time.perf_counter() - started) / len(items)
    return result


def _noop(context: object, item: int) -> int:
    return item


def run_case(where: str, mesh: str, t: float, variant: str, out: str) -> dict:
    done = subprocess.run([sys.executable, __file__, "--case", where, mesh, str(t), variant,
                           out], capture_output=True, text=True, cwd=HERE)
    if done.returncode:
        raise SystemExit(f"{where} {variant} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def start_cluster(folder: Path) -> tuple[str, list[subprocess.Popen]]:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    dask = str(Path(sys.executable).parent / "dask")
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "cwd": folder}
    processes = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port",
                                   str(port), "--no-dashboard"], **quiet)]
    processes += [subprocess.Popen([dask, "worker", address, "--nthreads", "1", "--no-nanny",
                                    "--no-dashboard", "--local-directory", str(folder)],
                                   **quiet) for _ in range(2)]
    return address, processes


def model(paper: dict, cluster: dict) -> None:
    """The time for 100M vertices on 32 machines like this one, from what was measured."""
    threads = 2
    n = paper["vertices"]
    per_vertex = cluster["filter_s"] * threads / n         # thread-seconds a vertex, all in
    per_patch = cluster["filter_s"] * threads / max(1, cluster["patches"])
    task = cluster["task_s"]
    big, machines = 100e6, 32
    filter_s = big * per_vertex / (machines * threads)
    context_gb = cluster["context_bytes"] / n * big / 2**30
    setup_s = paper["setup_s"] / n * big
    print(f"\nmodel: {per_vertex * 1e6:.0f} µs a vertex a thread (on the cluster, in all), "
          f"{per_patch * 1e3:.1f} ms a patch, {task * 1e3:.2f} ms of scheduler a task")
    print(f"  100M vertices, {machines} machines x {threads} threads: filter "
          f"{filter_s / 60:.1f} min; the scheduler stays under 5% of the work with at least "
          f"{max(1, 20 * task / per_patch):.1f} patches a task (the seam puts "
          f"{big / 64 / (8 * machines * threads):,.0f} in each: 8 tasks a thread)")
    print(f"  where it stops holding: the client's set-up ({setup_s / 60:.0f} min and the "
          f"whole mesh's operator, on one machine) and the context every worker gets "
          f"({cluster['context_bytes'] / n:.0f} bytes a vertex: {context_gb:.0f} GiB at 100M, "
          f"more than a 24 GiB machine holds)")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mesh", default="rangemaps/face000.ply@2")
    parser.add_argument("--t", type=float, default=10.0)
    parser.add_argument("--variants", nargs="+", default=["paper", "laguerre"],
                        choices=("paper", "laguerre"))
    parser.add_argument("--case", nargs=5, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.case:
        where, mesh, t, variant, out = args.case
        print(json.dumps(case(where, mesh, float(t), variant, out)))
        return 0
    import numpy as np

    header = (f"{'variant':<9}{'N':>10}{'local s':>9}{'cluster s':>10}{'ratio':>7}"
              f"{'bytes/vertex':>13}{'client MB':>10}{'worker MB':>10}{'local MB':>9}"
              f"{'max dR2':>9}")
    print(header)
    print("-" * len(header))
    measured = {}
    with tempfile.TemporaryDirectory() as folder:
        for variant in args.variants:
            local = run_case("local", args.mesh, args.t, variant, f"{folder}/local.npy")
            address, processes = start_cluster(Path(folder))
            try:
                remote = run_case(address, args.mesh, args.t, variant, f"{folder}/remote.npy")
            finally:
                for process in processes:
                    process.kill()
                    process.wait()
            a, b = np.load(f"{folder}/local.npy"), np.load(f"{folder}/remote.npy")
            difference = float(np.abs(a - b).max() / np.abs(a).max())
            measured[variant] = (local, remote)
            print(f"{variant:<9}{local['vertices']:>10,}{local['filter_s']:>9.1f}"
                  f"{remote['filter_s']:>10.1f}{remote['filter_s'] / local['filter_s']:>7.2f}"
                  f"{remote['loopback_bytes'] / remote['vertices']:>13.0f}"
                  f"{remote['client_mb']:>10.0f}{remote['worker_mb']:>10.0f}"
                  f"{max(local['client_mb'], local['children_mb']):>9.0f}"
                  f"{difference:>9.1e}", flush=True)
    if "paper" in measured:
        model(*measured["paper"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
