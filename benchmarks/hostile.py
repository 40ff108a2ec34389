"""What refusing a hostile upload costs: seconds and peak memory of the upload check, per case.

Each case is checked in a fresh process, as the service checks an upload
(``service.checks.run_check``: the folder's files rebuilt, or the refusal), and that process's
peak resident memory is read from the kernel (``VmHWM`` of its own address space; it
includes the interpreter and the imports, as the baseline shows). The baseline,
measured in the same run, is a small valid upload: the 642-vertex sphere with an MTL and an
8x8 PNG. The inputs are the ones ``tests/test_service_round3.py`` sends. Usage::

    python benchmarks/hostile.py
"""

from __future__ import annotations

import io
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

CHILD = """
import json, sys
from pathlib import Path
from service.checks import run_check
from service.config import Settings
folder, route = Path(sys.argv[1]), sys.argv[2]
settings = Settings(data_dir=folder.parent / "unused")
size = sum(p.stat().st_size for p in folder.iterdir())
zipped = (folder / ".upload.zip").exists()
limit = settings.sync_max_bytes if route == "filter" else None
run_check(str(folder), settings, size, zipped, limit, settings.check_memory_mb, None)
answer = json.loads((folder.parent / "check.json").read_text())
peak = [line for line in open("/proc/self/status") if line.startswith("VmHWM")][0]
answer["peak_kb"] = int(peak.split()[1])
print(json.dumps(answer))
"""


def cases() -> dict[str, tuple[str, dict[str, bytes]]]:
    """Name -> (route, files)."""
    from PIL import Image
    from test_service_round3 import (
        TRIANGLE,
        big_16bit_png,
        carrier,
        comment_obj,
        repeated_scans_jpeg,
        rle8_bmp,
        rle_tga,
        textured_sphere,
        zipped,
    )

    sphere = b"mtllib m.mtl\nusemtl a\n" + textured_sphere()

    def textured(name: str, data: bytes) -> dict[str, bytes]:
        return {"m.obj": sphere, "m.mtl": f"newmtl a\nmap_Kd {name}\n".encode(), name: data}

    small = io.BytesIO()
    Image.new("RGB", (8, 8), (9, 9, 9)).save(small, "PNG")
    large = io.BytesIO()
    Image.effect_noise((4096, 4096), 40).convert("RGB").save(large, "JPEG", quality=90)
    secret = Path("/etc/decoy.png")
    head = (b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
            b"property float y\nproperty float z\nelement face 1\n"
            b"property list int int vertex_indices\nend_header\n")
    return {
        "baseline: sphere + MTL + 8x8 PNG": ("filter", textured("t.png", small.getvalue())),
        "RLE TGA claiming 8000², 22 B": ("filter", textured("t.tga", rle_tga(8000, 8000))),
        "RLE8 BMP claiming 8000², 1 KB": ("filter", textured("t.bmp", rle8_bmp(8000, 8000))),
        "progressive JPEG, last scan 1500×": ("filter", textured(
            "t.jpg", repeated_scans_jpeg(1500))),
        "16-bit RGBA PNG 8192², 0.5 MB": ("filter", textured("t.png", big_16bit_png(8192))),
        "4096² JPEG, 10.6 MB (downsampled, accepted)": ("filter", textured(
            "t.jpg", large.getvalue())),
        "PNG carrying MTL text as mtllib": ("filter", {
            "m.obj": b"mtllib t.png\n" + TRIANGLE, "t.png": carrier("PNG", secret)}),
        "PLY, list count -1": ("filter", {"m.ply": head + bytes(36) + b"\xff" * 4 + bytes(12)}),
        "zip of 60 MB of comments to /v1/filter": ("filter", {".upload.zip": zipped(
            "m.obj", (b"# " + b"x" * 97 + b"\n") * 600_000 + TRIANGLE)}),
        "OBJ of 2M comment lines (20 MB) to /v1/jobs, accepted": ("jobs", {
            "m.obj": comment_obj(2_000_000)}),
    }


def measure(route: str, files: dict[str, bytes]) -> tuple[float, float, str]:
    """Seconds, peak MB of the check's process, and its answer."""
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch) / "input"
        folder.mkdir()
        for name, data in files.items():
            (folder / name).write_bytes(data)
        started = time.perf_counter()
        out = subprocess.run([sys.executable, "-c", CHILD, str(folder), route],
                             capture_output=True, text=True, cwd=ROOT, check=True)
        seconds = time.perf_counter() - started
        answer = json.loads(out.stdout)
    status = "accepted" if answer["ok"] else f"{answer['status']}: {answer['detail'][:60]}"
    return seconds, answer["peak_kb"] / 1024, status


def main() -> None:
    rows = []
    for name, (route, files) in cases().items():
        seconds, peak, status = measure(route, files)
        rows.append((name, seconds, peak, status))
    base = rows[0][1]
    print("| upload | seconds | / baseline | peak MB of the process | answer |")
    print("|---|---:|---:|---:|---|")
    for name, seconds, peak, status in rows:
        print(f"| {name} | {seconds:.2f} | {seconds / base:.2f} | {peak:.0f} | {status} |")


if __name__ == "__main__":
    main()
