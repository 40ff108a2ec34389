"""The partitioned kernel on local Dask clusters against the local process pool, same run.

For each variant, fresh processes filter the normal field (``k = 1``) of the same mesh (MHW:
its normals): one with 2 local worker processes, then one for each count of
single-threaded ``dask worker --no-nanny --memory-limit`` processes started for it, as the
client of their scheduler, the mesh partitioned over them. Printed per run: set-up plus
filter seconds and their ratio to the local run's, the bytes that crossed loopback (Dask's
traffic) and the partitions' files (a shared disk's traffic) per vertex, the client's, the
largest worker's and the local run's peak memory and their ratios, and the largest
difference of R² (relative to its maximum); then the model for 100M vertices on 32
machines. Usage::

    python benchmarks/cluster.py                          # the 1.34M scan, t = 10 h², 2 and 4
    python benchmarks/cluster.py --mesh bunny.obj --variants paper --workers 2 4 8
    python benchmarks/cluster.py --variants paper --workers 2 --repeat 3   # rounds side by side
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import statistics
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

    from pymeshlab_filters import engine
    from pymeshlab_filters.engine import parallel

    # the mesh as arrays (prepared in another process): the peaks are the filter's own
    start_mb = resident_mb()
    with np.load(mesh) as arrays:
        vertices, faces, normals = arrays["vertices"], arrays["faces"], arrays["normals"]
    h = engine.mean_edge_length(vertices, faces)
    t = t_edge * h * h
    client = parallel.cluster(where) if where != "local" else None
    folder = tempfile.mkdtemp(prefix="mahf-bench-") if client is not None else None
    loaded_mb = resident_mb()
    idle_mb = max(client.run(resident_mb).values()) if client is not None else 0.0
    sent = loopback_bytes()
    cpu = cpu_seconds(client)
    started = time.perf_counter()
    serves = "rows" if variant == "paper" else "diffusion"
    solver = engine.MahfSolver(vertices, faces, normals, workers=client or 2,
                               **({"directory": folder, "t_max": t, "serves": serves}
                                  if client else {}))
    setup = time.perf_counter() - started
    totals = []
    setup_sent = loopback_bytes() - sent
    started = time.perf_counter()
    if variant == "mhw":
        response = solver.mhw(normals, t)
        r2 = (response ** 2).sum(axis=1)
    else:
        response = solver.responses({"n": normals}, t, 1, variant=variant,
                                    progress=lambda done, total: totals.append(total)
                                    )["n", float(t), 1]
        r2 = engine.squared_modulus(response)
    filtering = time.perf_counter() - started
    sent = loopback_bytes() - sent
    cpu = {where: spent - cpu[where] for where, spent in cpu_seconds(client).items()}
    np.save(out, r2)
    del response
    result = {"vertices": len(vertices), "setup_s": setup, "filter_s": filtering,
              "patches": totals[-1] if totals else 0, "loopback_bytes": sent,
              "setup_bytes": setup_sent, "loaded_mb": loaded_mb, "idle_mb": idle_mb,
              "start_mb": start_mb, "client_cpu_s": cpu.pop("client"),
              "workers_cpu_s": sum(cpu.values()),
              "client_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    if client is None:
        result["children_mb"] = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        return result
    peaks = client.run(lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    result["worker_mb"] = max(peaks.values())
    result["workers"] = len(peaks)
    # what the partitions' files hold (a shared disk's traffic), per vertex of the mesh
    result["file_bytes"] = sum(f.stat().st_size for f in Path(folder).rglob("part*.npz"))
    result["parts"] = solver.kernel.parts
    result["margins"] = [round(m / h, 1) for m in solver.kernel.margins]
    result["taken"], result["extra"] = solver.kernel.taken, len(solver.kernel.extra)
    # counted where the partitions are (gathering them would bring them all to the client)
    result["region_vertices"] = max(client.gather([
        solver.kernel.homes.submit(p, _region_vertices, solver.kernel.part(p))
        for p in range(solver.kernel.parts)]))
    return result


def seconds(run: dict) -> float:
    """A run's set-up plus filter seconds."""
    return run["setup_s"] + run["filter_s"]


