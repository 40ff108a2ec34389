"""The service's limits, tried as an attacker would: work bounded by the input's size, no 500
for any upload, the API process's memory, slow clients, races, disk, and the status codes that
tell a client what to do."""

from __future__ import annotations

import asyncio
import io
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import time
import zipfile
import zlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest
from conftest import SAMPLES, LocalClient
from helpers import (
    OBJ,
    free_port,
    png_header,
    problem_of,
    sphere_obj,
    start_service,
    stop_service,
    wait_done,
    wait_for,
)

from service.app import create_app
from service.config import Settings
from service.runner import engine_workers, process_start, stop_orphan


@pytest.fixture
def server(tmp_path, request):
    env = getattr(request, "param", {})
    port = free_port()
    process = start_service(tmp_path / "data", port, **env)
    yield f"http://127.0.0.1:{port}", process, tmp_path / "data"
    stop_service(process)


# -- 2. work bounded by the input's size ---------------------------------------------------

BOUNDED = {
    "property-less elements": (
        "m.ply", b"ply\nformat binary_little_endian 1.0\n"
        + b"".join(b"element e%d 2147483647\n" % i for i in range(8))
        + b"element vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
          b"end_header\n" + bytes(36), 413, "2147483647 'e0' elements"),
    "property-less element under the cap": (
        "m.ply", b"ply\nformat binary_little_endian 1.0\nelement e 1000\n"
        b"element vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
        b"end_header\n" + bytes(36), 400, "element 'e' has no properties"),
    "a million mtllib lines": ("m.obj", b"mtllib m.mtl\n" * 1_000_000 + OBJ, 400,
                               "m.obj refers to material library 'm.mtl', which is not in "
                               "the upload"),
    "mtllib naming the mesh": ("m.obj", b"mtllib m.obj\n" * 1_000_000 + OBJ, 400,
                               "m.obj uses 'm.obj' as a material library; that must be a "
                               "material library (.mtl)"),
    "a 19 MiB face line": ("m.obj", OBJ + b"f" + b" 1" * (19 << 19) + b"\n", 400,
                           "is longer than 8192 bytes"),
    "a long line without a newline": ("m.obj", OBJ + b"#" * (1 << 20), 400,
                                      "is longer than 8192 bytes"),
}


@pytest.mark.parametrize("case", sorted(BOUNDED))
def test_tiny_or_repetitive_inputs_are_refused_before_any_loading(client, case):
    name, data, status, message = BOUNDED[case]
    detail = problem_of(client.post("/v1/jobs", files=[("files", (name, data))]), status)
    assert message in detail
    assert client.get("/healthz").json()["queued"] == 0


def test_loading_has_its_own_short_time_limit(tmp_path):
    settings = Settings(data_dir=tmp_path / "d", load_time_limit_s=0.05)
    with LocalClient(create_app(settings)) as client:
        job = client.post("/v1/jobs", files=[("files", ("bunny.obj", (
            SAMPLES / "bunny.obj").read_bytes()))]).json()
        done = wait_done(client, job["job_id"])
        assert done["state"] == "failed"
        assert "took longer than 0.05 s (the limit for loading)" in done["error"]


# -- 3. no 500 for any upload --------------------------------------------------------------

def _zip(name: str, data: bytes, method: int = zipfile.ZIP_DEFLATED) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", method) as archive:
        info = zipfile.ZipInfo(name)
        info.compress_type = method
        archive.writestr(info, data)
    return buffer.getvalue()


def _corrupt(data: bytes, after: bytes, fill: bytes) -> bytes:
    at = data.index(after) + len(after) + 4
    return data[:at] + fill * 24 + data[at + 24:]


def _png_with(chunk_type: bytes, payload: bytes) -> bytes:
    good = png_header(4, 4)
    chunk = chunk_type + payload
    extra = struct.pack(">I", len(payload)) + chunk + struct.pack(">I", zlib.crc32(chunk))
    return good[:33] + extra + good[33:]


def _utf8_flagged_invalid_name() -> bytes:
    data = _zip("m\u00e9.obj", OBJ)
    return data.replace("m\u00e9.obj".encode(), b"m\xff\xfe.obj")


