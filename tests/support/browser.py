"""Driving a viser app from headless Chromium with Playwright.

The browser is the system's Debian ``chromium`` (never a downloaded one). Without it the
tests skip, unless ``WILDLIFT_REQUIRE_BROWSER`` is set (CI), where they fail instead.

The GUI is Mantine: buttons, dropdowns (comboboxes) and numbers are found by their
accessible name, which is the viser label; text inputs by their ``<label>``. Scene objects
are clicked by projecting a world point with the client's camera, which the browser
reports to the server (`viser.ClientHandle.camera`).
"""

from __future__ import annotations

import os
import re
import shutil
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any, TypeVar

import numpy as np
import pytest

CHROMIUM_ARGS = (
    "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--disable-dev-shm-usage", "--no-first-run", "--no-default-browser-check",
    # Software WebGL through SwiftShader: a few seconds faster per run.
    "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
)
VIEWPORT = {"width": 1280, "height": 800}
REQUIRE_ENV = "WILDLIFT_REQUIRE_BROWSER"

T = TypeVar("T")


def chromium_path() -> str:
    """The system Chromium; skips the test without one (fails where one is required)."""
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        reason = ("no system Chromium on PATH (`apt-get install chromium`); the browser "
                  "tests never download one")
        if os.environ.get(REQUIRE_ENV):
            pytest.fail(f"{REQUIRE_ENV} is set but {reason}")
        pytest.skip(reason)
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        if os.environ.get(REQUIRE_ENV):
            raise
        pytest.skip("the playwright package is not installed")
    return path


@contextmanager
def chromium() -> Iterator[Any]:
    """A headless system Chromium (a Playwright ``Browser``), closed afterwards."""
    from playwright.sync_api import sync_playwright

    path = chromium_path()
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=path, headless=True,
                                    args=list(CHROMIUM_ARGS))
        try:
            yield browser
        finally:
            browser.close()


