"""Screenshots of viewer pages with headless Chromium (software WebGL), and colour checks on them.

Used by the tests and handy for reports: ``python -m viewer.screenshot page.html shot.png``.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import tempfile
from pathlib import Path

import numpy as np

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
         "--hide-scrollbars")


def find_chromium() -> str | None:
    """Path of a Chromium-like browser on PATH, or None."""
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


def screenshot(html: str | Path, png: str | Path, *, size: tuple[int, int] = (1000, 700),
               budget_ms: int = 3000, timeout: float = 90.0, chromium: str | None = None) -> Path:
    """Render the page ``html`` and write a PNG of ``size`` (width, height) pixels.

    ``budget_ms`` of virtual time lets the page's scripts build the scene first.

    Raises
    ------
    FileNotFoundError
        If no Chromium is installed.
    RuntimeError
        If Chromium fails or writes no screenshot.
    """
    chromium = chromium or find_chromium()
    if chromium is None:
        raise FileNotFoundError("no Chromium found on PATH (apt-get install chromium)")
    png = Path(png).resolve()
    png.unlink(missing_ok=True)
    # Chromium's helper processes can still write the profile while it is removed: not an error of ours
    with tempfile.TemporaryDirectory(prefix="pft-chromium-", ignore_cleanup_errors=True) as profile:
        cmd = [chromium, *FLAGS, f"--user-data-dir={profile}", f"--screenshot={png}",
               f"--window-size={size[0]},{size[1]}", f"--virtual-time-budget={budget_ms}",
               Path(html).resolve().as_uri()]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    if not png.exists():
        raise RuntimeError(f"chromium wrote no screenshot (exit {proc.returncode}): {proc.stderr[-2000:]}")
    return png


def capture_live(zmq_url: str, web_url: str, *, size: tuple[int, int] = (1000, 700), timeout: float = 30.0,
                 chromium: str | None = None) -> np.ndarray:
    """Open ``web_url`` (a running meshcat server) in headless Chromium and capture what it draws.

    Uses meshcat's own ``get_image`` (no ``wait()`` first: it would hang the
    server); it returns once the browser has connected and answered. The
    meshcat server answers nobody else meanwhile.

    Returns
    -------
    ndarray of shape (height, width, 3), uint8

    Raises
    ------
    FileNotFoundError
        If no Chromium is installed.
    TimeoutError
        If the browser does not answer within ``timeout`` seconds.
    """
    import meshcat  # noqa: PLC0415
    import zmq  # noqa: PLC0415

    chromium = chromium or find_chromium()
    if chromium is None:
        raise FileNotFoundError("no Chromium found on PATH (apt-get install chromium)")
    # Chromium's helper processes can still write the profile while it is removed: not an error of ours
    with tempfile.TemporaryDirectory(prefix="pft-chromium-", ignore_cleanup_errors=True) as profile:
        browser = subprocess.Popen([chromium, *FLAGS, f"--user-data-dir={profile}", "--remote-debugging-port=0",
                                    f"--window-size={size[0]},{size[1]}", web_url],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            window = meshcat.visualizer.ViewerWindow(zmq_url, False, [])
            window.zmq_socket.setsockopt(zmq.RCVTIMEO, int(timeout * 1000))
            window.zmq_socket.setsockopt(zmq.LINGER, 0)
            try:
                image = window.get_image()
            except zmq.Again:
                raise TimeoutError(f"no image from the browser at {web_url} within {timeout:g} s") from None
            finally:
                window.zmq_socket.close()
            return np.asarray(image.convert("RGB"))
        finally:
            _stop_group(browser)


def _stop_group(browser: subprocess.Popen) -> None:
    """Stop the browser and its helper processes (its own session), so none outlives the profile."""
    try:
        os.killpg(browser.pid, signal.SIGTERM)
        browser.wait(timeout=10)
    except subprocess.TimeoutExpired:
        os.killpg(browser.pid, signal.SIGKILL)
        browser.wait()
    except ProcessLookupError:
        browser.wait()


def read_png(path: str | Path) -> np.ndarray:
    """RGB pixels, shape (height, width, 3), uint8."""
    from PIL import Image  # noqa: PLC0415 - Pillow comes with meshcat

    with Image.open(path) as img:
        return np.asarray(img.convert("RGB"))


def colour_fraction(rgb: np.ndarray, color: int, *, background: int = 0xFAFAFA,
                    min_cos: float = 0.985, min_strength: float = 20.0) -> float:
    """Fraction of pixels that look like ``color`` blended over ``background`` at any opacity.

    A pixel p matches when ``background − p`` points the same way as
    ``background − color`` (cosine ≥ ``min_cos``) and is at least
    ``min_strength`` long (0–255 units), which tolerates transparency.
    """
    def rgb_of(c: int) -> np.ndarray:
        return np.array([(c >> 16) & 255, (c >> 8) & 255, c & 255], dtype=float)

    b = rgb_of(background)
    want = b - rgb_of(color)
    d = b - rgb.reshape(-1, 3).astype(float)
    norm = np.linalg.norm(d, axis=1)
    cos = d @ want / np.maximum(norm * np.linalg.norm(want), 1e-9)
    return float(np.mean((cos >= min_cos) & (norm >= min_strength)))


if __name__ == "__main__":
    import sys

    print(screenshot(sys.argv[1], sys.argv[2]))
