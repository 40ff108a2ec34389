"""The page at ``/``, in a real browser: Debian's Chromium driven by Playwright, against a real
service on loopback. Chromium is installed by ``.ci/run`` (``apt-get install chromium``)."""

from __future__ import annotations

import hashlib
import io
import json
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import SAMPLES
from helpers import CHROMIUM, CHROMIUM_ARGS, free_port, start_service, stop_service
from PIL import Image

from pymeshlab_filters.results import load_result
from service.routers.page import STATIC

ARGS = CHROMIUM_ARGS
BUNNY = [SAMPLES / name for name in ("bunny10k_textured.obj", "bunny10k_textured.mtl",
                                     "TextureDouble_A.png")]
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    port = free_port()
    process = start_service(tmp_path_factory.mktemp("page") / "data", port, workers="2")
    yield f"http://127.0.0.1:{port}"
    stop_service(process)


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    assert Path(CHROMIUM).is_file(), "the page's tests need Chromium: apt-get install chromium"
    with sync_playwright() as playwright:
        chromium = playwright.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
        yield chromium
        chromium.close()


def open_page(browser, service: str, width: int = 1280, height: int = 900):
    """A fresh context on the page, waiting for its form: ``(context, tab, errors, outside)``
    with the page's errors and any request it sent elsewhere than the service (refused)."""
    # Playwright's string predicates (wait_for_function) are evaluated by the page, which its
    # Content-Security-Policy forbids: these tests bypass it; test_the_page_works_under_its_
    # content_security_policy runs the page with it
    context = browser.new_context(viewport={"width": width, "height": height},
                                  accept_downloads=True, bypass_csp=True)
    outside: list[str] = []

    def only_loopback(route):  # the page must need nothing from elsewhere
        if route.request.url.startswith(service):
            route.continue_()
        else:
            outside.append(route.request.url)
            route.abort()

    context.route("**/*", only_loopback)
    tab = context.new_page()
    errors: list[str] = []
    tab.on("pageerror", lambda error: errors.append(str(error)))
    tab.goto(service + "/")
    tab.wait_for_selector("#param-t")
    return context, tab, errors, outside


@pytest.fixture
def page(browser, service):
    context, tab, errors, outside = open_page(browser, service)
    yield tab
    context.close()
    assert errors == [] and outside == [], (errors, outside)


@pytest.mark.parametrize("path,ready", [("/docs", ".swagger-ui .info"),
                                        ("/redoc", "redoc .api-content")])
def test_the_api_documentation_asks_nothing_of_another_host(browser, service, path, ready):
    """Swagger UI and ReDoc come from the package; ReDoc's logo, which it asked of a CDN, is
    blocked by the documentation's Content-Security-Policy before any request is made."""
    context = browser.new_context()
    outside: list[str] = []
    context.route("**/*", lambda route: route.continue_() if route.request.url.startswith(
        service) else (outside.append(route.request.url), route.abort()))
    tab = context.new_page()
    tab.goto(service + path)
    tab.wait_for_selector(ready, timeout=30_000)
    tab.wait_for_timeout(500)
    context.close()
    assert outside == []


def test_the_page_works_under_its_content_security_policy(browser, service):
    """With its policy enforced (own scripts, the import map by hash, no eval, no inline
    style, connections to the service only), the page loads its modules and three.js, runs a
    job and draws it, and the browser reports no violation."""
    context = browser.new_context(viewport={"width": 1280, "height": 900})
    tab = context.new_page()
    problems: list[str] = []
    tab.on("console", lambda message: problems.append(message.text)
           if message.type == "error" or "Content Security Policy" in message.text else None)
    tab.on("pageerror", lambda error: problems.append(str(error)))
    tab.goto(service + "/")
    tab.wait_for_selector("#param-t")
    run_bunny(tab)
    tab.wait_for_selector("#job-list li[data-state=done]", timeout=120_000)
    tab.wait_for_selector("#view-status:has-text('5051 vertices')", timeout=60_000)
    share, colours = coloured(canvas_pixels(tab))
    context.close()
    assert problems == []
    assert share > 0.15 and colours > 50, (share, colours)


def canvas_pixels(page) -> np.ndarray:
    page.wait_for_timeout(300)  # a few frames
    return np.asarray(Image.open(io.BytesIO(page.locator("#canvas").screenshot())).convert("RGB"),
                      dtype=int)