BOMB = zlib.compress(b"\0" * (64 << 20), 9)
NO_500 = {
    "corrupt deflate member": ([("files", ("a.zip", _corrupt(_zip("m.obj", OBJ * 4), b"m.obj",
                                                             b"\xff")))], 400),
    "corrupt lzma member": ([("files", ("a.zip", _corrupt(_zip("m.obj", OBJ * 4,
                                                               zipfile.ZIP_LZMA), b"m.obj",
                                                          b"\x00")))], 400),
    "invalid utf-8 name": ([("files", ("a.zip", _utf8_flagged_invalid_name()))], 400),
    "member named dot": ([("files", ("a.zip", _zip(".", OBJ)))], 400),
    "member named empty": ([("files", ("a.zip", _zip("", OBJ)))], 400),
    "name over 255 bytes": ([("files", ("a.zip", _zip("é" * 130 + ".obj", OBJ)))], 400),
    "upload name over 255 bytes": ([("files", ("é" * 130 + ".obj", OBJ))], 400),
    "png zTXt bomb": ([("files", ("m.obj", OBJ)), ("files", ("t.png", _png_with(
        b"zTXt", b"k\0\0" + BOMB)))], 400),
    "png iCCP bomb": ([("files", ("m.obj", OBJ)), ("files", ("t.png", _png_with(
        b"iCCP", b"p\0\0" + BOMB)))], 400),
}


@pytest.mark.parametrize("case", sorted(NO_500))
def test_odd_uploads_get_a_4xx_problem(client, case):
    files, status = NO_500[case]
    detail = problem_of(client.post("/v1/filter", files=files), status)
    assert str(client.data_dir) not in detail


def test_deeply_nested_params_are_422(client):
    detail = problem_of(client.post("/v1/filter", files=[("files", ("m.obj", OBJ))],
                                    data={"params": "[" * 60_000}), 422)
    assert "not valid JSON" in detail
    detail = problem_of(client.post("/v1/filter", files=[("files", ("m.obj", OBJ))],
                                    data={"params": " " * 70_000}), 413)
    assert "params is longer than 65536 bytes" in detail


def test_t_is_a_number_or_a_list(client):
    for t in (3, [3], [3, 4]):
        response = client.post("/v1/filter", files=[("files", ("m.obj", OBJ))],
                               data={"params": json.dumps({"t": t})})
        assert response.status_code == 200, response.text
        assert len(response.headers["x-mahf-t"].split(",")) == len(t if isinstance(t, list)
                                                                    else [t])


# -- 4. the API process's memory -----------------------------------------------------------

def high_water_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmHWM")


@pytest.mark.slow
def test_a_100_mib_part_does_not_grow_the_api_process(server):
    base, process, data_dir = server
    httpx.post(f"{base}/v1/jobs", files=[("files", ("m.obj", OBJ))], timeout=60)  # warm up
    before = high_water_mib(process.pid)

    def parts():
        yield b"--B\r\nContent-Disposition: form-data; name=\"files\"; filename=\"m.obj\"\r\n\r\n"
        yield b"mtllib m.mtl\n" + OBJ
        yield (b"\r\n--B\r\nContent-Disposition: form-data; name=\"files\"; "
               b"filename=\"m.mtl\"\r\n\r\n")
        for _ in range(100):
            yield b"\n" * (1 << 20)
        yield b"\r\n--B--\r\n"

    response = httpx.post(f"{base}/v1/jobs", content=parts(), timeout=120,
                          headers={"Content-Type": "multipart/form-data; boundary=B"})
    detail = problem_of(response, 413)
    assert "material library 'm.mtl' is larger than 16 MiB" in detail
    grown = high_water_mib(process.pid) - before
    print(f"API process VmHWM grew by {grown:.1f} MiB for a 100 MiB part")
    assert grown < 16
    assert len(list((data_dir / "jobs").iterdir())) == 1      # the refused upload left nothing


@pytest.mark.slow
# -- 5. under pressure ---------------------------------------------------------------------

@pytest.mark.parametrize("server", [{"workers": "1", "slot_wait_s": "120"}], indirect=True)
def test_health_answers_while_45_slow_requests_wait_for_a_worker(server):
    base, _, _ = server
    bunny = (SAMPLES / "bunny.obj").read_bytes()

    async def flood() -> list[float]:
        async with httpx.AsyncClient(timeout=300) as slow, httpx.AsyncClient(timeout=30) as fast:
            pending = [asyncio.create_task(slow.post(
                f"{base}/v1/filter", files=[("files", ("bunny.obj", bunny))],
                data={"params": '{"t": 5}'})) for _ in range(45)]
            await asyncio.sleep(3.0)    # the uploads are in; one computes, 44 wait
            latencies = []
            for _ in range(20):
                started = time.perf_counter()
                assert (await fast.get(f"{base}/healthz")).status_code == 200
                latencies.append(time.perf_counter() - started)
                await asyncio.sleep(0.1)
            for task in pending:
                task.cancel()
            await asyncio.gather(*pending, return_exceptions=True)
            return latencies

    latencies = asyncio.run(flood())
    print(f"/healthz under 45 queued /v1/filter: max {max(latencies) * 1000:.0f} ms")
    assert max(latencies) < 1.0


