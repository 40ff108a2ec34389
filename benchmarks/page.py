"""The page's 3-D view under load: frames per second while orbiting a result, for the bundled
bunny (5k vertices) as the baseline and larger results, in the same run, in headless Chromium
with software WebGL (SwiftShader: no GPU here, so a floor for integrated graphics).

    python benchmarks/page.py [--screenshot docs/page.png]

Starts a service on loopback, runs each mesh as a job through the page, then orbits the view
for a few seconds and counts the frames drawn.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from pymeshlab_filters.samples import SAMPLES
from service.local import CHROMIUM, free_port, start_service, stop_service
from service.local import CHROMIUM_ARGS as ARGS

MESHES = {
    "bunny10k_textured.obj": ["bunny10k_textured.obj", "bunny10k_textured.mtl",
                              "TextureDouble_A.png"],
    "bunny (28k)": ["bunny.obj"] if (SAMPLES / "bunny.obj").exists() else [],
    "face000.ply (85k)": ["rangemaps/face000.ply"],
}


def orbit_fps(page, seconds: float = 4.0) -> float:
    page.evaluate("() => { const c = window.mahf.viewer.controls; c.autoRotate = true; "
                  "c.autoRotateSpeed = 20; }")
    start = page.evaluate("window.mahf.viewer.frames")
    time.sleep(seconds)
    end = page.evaluate("window.mahf.viewer.frames")
    page.evaluate("() => { window.mahf.viewer.controls.autoRotate = false; }")
    return (end - start) / seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--screenshot", help="save the page with the bunny's result here")
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    port = free_port()
    process = start_service(Path(tempfile.mkdtemp()) / "data", port, workers="1")
    rows = []
    try:
        with sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=CHROMIUM, headless=True,
                                                 args=ARGS)
            # Playwright's string predicates are an eval the page's policy forbids
            page = browser.new_page(viewport={"width": 1280, "height": 800}, bypass_csp=True)
            for name, files in MESHES.items():
                if not files:
                    continue
                page.goto(f"http://127.0.0.1:{port}/")
                page.evaluate("localStorage.clear()")
                page.reload()
                page.wait_for_selector("#param-t")
                page.set_input_files("#files", [str(SAMPLES / f) for f in files])
                page.click("#run")
                page.wait_for_function("window.mahf.result !== null", timeout=600_000)
                vertices = page.evaluate("window.mahf.result.ply.vertexCount")
                page.wait_for_timeout(1000)
                if args.screenshot and name.startswith("bunny10k"):
                    page.screenshot(path=args.screenshot)
                rows.append((name, vertices, orbit_fps(page)))
            browser.close()
    finally:
        stop_service(process)
    base = rows[0][2]
    print(f"{'mesh':24} {'vertices':>9} {'frames/s':>9} {'vs bunny':>9}")
    for name, vertices, fps in rows:
        print(f"{name:24} {vertices:9d} {fps:9.1f} {fps / base:9.2f}")


if __name__ == "__main__":
    main()