def cpu_seconds(client: object) -> dict[str, float]:
    """Processor seconds (user and system) spent so far by this process (``client``), its
    children (the local run's pool: those it has waited for) and every Dask worker."""
    def spent(who: int = resource.RUSAGE_SELF) -> float:
        usage = resource.getrusage(who)
        return usage.ru_utime + usage.ru_stime

    seconds = {"client": spent(), "children": spent(resource.RUSAGE_CHILDREN)}
    if client is not None:
        seconds.update(client.run(spent))
    return seconds


def _region_vertices(part: object) -> int:
    return len(part.nodes.region.ids)


def resident_mb() -> float:
    """This process's resident memory now, MB."""
    return int(Path("/proc/self/statm").read_text().split()[1]) * 4096 / 2**20


def prepare(mesh: str, out: str) -> None:
    """``NAME`` or ``NAME@K`` loaded as ``run.load`` loads it, saved as arrays."""
    import numpy as np
    from run import load

    vertices, faces, normals = load(mesh)
    np.savez(out, vertices=vertices, faces=faces, normals=normals)


def run_case(where: str, mesh: str, t: float, variant: str, out: str) -> dict:
    done = subprocess.run([sys.executable, __file__, "--case", where, mesh, str(t), variant,
                           out], capture_output=True, text=True, cwd=HERE)
    if done.returncode:
        raise SystemExit(f"{where} {variant} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def start_cluster(folder: Path, workers: int, memory_limit: str
                  ) -> tuple[str, list[subprocess.Popen]]:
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
                                    "--no-dashboard", "--memory-limit", memory_limit,
                                    "--local-directory", str(folder)], **quiet)
                  for _ in range(workers)]
    from distributed import Client

    with Client(address, timeout=30) as client:
        client.wait_for_workers(workers, timeout=120)
    return address, processes