def test_concurrent_deletes_of_one_job_never_500(client):
    job = client.post("/v1/jobs", files=[("files", ("bunny.obj", (
        SAMPLES / "bunny.obj").read_bytes()))], data={"params": '{"t": 30}'}).json()
    with ThreadPoolExecutor(16) as pool:
        statuses = list(pool.map(lambda _: client.delete(f"/v1/jobs/{job['job_id']}")
                                 .status_code, range(32)))
    assert set(statuses) <= {200, 204, 404} and 200 in statuses, statuses


def test_sizing_a_job_folder_while_it_is_removed_never_raises(tmp_path):
    """The race behind a 500 seen in CI: a cancelled job's size is taken while a concurrent
    DELETE removes its folder. Walked 3,000 times under churn (the former rglob raised
    FileNotFoundError on about one walk in six here)."""
    import shutil
    import threading

    from service.store import _tree_size
    stop, errors = threading.Event(), []

    def churn():
        while not stop.is_set():
            for sub in ("a", "a/b", "a/b/c"):
                (tmp_path / sub).mkdir(parents=True, exist_ok=True)
                (tmp_path / sub / "part").write_bytes(b"x" * 10)
            shutil.rmtree(tmp_path / "a", ignore_errors=True)

    thread = threading.Thread(target=churn)
    thread.start()
    sizes = set()
    try:
        for _ in range(3000):
            try:
                sizes.add(_tree_size(tmp_path))
            except OSError as error:
                errors.append(error)
    finally:
        stop.set()
        thread.join()
    assert errors == [] and sizes <= {0, 10, 20, 30}, (errors[:1], sizes)
    assert _tree_size(tmp_path / "gone") == 0


def test_a_reused_pid_is_never_killed():
    sleeper = subprocess.Popen(["sleep", "30"])
    try:
        start_time = process_start(sleeper.pid)
        assert start_time is not None
        assert not stop_orphan(sleeper.pid, start_time + 1)   # same pid, another process
        time.sleep(0.2)
        assert sleeper.poll() is None
        assert stop_orphan(sleeper.pid, start_time)
        assert sleeper.wait(timeout=10) == -9
    finally:
        sleeper.kill()


