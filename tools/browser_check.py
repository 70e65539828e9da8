#!/usr/bin/env python3
"""Open an HTML report in headless Chromium, as a person's browser would, and check it.

    python3 tools/browser_check.py report.html --screenshot report.png [--crop top.png --crop-height 1400]

Fails (exit 1) on any console error or warning, uncaught exception, log entry of level error,
request that leaves the file (anything but file: and data: URLs), or image that the browser
could not decode; writes a full-page screenshot. Talks to Chromium over the DevTools protocol
(a small websocket client below, standard library only). Needs Debian's `chromium`
(`apt-get install -y chromium`) or `--chromium PATH`.
"""

import argparse
import base64
import json
import os
import re
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import time
import urllib.parse


class WebSocket:
    """Just enough of RFC 6455 for the DevTools protocol: text frames, client masking."""

    def __init__(self, url):
        parts = urllib.parse.urlparse(url)
        self.sock = socket.create_connection((parts.hostname, parts.port), timeout=60)
        key = base64.b64encode(os.urandom(16)).decode()
        request = (
            f"GET {parts.path} HTTP/1.1\r\nHost: {parts.hostname}:{parts.port}\r\n"
            "Upgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        )
        self.sock.sendall(request.encode())
        response = b""
        while b"\r\n\r\n" not in response:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise RuntimeError("the DevTools websocket closed during the handshake")
            response += chunk
        head, self.buffer = response.split(b"\r\n\r\n", 1)
        if b" 101 " not in head.split(b"\r\n")[0]:
            raise RuntimeError(f"websocket handshake refused: {head[:200]!r}")

    def send(self, text):
        payload = text.encode()
        header = bytearray([0x81])
        n = len(payload)
        if n < 126:
            header.append(0x80 | n)
        elif n < 1 << 16:
            header.append(0x80 | 126)
            header += struct.pack(">H", n)
        else:
            header.append(0x80 | 127)
            header += struct.pack(">Q", n)
        mask = os.urandom(4)
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
        self.sock.sendall(bytes(header) + mask + masked)

    def _read(self, n):
        while len(self.buffer) < n:
            chunk = self.sock.recv(1 << 20)
            if not chunk:
                raise RuntimeError("the DevTools websocket closed")
            self.buffer += chunk
        out, self.buffer = self.buffer[:n], self.buffer[n:]
        return out

    def recv(self):
        message = b""
        while True:
            b0, b1 = self._read(2)
            n = b1 & 0x7F
            if n == 126:
                (n,) = struct.unpack(">H", self._read(2))
            elif n == 127:
                (n,) = struct.unpack(">Q", self._read(8))
            if b1 & 0x80:
                mask = self._read(4)
                data = bytes(b ^ mask[i % 4] for i, b in enumerate(self._read(n)))
            else:
                data = self._read(n)
            opcode = b0 & 0x0F
            if opcode == 0x8:
                raise RuntimeError("the DevTools websocket was closed by the browser")
            if opcode in (0x9, 0xA):
                continue
            message += data
            if b0 & 0x80:
                return message.decode()


class DevTools:
    def __init__(self, url):
        self.ws = WebSocket(url)
        self.next_id = 0
        self.events = []

    def call(self, method, **params):
        self.next_id += 1
        self.ws.send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            message = json.loads(self.ws.recv())
            if message.get("id") == self.next_id:
                if "error" in message:
                    raise RuntimeError(f"{method}: {message['error']}")
                return message.get("result", {})
            self.events.append(message)

    def wait_for(self, method, timeout):
        deadline = time.time() + timeout
        while time.time() < deadline:
            for e in self.events:
                if e.get("method") == method:
                    return e
            self.ws.sock.settimeout(max(0.1, deadline - time.time()))
            try:
                self.events.append(json.loads(self.ws.recv()))
            except socket.timeout:
                break
        raise RuntimeError(f"no {method} within {timeout} s")


def find_chromium(given):
    for name in [given] if given else ["chromium", "chromium-browser", "google-chrome"]:
        path = shutil.which(name) if name else None
        if path:
            return path
    sys.exit("no chromium found: apt-get install -y chromium (or pass --chromium PATH)")


def start(chromium, profile):
    args = [
        chromium,
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--hide-scrollbars",
        "--no-first-run",
        "--no-default-browser-check",
        "--disable-extensions",
        "--disable-background-networking",
        "--remote-debugging-port=0",
        f"--user-data-dir={profile}",
        "about:blank",
    ]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    seen = []
    while time.time() < deadline:
        line = proc.stderr.readline()
        if not line:
            if proc.poll() is not None:
                break
            continue
        seen.append(line)
        m = re.search(r"DevTools listening on (ws://\S+)", line)
        if m:
            return proc, m.group(1)
    proc.kill()
    sys.exit("chromium did not start:\n" + "".join(seen[-20:]))


def page_target(browser_url):
    browser = DevTools(browser_url)
    target = browser.call("Target.createTarget", url="about:blank")["targetId"]
    port = urllib.parse.urlparse(browser_url).port
    return browser, f"ws://127.0.0.1:{port}/devtools/page/{target}"


IMAGES_JS = """
Promise.all(Array.from(document.images).map(img => img.decode().then(
  () => null, () => img.alt || img.src.slice(0, 60)))).then(bad => JSON.stringify({
    images: document.images.length,
    undecoded: bad.filter(x => x !== null).concat(
      Array.from(document.images).filter(i => i.naturalWidth === 0).map(i => i.alt)),
    sections: document.querySelectorAll('section.stage').length,
    width: document.documentElement.scrollWidth,
    height: document.documentElement.scrollHeight,
  }))
"""


def check(report, screenshot, crop, crop_top, crop_height, width, chromium):
    url = "file://" + os.path.abspath(report)
    problems = []
    with tempfile.TemporaryDirectory(prefix="browser-check-") as profile:
        proc, browser_url = start(chromium, profile)
        try:
            browser, page_url = page_target(browser_url)
            page = DevTools(page_url)
            for domain in ["Page", "Runtime", "Log", "Network"]:
                page.call(f"{domain}.enable")
            page.call(
                "Emulation.setDeviceMetricsOverride",
                width=width, height=900, deviceScaleFactor=1, mobile=False,
            )
            page.call("Page.navigate", url=url)
            page.wait_for("Page.loadEventFired", 60)
            result = page.call(
                "Runtime.evaluate", expression=IMAGES_JS, awaitPromise=True, returnByValue=True
            )
            facts = json.loads(result["result"]["value"])
            # Let late console messages arrive.
            time.sleep(0.5)
            page.call("Runtime.evaluate", expression="1")
            for e in page.events:
                method, params = e.get("method"), e.get("params", {})
                if method == "Runtime.consoleAPICalled" and params.get("type") in ("error", "warning", "assert"):
                    text = " ".join(str(a.get("value", a.get("description", ""))) for a in params.get("args", []))
                    problems.append(f"console {params['type']}: {text}")
                elif method == "Runtime.exceptionThrown":
                    problems.append(f"exception: {params['exceptionDetails'].get('text')}")
                elif method == "Log.entryAdded" and params["entry"]["level"] in ("error", "warning"):
                    problems.append(f"log {params['entry']['level']}: {params['entry']['text']}")
                elif method == "Network.requestWillBeSent":
                    req = params["request"]["url"]
                    if not (req.startswith("file:") or req.startswith("data:")):
                        problems.append(f"request outside the file: {req}")
                elif method == "Network.loadingFailed":
                    problems.append(f"loading failed: {params.get('errorText')}")
            if facts["undecoded"]:
                problems.append(f"images the browser could not decode: {facts['undecoded']}")
            height = facts["height"]
            page.call(
                "Emulation.setDeviceMetricsOverride",
                width=width, height=min(height, 16000), deviceScaleFactor=1, mobile=False,
            )
            shot = page.call(
                "Page.captureScreenshot", format="png", captureBeyondViewport=True,
                clip={"x": 0, "y": 0, "width": width, "height": height, "scale": 1},
            )
            with open(screenshot, "wb") as f:
                f.write(base64.b64decode(shot["data"]))
            if crop:
                shot = page.call(
                    "Page.captureScreenshot", format="png", captureBeyondViewport=True,
                    clip={"x": 0, "y": crop_top, "width": width,
                          "height": max(1, min(crop_height, height - crop_top)), "scale": 1},
                )
                with open(crop, "wb") as f:
                    f.write(base64.b64decode(shot["data"]))
            browser.call("Browser.close")
        finally:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
    return facts, problems


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("report")
    ap.add_argument("--screenshot", default="report.png", help="full-page PNG to write")
    ap.add_argument("--crop", help="also write a part of the page (the top by default) to this PNG")
    ap.add_argument("--crop-top", type=int, default=0, help="where the part starts, in CSS pixels")
    ap.add_argument("--crop-height", type=int, default=1400)
    ap.add_argument("--width", type=int, default=1280, help="viewport width in CSS pixels")
    ap.add_argument("--chromium", help="the browser binary")
    args = ap.parse_args()
    if not os.path.isfile(args.report):
        sys.exit(f"no such file: {args.report}")
    facts, problems = check(
        args.report, args.screenshot, args.crop, args.crop_top, args.crop_height, args.width,
        find_chromium(args.chromium),
    )
    print(json.dumps({"report": args.report, "screenshot": args.screenshot, **facts,
                      "problems": problems}, indent=2))
    sys.exit(1 if problems else 0)


if __name__ == "__main__":
    main()
