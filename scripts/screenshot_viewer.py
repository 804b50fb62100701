"""Open a URL in headless Chromium through the DevTools protocol, wait in real time, save a PNG.

    python scripts/screenshot_viewer.py URL OUT.png [SECONDS]

Used to look at `clutterbench view --web` pages (the rerun web viewer needs real seconds to
compile its WebAssembly, which --screenshot's virtual time does not give) and by the slow test
tests/eval/test_viewer_browser.py.
"""

from __future__ import annotations

import asyncio
import base64
import json
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _shoot(ws_url: str, url: str, seconds: float, width: int, height: int) -> tuple[bytes, list[str]]:
    import aiohttp

    console: list[str] = []
    async with aiohttp.ClientSession() as session, session.ws_connect(ws_url, max_msg_size=0) as ws:
        ids = iter(range(1, 10**6))
        pending: dict[int, asyncio.Future] = {}

        async def reader():
            async for msg in ws:
                data = json.loads(msg.data)
                if "id" in data and data["id"] in pending:
                    pending.pop(data["id"]).set_result(data)
                elif data.get("method") == "Runtime.consoleAPICalled":
                    console.append(" ".join(str(a.get("value", a.get("description", ""))) for a in data["params"]["args"]))

        task = asyncio.create_task(reader())

        async def call(method, **params):
            i = next(ids)
            fut = asyncio.get_running_loop().create_future()
            pending[i] = fut
            await ws.send_str(json.dumps({"id": i, "method": method, "params": params}))
            return (await asyncio.wait_for(fut, 60)).get("result", {})

        await call("Runtime.enable")
        await call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1, mobile=False)
        await call("Page.navigate", url=url)
        await asyncio.sleep(seconds)
        shot = await call("Page.captureScreenshot", format="png")
        task.cancel()
        return base64.b64decode(shot["data"]), console


def screenshot(url: str, out: str, seconds: float = 25.0, width: int = 1400, height: int = 900) -> list[str]:
    """Save a screenshot of ``url`` after ``seconds``; returns the page's console messages."""
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        raise RuntimeError("chromium is not installed (Debian: apt-get install chromium)")
    port = _free_port()
    with tempfile.TemporaryDirectory() as profile:
        proc = subprocess.Popen([exe, "--headless=new", "--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
                                 f"--remote-debugging-port={port}", f"--user-data-dir={profile}", "about:blank"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            deadline = time.monotonic() + 30
            while True:
                try:
                    pages = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=2))
                    ws_url = next(p["webSocketDebuggerUrl"] for p in pages if p.get("type") == "page")
                    break
                except (OSError, StopIteration):
                    if time.monotonic() > deadline:
                        raise RuntimeError("headless chromium did not open its DevTools port") from None
                    time.sleep(0.3)
            png, console = asyncio.run(_shoot(ws_url, url, seconds, width, height))
        finally:
            proc.terminate()
            proc.wait(timeout=20)
    with open(out, "wb") as f:
        f.write(png)
    return console


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    for line in screenshot(sys.argv[1], sys.argv[2], float(sys.argv[3]) if len(sys.argv) > 3 else 25.0):
        print(line)