def model(local: dict, runs: dict[int, dict]) -> None:
    """100M vertices on 32 machines of 2 threads like this one, from what was measured with
    the most workers: thread-seconds a vertex (set-up and filter), a worker's memory above
    its idle process per vertex of its partition, the client's above its loaded arrays per
    vertex of the mesh; partitions as deep as here in edges (a square patch of surface)."""
    most = max(runs)
    run = runs[most]
    n = run["vertices"]
    big, machines, threads = 100e6, 32, 2
    per_vertex = (run["setup_s"] + run["filter_s"]) * min(most, 2) / n
    total_s = big * per_vertex / (machines * threads)
    worker_b = (run["worker_mb"] - run["idle_mb"]) * 2**20 / run["region_vertices"]
    core = n / run["parts"]
    depth = (math.sqrt(run["region_vertices"]) - math.sqrt(core)) / 2   # in spacings
    big_core = big / (machines * threads)
    big_region = (math.sqrt(big_core) + 2 * depth) ** 2
    worker_gb = (run["idle_mb"] * 2**20 + worker_b * big_region) / 2**30
    client_b = (run["client_mb"] - run["loaded_mb"]) * 2**20 / n
    arrays_b = (run["loaded_mb"] - run["start_mb"]) * 2**20 / n
    client_gb = (run["start_mb"] * 2**20 + (arrays_b + client_b) * big) / 2**30
    print(f"\nmodel from {most} workers: {per_vertex * 1e6:.0f} µs of a thread a vertex "
          f"(set-up and filter), a worker {worker_b:.0f} B a vertex of its partition "
          f"({run['region_vertices']:,} for a core of {core:,.0f}), the client {client_b:.0f} "
          f"B a vertex above its arrays; 100M vertices on {machines} machines x {threads} "
          f"threads: {total_s / 60:.1f} min, each worker about {worker_gb:.1f} GiB (a core of "
          f"{big_core / 1e6:.2f}M vertices, {big_region / 1e6:.2f}M with its margin), the "
          f"client about {client_gb:.0f} GiB")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mesh", default="rangemaps/face000.ply@2")
    parser.add_argument("--t", type=float, default=10.0)
    parser.add_argument("--variants", nargs="+", default=["paper", "laguerre"],
                        choices=("paper", "laguerre", "mhw"))
    parser.add_argument("--workers", nargs="+", type=int, default=[2, 4])
    parser.add_argument("--memory-limit", default="4GiB")
    parser.add_argument("--repeat", type=int, default=1,
                        help="rounds of a local run and a run per worker count; the fastest "
                             "of each is reported, and each round's ratio")
    parser.add_argument("--case", nargs=5, help=argparse.SUPPRESS)
    parser.add_argument("--prepare", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.prepare:
        prepare(*args.prepare)
        return 0
    if args.case:
        where, mesh, t, variant, out = args.case
        print(json.dumps(case(where, mesh, float(t), variant, out)))
        return 0
    import numpy as np

    header = (f"{'variant':<9}{'N':>10}{'workers':>8}{'local s':>9}{'cluster s':>10}"
              f"{'ratio':>7}{'wire B/v':>9}{'file B/v':>9}{'client MB':>10}{'worker MB':>10}"
              f"{'local MB':>9}{'client':>7}{'worker':>7}{'max dR2':>9}")
    print(header)
    print("-" * len(header))
    with tempfile.TemporaryDirectory() as folder:
        mesh = f"{folder}/mesh.npz"
        subprocess.run([sys.executable, __file__, "--prepare", args.mesh, mesh], check=True,
                       cwd=HERE)
        for variant in args.variants:
            # rounds of one local run then one run per worker count, so that each cluster
            # run has a local run beside it in time (this machine's speed drifts by 10-20%
            # between minutes); each count is reported with the fastest of its runs and of
            # the local runs, and the ratio of each round
            locals_, remotes = [], {count: [] for count in args.workers}
            differences = dict.fromkeys(args.workers, 0.0)
            for _ in range(args.repeat):
                locals_.append(run_case("local", mesh, args.t, variant, f"{folder}/local.npy"))
                for count in args.workers:
                    address, processes = start_cluster(Path(folder), count, args.memory_limit)
                    try:
                        remotes[count].append(run_case(address, mesh, args.t, variant,
                                                       f"{folder}/remote.npy"))
                    finally:
                        for process in processes:
                            process.kill()
                            process.wait()
                    a, b = np.load(f"{folder}/local.npy"), np.load(f"{folder}/remote.npy")
                    differences[count] = max(differences[count],
                                             float(np.abs(a - b).max() / np.abs(a).max()))
            local = min(locals_, key=seconds)
            local_mb = max(max(run["client_mb"], run["children_mb"]) for run in locals_)
            runs = {}
            for count in args.workers:
                remote = min(remotes[count], key=seconds)
                # the largest peaks of the runs
                remote = {**remote, **{key: max(run[key] for run in remotes[count])
                                       for key in ("client_mb", "worker_mb")}}
                runs[count] = remote
                local_s, remote_s = seconds(local), seconds(remote)
                n, difference = remote["vertices"], differences[count]
                print(f"{variant:<9}{n:>10,}{count:>8}{local_s:>9.1f}{remote_s:>10.1f}"
                      f"{remote_s / local_s:>7.2f}{remote['loopback_bytes'] / n:>9.0f}"
                      f"{remote['file_bytes'] / n:>9.0f}{remote['client_mb']:>10.0f}"
                      f"{remote['worker_mb']:>10.0f}{local_mb:>9.0f}"
                      f"{remote['client_mb'] / local_mb:>7.2f}"
                      f"{remote['worker_mb'] / local_mb:>7.2f}{difference:>9.1e}", flush=True)
                print(f"    set-up {local['setup_s']:.1f} / {remote['setup_s']:.1f} s, "
                      f"filter {local['filter_s']:.1f} / {remote['filter_s']:.1f} s, "
                      f"{remote['parts']} partitions, margins (h) {remote['margins']}, "
                      f"clusters taken by another {remote['taken']}, partitions of their own "
                      f"{remote['extra']}; "
                      f"processor s (client + workers) {local['client_cpu_s']:.0f} + "
                      f"{local['workers_cpu_s']:.0f} / {remote['client_cpu_s']:.0f} + "
                      f"{remote['workers_cpu_s']:.0f}", flush=True)
                if args.repeat > 1:
                    rounds = [seconds(r) / seconds(lo)
                              for lo, r in zip(locals_, remotes[count], strict=True)]
                    print(f"    {args.repeat} rounds: local s "
                          f"{', '.join(f'{seconds(lo):.1f}' for lo in locals_)}; cluster s "
                          f"{', '.join(f'{seconds(r):.1f}' for r in remotes[count])}; ratio "
                          f"each round {', '.join(f'{x:.2f}' for x in rounds)} (median "
                          f"{statistics.median(rounds):.2f})", flush=True)
            if variant == "paper":
                model(local, runs)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