def coloured(pixels: np.ndarray) -> tuple[float, int]:
    """The share of the canvas that is not background, and how many colours it holds."""
    shown = pixels.reshape(-1, 3)
    foreground = shown[np.abs(shown - 255).sum(axis=1) > 30]
    return len(foreground) / len(shown), len(np.unique(foreground // 8, axis=0))


def run_bunny(page, t: str = "10") -> None:
    page.set_input_files("#files", [str(p) for p in BUNNY])
    page.fill("#param-t", t)
    page.click("#run")


def test_a_job_runs_from_upload_to_a_coloured_view_and_a_download(page, tmp_path):
    run_bunny(page, "5 10")
    item = page.locator("#job-list li").first
    seen = set()
    while item.get_attribute("data-state") not in ("done", "failed"):
        seen.add(int(float(item.locator("progress").get_attribute("value") or 0)))
        page.wait_for_timeout(150)
    assert item.get_attribute("data-state") == "done", item.inner_text()
    assert any(0 < value < 100 for value in seen), seen  # the bar moved before the end
    page.wait_for_function("window.mahf.result !== null")
    share, colours = coloured(canvas_pixels(page))
    assert share > 0.15 and colours > 50, (share, colours)   # a shaded, coloured mesh
    assert page.locator("#view-status").inner_text().startswith("5051 vertices, 9999 triangles")
    legend = page.locator("#legend-text").inner_text()
    assert "at percentile 99" in legend and "clipped: values up to" in legend

    # the scales and the signals switch what is shown
    assert page.locator("#scale option").all_inner_texts() == ["t = 5", "t = 10"]
    page.select_option("#scale", "t10")
    at10 = canvas_pixels(page)
    page.select_option("#scale", "t5")
    at5 = canvas_pixels(page)
    assert np.abs(at10 - at5).sum(axis=2).mean() > 2
    signals = page.locator("#signal option").all_inner_texts()
    assert signals == ["R² of fusion (as run)", "R²_L of the luminance", "R²_N of the normals",
                       "the original texture"]
    page.select_option("#signal", label="R²_N of the normals")
    normals = canvas_pixels(page)
    assert np.abs(normals - at5).sum(axis=2).mean() > 2
    page.select_option("#signal", "texture")
    texture = canvas_pixels(page)
    assert page.locator("#legend").is_hidden()
    # TextureDouble_A.png is grey, black and white: the texture view has little colour
    rgb = texture.reshape(-1, 3)
    fore = rgb[np.abs(rgb - 255).sum(axis=1) > 30]
    assert np.median(fore.max(axis=1) - fore.min(axis=1)) < 20

    # the PLY downloads and opens with its attributes
    with page.expect_download() as download:
        page.locator("#job-list li").first.get_by_text("Download PLY").click()
    path = tmp_path / "result.ply"
    download.value.save_as(path)
    ms = load_result(path)
    mesh = ms.current_mesh()
    assert mesh.vertex_number() == 5051
    assert mesh.vertex_custom_scalar_attribute_array("mahf_r2_t10").max() > 0

    # a textured mesh also gets the OBJ with its texture (format set to obj when a texture is
    # among the files)
    with page.expect_download() as download:
        page.locator("#job-list li").first.get_by_text("Download OBJ + texture (zip)").click()
    zipped = tmp_path / "result.zip"
    download.value.save_as(zipped)
    import zipfile

    names = set(zipfile.ZipFile(zipped).namelist())
    assert {"bunny10k_textured_mahf.obj", "bunny10k_textured_mahf.obj.mtl",
            "TextureDouble_A.png"} <= names, names

    # the job is still listed after a reload (its id kept in the browser)
    page.reload()
    page.wait_for_selector("#job-list li[data-state=done]")
    assert "bunny10k_textured.obj" in page.locator("#job-list").inner_text()


def estimate_text(page, click: bool = True) -> str:
    if click:
        page.evaluate("document.getElementById('estimate-out').textContent = ''")
        page.click("#estimate")
    page.wait_for_function("document.getElementById('estimate-out').textContent"
                           ".includes('vertices:')", timeout=60_000)
    return page.locator("#estimate-out").inner_text()


def test_the_estimate_is_shown_before_running(page):
    # a small upload is estimated as soon as it is chosen
    page.set_input_files("#files", [str(p) for p in BUNNY])
    assert estimate_text(page, click=False).startswith("5051 vertices: about ")
    # and again when a parameter changes
    page.evaluate("document.getElementById('estimate-out').textContent = ''")
    page.fill("#param-t", "400")
    page.locator("#param-t").dispatch_event("change")
    text = estimate_text(page, click=False)
    assert "Note: t = 400 h²: the kernel's 2σ disc covers about 100% of the surface" in text
    # a long run gets the suggestion
    page.evaluate("window.mahf.files = []")
    page.set_input_files("#files", str(SAMPLES / "rangemaps" / "face000.ply"))
    page.fill("#param-t", "30")
    text = estimate_text(page)
    # (on a loaded machine the share of a core the set-up got is said before the suggestion)
    assert re.fullmatch(r"85188 vertices: about .* s( \(this process gets \d+% of a core "
                        r"now\))?; the Laguerre variant or a smaller t is faster\.", text), text


def test_a_point_cloud_is_drawn_as_points_that_cover_it(page, tmp_path):
    # evenly spread, as a scanner's points are (a Fibonacci sphere)
    i = np.arange(4000) + 0.5
    z, angle = 1 - 2 * i / 4000, np.pi * (1 + 5**0.5) * i
    points = np.stack([np.sqrt(1 - z**2) * np.cos(angle), np.sqrt(1 - z**2) * np.sin(angle), z],
                      axis=1)
    cloud = tmp_path / "ball.xyz"
    np.savetxt(cloud, points, fmt="%.6f")
    page.set_input_files("#files", str(cloud))
    page.fill("#param-t", "3")
    page.click("#run")
    page.wait_for_function("window.mahf.result !== null", timeout=120_000)
    assert page.locator("#view-status").inner_text().startswith("4000 vertices (point cloud)")
    pixels = canvas_pixels(page)
    share, colours = coloured(pixels)
    assert share > 0.15 and colours > 20, (share, colours)
    # inside the ball's disc the points leave (almost) no background showing through
    height, width = pixels.shape[:2]
    middle = pixels[height // 2 - 40: height // 2 + 40, width // 2 - 40: width // 2 + 40]
    assert (np.abs(middle - 255).sum(axis=2) <= 30).mean() < 0.02


def test_sharp_features_and_their_lines_are_shown(page, tmp_path):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.create_cube(size=1.0)
    for _ in range(4):
        ms.meshing_surface_subdivision_midpoint(iterations=1,
                                                threshold=pymeshlab.PercentageValue(0))
    box = tmp_path / "box.ply"
    ms.save_current_mesh(str(box))
    page.set_input_files("#files", str(box))
    page.locator("details").first.evaluate("(d) => { d.open = true; }")
    page.check("#param-features")
    page.click("#run")
    page.wait_for_function("window.mahf.result !== null", timeout=120_000)
    page.select_option("#signal", label="sharp features (labels)")
    assert page.locator("#lines").is_enabled() and page.locator("#lines").is_checked()
    with_lines = canvas_pixels(page)
    page.uncheck("#lines")
    without = canvas_pixels(page)
    # the lines are dark over the surface
    dark = lambda p: (p.sum(axis=2) < 120).mean()  # noqa: E731
    assert dark(with_lines) > dark(without) + 0.002, (dark(with_lines), dark(without))
    assert page.locator("#job-list li").first.get_by_text("Download feature lines").count() == 1


def test_a_missing_texture_is_named_before_anything_is_sent(page):
    page.set_input_files("#files", [str(p) for p in BUNNY[:2]])
    page.wait_for_function("document.getElementById('files-error').textContent.length > 0")
    assert page.locator("#files-error").inner_text() == (
        "bunny10k_textured.mtl names 'TextureDouble_A.png', which is not among the files: "
        "add it.")
    assert page.locator("#run").is_disabled() and page.locator("#estimate").is_disabled()


def test_the_service_errors_are_shown_next_to_their_cause(page, tmp_path):
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n")
    page.set_input_files("#files", str(bad))
    page.click("#run")
    page.wait_for_function("document.getElementById('files-error').textContent.length > 0")
    assert page.locator("#files-error").inner_text() == \
        "OBJ line 4: face index 9 is out of range (1..3)"
    page.set_input_files("#files", [str(p) for p in BUNNY])
    page.fill("#param-k", "9")
    page.click("#run")
    page.wait_for_function("document.getElementById('param-k-error').textContent.length > 0")
    assert page.locator("#param-k-error").inner_text() == \
        "params.k: Input should be less than or equal to 8"
    assert page.locator("#param-k").get_attribute("aria-invalid") == "true"


def test_every_parameter_of_the_schema_is_a_labelled_control(page, service):
    import httpx

    openapi = httpx.get(service + "/openapi.json").json()
    schema = openapi["paths"]["/v1/jobs"]["post"]["requestBody"]["content"][
        "multipart/form-data"]["schema"]["properties"]["params"]
    for name, spec in schema["properties"].items():
        control = page.locator(f"#param-{name}")
        assert control.count() == 1, name
        assert page.locator(f"label[for=param-{name}]").count() == 1, name
        if "maximum" in spec:
            assert float(control.get_attribute("max")) == spec["maximum"], name
    assert page.locator("#param-k").input_value() == str(schema["properties"]["k"]["default"])
    # keyboard: the file picker, the fields and the buttons are reached by Tab
    page.keyboard.press("Tab")
    reached = set()
    for _ in range(40):
        reached.add(page.evaluate("document.activeElement.id"))
        page.keyboard.press("Tab")
    assert {"files", "param-t", "param-k"} <= reached


def test_the_api_documentation_works_offline(page, service):
    page.goto(service + "/docs")
    page.wait_for_selector(".swagger-ui .info .title")
    assert "MAHF service" in page.locator(".swagger-ui .info .title").inner_text()


def test_the_shipped_assets_are_the_pinned_ones():
    pinned = json.loads((STATIC / "vendor" / "PINNED.json").read_text())
    for name, digest in pinned["files"].items():
        data = (STATIC / "vendor" / name).read_bytes()
        assert hashlib.sha256(data).hexdigest() == digest, name
    assert "MIT License" in (STATIC / "vendor" / "three" / "LICENSE").read_text()


# -- the flow at 1400 x 900: the action and its feedback in view; files replaced or cleared;
#    the first view by the pictures' rule

@pytest.fixture
def wide(browser, service):
    """The page in a 1400 x 900 window (where the Run button and the jobs were below the
    fold)."""
    context, tab, errors, outside = open_page(browser, service, 1400, 900)
    yield tab
    context.close()
    assert errors == [] and outside == [], (errors, outside)


def in_view(page, selector: str) -> bool:
    box = page.locator(selector).bounding_box()
    return box is not None and box["y"] >= 0 and box["y"] + box["height"] <= 900


def test_the_run_button_and_its_feedback_stay_in_view(wide):
    wide.set_input_files("#files", [str(p) for p in BUNNY])
    wide.wait_for_function("!document.getElementById('run').disabled")
    assert in_view(wide, "#run") and in_view(wide, "#estimate")
    wide.fill("#param-t", "5")
    wide.click("#run")
    wide.wait_for_selector("#latest:not([hidden])")
    assert in_view(wide, "#latest")
    assert wide.locator("#latest-text").inner_text().startswith("bunny10k_textured.obj: ")
    wide.wait_for_function("document.getElementById('latest-text').textContent.endsWith('done')",
                           timeout=120_000)
    assert in_view(wide, "#latest")


def test_choosing_again_replaces_the_files_clear_empties_them_and_errors_show_by_run(wide,
                                                                                    tmp_path):
    first, second = tmp_path / "a.obj", tmp_path / "b.obj"
    for path in (first, second):
        path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\nf 1 4 2\n"
                        "f 2 4 3\n")
    wide.set_input_files("#files", str(first))
    wide.set_input_files("#files", str(second))
    assert wide.locator("#file-list li").all_inner_texts() == ["b.obj (0 KiB) remove"]
    wide.click("#clear-files")
    assert wide.locator("#file-list li").count() == 0 and wide.locator("#run").is_disabled()
    assert wide.locator("#clear-files").is_hidden()
    # two meshes at once: the service's refusal is shown beside the Run button, in view
    wide.set_input_files("#files", [str(first), str(second)])
    wide.click("#run")
    wide.wait_for_function("document.getElementById('run-error').textContent.length > 0")
    assert "the upload holds 2 meshes" in wide.locator("#run-error").inner_text()
    assert in_view(wide, "#run-error")


def test_the_first_view_follows_the_pictures_rule(wide, tmp_path):
    """A capsule 4 times as long as it is wide was seen end-on, as a disc; the pictures look
    along the axis of least extent, and so does the page now: the shape fills a wide or a
    tall box, not a square one."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.create_sphere(subdiv=4)
    mesh = ms.current_mesh()
    vertices = mesh.vertex_matrix() * [1.0, 1.0, 4.0]   # long along z, the viewer's old axis
    capsule = tmp_path / "capsule.obj"
    capsule.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in vertices)
                       + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in
                                 mesh.face_matrix()))
    wide.set_input_files("#files", str(capsule))
    wide.fill("#param-t", "3")
    wide.click("#run")
    wide.wait_for_function("window.mahf.result !== null", timeout=120_000)
    wide.locator("#legend").evaluate("legend => { legend.hidden = true; }")   # the shape only
    pixels = canvas_pixels(wide)[4:-4, 4:-4]   # within the canvas's border
    foreground = np.abs(pixels - 255).sum(axis=2) > 30
    rows, cols = np.flatnonzero(foreground.any(axis=1)), np.flatnonzero(foreground.any(axis=0))
    height, width = np.ptp(rows) + 1, np.ptp(cols) + 1
    assert max(width / height, height / width) > 2.5, (width, height)