def _descendants(pid: int) -> dict[int, int | None]:
    """The processes below ``pid`` (children, theirs, ...), with their start times."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            parent = int(stat.read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(parent, []).append(int(stat.parent.name))
    found, stack = {}, [pid]
    while stack:
        for child in children.get(stack.pop(), []):
            found[child] = process_start(child)
            stack.append(child)
    return found


@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGTERM], ids=["killed", "stopped"])
def test_a_killed_or_stopped_service_leaves_no_process_behind(server, how):
    """Computations and upload checks are the fork server's children, and the fork server
    lives while any of them does: a killed (or even a cleanly stopped) service left its fork
    server, an upload checker and the resource tracker running. They end with it now."""
    base, process, _ = server
    job = httpx.post(f"{base}/v1/jobs", files=[("files", ("bunny.obj", (
        SAMPLES / "bunny.obj").read_bytes()))], data={"params": json.dumps({"t": [60]})},
        timeout=60).json()
    deadline = time.monotonic() + 60
    while httpx.get(f"{base}/v1/jobs/{job['job_id']}", timeout=10).json()["state"] != "running":
        assert time.monotonic() < deadline
        time.sleep(0.1)
    # fork server, resource tracker, the computation and its workers (each upload check is a
    # process that ends with its check): the job is marked running just before its process
    # is forked, so the tree is awaited
    while len(below := _descendants(process.pid)) < 3:
        assert time.monotonic() < deadline, below
        time.sleep(0.05)
    process.send_signal(how)
    process.wait(timeout=30)
    deadline = time.monotonic() + 10
    while (alive := [p for p, start in below.items() if start and process_start(p) == start]):
        assert time.monotonic() < deadline, f"still running: {alive}"
        time.sleep(0.1)


@pytest.mark.slow
@pytest.mark.parametrize("server", [{"header_timeout_s": "1", "body_timeout_s": "1"}],
                         indirect=True)
def test_slow_clients_are_cut_off(server):
    base, _, _ = server
    port = int(base.rsplit(":", 1)[1])
    # partial headers: closed by the server after the header timeout
    with socket.create_connection(("127.0.0.1", port)) as partial:
        partial.sendall(b"GET /healthz HTTP/1.1\r\nHost: localhost\r\n")
        partial.settimeout(10)
        started = time.monotonic()
        assert partial.recv(100) == b""
        assert 0.8 < time.monotonic() - started < 5
    # a body shorter than its Content-Length: 408 after the body timeout
    with socket.create_connection(("127.0.0.1", port)) as stalled:
        stalled.sendall(b"POST /v1/jobs HTTP/1.1\r\nHost: localhost\r\nContent-Length: 1000\r\n"
                        b"Content-Type: multipart/form-data; boundary=B\r\n\r\n--B\r\n")
        stalled.settimeout(10)
        answer = b""
        while chunk := stalled.recv(2000):
            answer += chunk
        assert answer.startswith(b"HTTP/1.1 408"), answer[:200]
        assert b"stalled for more than 1 s" in answer
    assert httpx.get(f"{base}/healthz").status_code == 200


@pytest.mark.slow
@pytest.mark.parametrize("server", [{"max_upload_bytes": "100000"}], indirect=True)
def test_a_chunked_body_over_the_limit_is_413(server):
    base, _, _ = server

    def parts():
        yield b"--B\r\nContent-Disposition: form-data; name=\"files\"; filename=\"m.obj\"\r\n\r\n"
        for _ in range(50):
            yield b"# padding\n" * 1000

    response = httpx.post(f"{base}/v1/jobs", content=parts(), timeout=60,
                          headers={"Content-Type": "multipart/form-data; boundary=B"})
    assert "content-length" not in response.request.headers
    problem_of(response, 413)


def test_links_never_echo_the_host_header(tmp_path):
    for public, prefix in ((None, "/v1/jobs/"), ("https://mahf.example/api",
                                                 "https://mahf.example/api/v1/jobs/")):
        # any Host served (MAHF_ALLOWED_HOSTS=["*"]), as behind a proxy that rewrites it
        settings = Settings(data_dir=tmp_path / f"d{bool(public)}", public_url=public,
                            allowed_hosts=["*"])
        with LocalClient(create_app(settings)) as client:
            response = client.post("/v1/jobs", files=[("files", ("ball.obj", OBJ))],
                                   headers={"Host": "attacker.example"})
            assert response.status_code == 202
            assert response.headers["location"].startswith(prefix)
            done = wait_done(client, response.json()["job_id"])
            assert done["result"].startswith(prefix) and "attacker" not in done["result"]


def test_finished_jobs_keep_only_their_result_and_a_full_store_refuses_with_507(tmp_path):
    settings = Settings(data_dir=tmp_path / "d", max_upload_bytes=200_000,
                        max_data_bytes=600_000)
    with LocalClient(create_app(settings)) as client:
        job = client.post("/v1/jobs", files=[("files", ("ball.obj", OBJ))]).json()
        assert wait_done(client, job["job_id"])["state"] == "done"
        folder = client.app.state.store.folder(job["job_id"])
        # the input goes once the ending is recorded, just after it is seen
        wait_for(lambda: not (folder / "input").exists(), 5, "the finished job's input gone")
        assert (folder / "result.ply").is_file()
        big = sphere_obj() * 2
        accepted = 0
        for _ in range(10):
            response = client.post("/v1/jobs", files=[("files", ("ball.obj", big))])
            if response.status_code == 507:
                break
            accepted += 1
        detail = problem_of(response, 507)
        assert "storage for jobs is full" in detail
        assert accepted >= 1
        assert client.app.state.store.usage() <= settings.max_data_bytes


def test_a_synchronous_run_cut_at_its_limit_says_use_jobs(tmp_path):
    settings = Settings(data_dir=tmp_path / "d", sync_time_limit_s=0.05)
    with LocalClient(create_app(settings)) as client:
        response = client.post("/v1/filter", files=[("files", ("ball.obj", OBJ))],
                               data={"params": '{"variant": "laguerre", "t": 3}'})
        detail = problem_of(response, 504)
        assert "POST it to /v1/jobs" in detail


def test_a_computation_gets_the_cores_the_concurrency_leaves_it(tmp_path):
    cores = len(os.sched_getaffinity(0))
    assert engine_workers(Settings(data_dir=tmp_path, workers=1)) == cores
    assert engine_workers(Settings(data_dir=tmp_path, workers=cores * 2)) == 1
    assert engine_workers(Settings(data_dir=tmp_path, workers=1, engine_workers=3)) == 3


def test_the_api_process_imports_no_numerics(tmp_path):
    script = ("import sys, pathlib\nfrom service.app import create_app\n"
              "from service.config import Settings\n"
              f"create_app(Settings(data_dir=pathlib.Path({str(tmp_path)!r})))\n"
              "print(sorted(m for m in ('numpy', 'scipy', 'pymeshlab') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=60)
    assert out.stdout.strip() == "[]", out.stderr[-1000:]


def test_several_jobs_states_at_once(client):
    first = client.post("/v1/jobs", files=[("files", ("ball.obj", OBJ))]).json()["job_id"]
    second = client.post("/v1/jobs", files=[("files", ("ball.obj", OBJ))]).json()["job_id"]
    unknown = "0" * 32
    listed = client.get("/v1/jobs", params={"ids": f"{first},{unknown},{second}"}).json()
    assert [job["job_id"] for job in listed] == [second, first]     # newest first
    problem_of(client.get("/v1/jobs", params={"ids": "../etc"}), 422)