def wait_until(condition: Callable[[], T], timeout: float = 10.0, interval: float = 0.05,
               message: str = "condition") -> T:
    """Poll ``condition`` until it returns something truthy; that value."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {message}")
        time.sleep(interval)


def open_client(browser: Any, server: Any, *, ready: str, timeout: float = 60.0
                ) -> tuple[Any, Any]:
    """A new browser context and page on the viser ``server``, waited on until the button
    labelled ``ready`` shows; ``(page, client)`` where ``client`` is the server's
    `viser.ClientHandle` of that page (its camera reported)."""
    before = set(server.get_clients())
    context = browser.new_context(viewport=VIEWPORT)
    page = context.new_page()
    page.set_default_timeout(timeout * 1000)
    page.goto(f"http://127.0.0.1:{server.get_port()}/")
    page.get_by_role("button", name=ready, exact=True).wait_for(state="visible")
    new = wait_until(lambda: sorted(set(server.get_clients()) - before), timeout,
                     message="the page's client to connect")
    client = server.get_clients()[new[-1]]
    wait_until(lambda: _camera_known(client), timeout, message="the client's camera")
    return page, client


def _camera_known(client: Any) -> bool:
    try:
        return client.camera.image_height > 0
    except AssertionError:  # no camera message yet
        return False


# --- GUI widgets by label -----------------------------------------------------------------


def button(page: Any, label: str) -> Any:
    return page.get_by_role("button", name=label, exact=True)


def click(page: Any, label: str) -> None:
    """Click the button labelled ``label``."""
    target = button(page, label)
    target.scroll_into_view_if_needed()
    target.click()


def choose(page: Any, label: str, option: str) -> None:
    """Pick ``option`` in the dropdown labelled ``label``."""
    box = page.get_by_role("combobox", name=label, exact=True)
    box.scroll_into_view_if_needed()
    box.click()
    page.get_by_role("option", name=option, exact=True).click()


def dropdown_value(page: Any, label: str) -> str:
    return page.get_by_role("combobox", name=label, exact=True).input_value()


def set_number(page: Any, label: str, value: float) -> None:
    """Type ``value`` into the number input labelled ``label`` and commit it (Enter)."""
    field = page.get_by_role("textbox", name=label, exact=True)
    field.scroll_into_view_if_needed()
    field.fill(f"{value:g}")
    field.press("Enter")


def text_input(page: Any, label: str) -> Any:
    """The text input labelled ``label`` (its ``<label for>`` misses the input's id)."""
    return (page.locator("label", has_text=re.compile(f"^{re.escape(label)}$"))
            .locator("xpath=ancestor::div[2]").locator("input"))


def set_text(page: Any, label: str, value: str) -> None:
    field = text_input(page, label)
    field.scroll_into_view_if_needed()
    field.fill(value)
    field.press("Enter")


def notification(page: Any, title: str) -> Any:
    """The notification titled ``title`` (Mantine renders it as text)."""
    return page.get_by_text(title, exact=True)


# --- the 3D scene ----------------------------------------------------------------------------


def _rotation(wxyz: Sequence[float]) -> np.ndarray:
    w, x, y, z = (float(v) for v in wxyz)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def canvas_box(page: Any) -> dict[str, float]:
    """The 3D canvas's bounding box on the page (x, y, width, height in CSS pixels)."""
    canvases = page.locator("canvas")
    boxes = [canvases.nth(i).bounding_box() for i in range(canvases.count())]
    boxes = [b for b in boxes if b is not None]
    if not boxes:
        raise AssertionError("the page has no visible canvas")
    return max(boxes, key=lambda b: b["width"] * b["height"])


def project(page: Any, client: Any, point_world: Sequence[float]) -> tuple[float, float]:
    """Where the world point shows on the page, in CSS pixels: a pinhole with the client's
    camera (``P_world = R p_cam + t``, OpenCV axes, vertical fov) onto the canvas."""
    camera = client.camera
    R, t = _rotation(camera.wxyz), np.asarray(camera.position, dtype=float)
    p = R.T @ (np.asarray(point_world, dtype=float) - t)
    if p[2] <= 1e-6:
        raise AssertionError(f"the point {list(point_world)} is behind the client's camera")
    box = canvas_box(page)
    f = box["height"] / 2 / np.tan(camera.fov / 2)
    return (box["x"] + box["width"] / 2 + f * p[0] / p[2],
            box["y"] + box["height"] / 2 + f * p[1] / p[2])


def on_canvas(page: Any, xy: tuple[float, float], margin: float = 5.0) -> bool:
    box = canvas_box(page)
    return (box["x"] + margin < xy[0] < box["x"] + box["width"] - margin
            and box["y"] + margin < xy[1] < box["y"] + box["height"] - margin)


def look_at(client: Any, target: Sequence[float], offset: Sequence[float],
            timeout: float = 10.0) -> None:
    """Put the client's camera at ``target + offset`` looking at ``target``, and wait until
    the browser has reported the new pose back."""
    target = np.asarray(target, dtype=float)
    position = target + np.asarray(offset, dtype=float)
    client.camera.position = position
    client.camera.look_at = target

    def settled() -> bool:
        camera = client.camera
        forward = _rotation(camera.wxyz)[:, 2]
        want = (target - position) / np.linalg.norm(target - position)
        return (np.linalg.norm(np.asarray(camera.position) - position) < 1e-3
                * max(1.0, np.linalg.norm(position)) and float(forward @ want) > 0.9999)

    wait_until(settled, timeout, message="the browser to take the new camera pose")


def drag(page: Any, start: tuple[float, float], end: tuple[float, float], steps: int = 10
         ) -> None:
    """Press at ``start``, move to ``end`` in ``steps`` moves, release."""
    page.mouse.move(*start)
    page.mouse.down()
    for i in range(1, steps + 1):
        s = i / steps
        page.mouse.move(start[0] + s * (end[0] - start[0]), start[1] + s * (end[1] - start[1]))
    page.mouse.up()


def nodes(scene: Any) -> dict[str, Any]:
    """The scene's node handles by path (a server's or a client's ``scene``; viser 1.1.1
    keeps them in a registry)."""
    return dict(scene._handle_from_node_name)


def world_pose(scene: Any, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(R (3, 3), t (3,))``: the pose of the scene node ``name`` in the scene's root
    frame, composed through its parent nodes."""
    registry = scene._handle_from_node_name
    R, t = np.eye(3), np.zeros(3)
    parts = name.strip("/").split("/")
    for i in range(1, len(parts) + 1):
        node = registry.get("/" + "/".join(parts[:i]))
        if node is None:
            continue
        t = t + R @ np.asarray(node.position, dtype=float)
        R = R @ _rotation(node.wxyz)
    return R, t


def transform_controls(scene: Any) -> dict[str, Any]:
    """The scene's transform gizmos by name (viser 1.1.1 keeps them in a registry)."""
    return dict(scene._handle_from_transform_controls_name)


# viser 1.1.1 wraps each GUI element in a div with an inline horizontal margin or padding
# (a markdown element: padding-inline); the element's text is that wrapper's.
_WIDGET_TEXT = """e => {
    const wrapper = n => /(margin|padding)-inline/.test(n.getAttribute("style") || "");
    let n = e;
    while (n.parentElement && !wrapper(n)) n = n.parentElement;
    return n.innerText;
}"""


def markdown_text(page: Any, starts: re.Pattern[str] | str) -> str:
    """The whole text of the markdown element with a block (a heading, a paragraph, ...)
    that matches ``starts``; "" when none shows."""
    found = page.get_by_text(starts)
    if found.count() == 0:
        return ""
    return str(found.first.evaluate(_WIDGET_TEXT))


# --- the box tool's page -------------------------------------------------------------------


def frame_row(page: Any) -> Any:
    return (page.locator("label", has_text=re.compile("^Frame$"))
            .locator("xpath=ancestor::div[2]"))


def current_frame(page: Any) -> int:
    value = frame_row(page).get_by_role("slider").get_attribute("aria-valuenow")
    return int(float(value))


def go_to(page: Any, track: int, frame: int) -> None:
    """Select ``track`` in the Track dropdown and ``frame`` on the Frame slider (typed into
    the slider's number box), each only if it is not already shown."""
    if dropdown_value(page, "Track") != str(track):
        choose(page, "Track", str(track))
        wait_until(lambda: dropdown_value(page, "Track") == str(track),
                   message=f"track {track} selected")
    if current_frame(page) != frame:
        field = frame_row(page).get_by_role("textbox")
        field.fill(str(frame))
        field.press("Enter")
        wait_until(lambda: current_frame(page) == frame, message=f"frame {frame}")


def selected_text(page: Any) -> str:
    """What the "Selected" markdown says, whitespace folded ("" while it is not shown)."""
    return " ".join(markdown_text(page, re.compile(r"^\W*Selected")).split())


def shows_version(page: Any, version: int) -> bool:
    """Whether the Selected markdown shows the track's stream ``version``
    ("- version: 7")."""
    return re.search(rf"(?i)\bversion\W{{0,3}}{version}(?!\d)", selected_text(page)) is not None
