"""`clutterbench view --web` in a real headless browser (Chromium through DevTools): the printed
address opens the recording itself, the blueprint's 3-D view shows the pile and the decisions log
has its entries; two viewers run side by side on chosen ports; SIGTERM frees both ports."""

import importlib.util
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from clutterbench.cli import main
from clutterbench.eval.rerun_log import PALETTE

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[2]


def _screenshot():
    spec = importlib.util.spec_from_file_location("screenshot_viewer", ROOT / "scripts" / "screenshot_viewer.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.screenshot


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listening(port):
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def _serve(rrd, web, data):
    p = subprocess.Popen([sys.executable, "-m", "clutterbench.cli", "view", "--web", "--port", str(web), "--data-port", str(data),
                          str(rrd)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    line = p.stdout.readline()
    assert line.startswith("serving "), line
    url = line.split(" on ", 1)[1].split(" (", 1)[0]
    deadline = time.monotonic() + 60
    while not (_listening(web) and _listening(data)):
        assert time.monotonic() < deadline and p.poll() is None, "the viewer did not open its ports"
        time.sleep(0.3)
    return p, url


def test_the_web_viewer_opens_the_recording_with_its_log(tmp_path):
    assert main(["eval", "--spec", str(ROOT / "examples" / "three-box-stack.json"), "--target", "0", "--methods", "naive",
                 "--out", str(tmp_path / "run"), "--quiet"]) == 0
    rrd = next((tmp_path / "run").glob("recordings/naive/*.rrd"))
    ports = [_free_port() for _ in range(4)]
    a, url = _serve(rrd, ports[0], ports[1])
    b, url_b = _serve(rrd, ports[2], ports[3])  # a second viewer beside the first: no fixed port collides
    try:
        assert "?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A" in url and url_b != url
        png = tmp_path / "viewer.png"
        _screenshot()(url, str(png), seconds=40)
    finally:
        for p in (a, b):
            p.send_signal(signal.SIGTERM)
        for p in (a, b):
            p.wait(timeout=30)
    time.sleep(1)
    assert not any(_listening(port) for port in ports), "SIGTERM left the rerun server holding a port"
    import matplotlib.image

    img = (matplotlib.image.imread(png)[..., :3] * 255).round().astype(int)
    h, w, _ = img.shape
    # the pile: object 1's and object 2's palette colours fill part of the 3-D view (left)
    view = img[: int(0.95 * h), : int(0.58 * w)].reshape(-1, 3)
    for k in (1, 2):
        near = np.abs(view - PALETTE[k].astype(int)).max(1) < 40
        assert near.sum() > 500, f"object {k} is not drawn in the 3-D view ({near.sum()} pixels)"
    # the decisions log (bottom right) has rows of text under its header
    rows = img[int(0.735 * h): int(0.83 * h), int(0.61 * w): int(0.99 * w)]
    dark = (rows.mean(2) < 110).sum()
    assert dark > 400, f"the decisions log shows no entries ({dark} text pixels)"
