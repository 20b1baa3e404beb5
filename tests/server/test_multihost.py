"""Several hosts behind a reverse proxy: Debian's nginx, configured by ``herding proxy-config``,
in front of a hub and two worker hosts (loopback addresses 127.0.0.2 and 127.0.0.3 stand in
for machines), HTTPS at the proxy, one shared recordings folder. A participant's page in
Chromium plays a trial through the proxy, and its websockets go straight to its host.

Skipped where nginx, openssl or Chromium is missing, except in CI (``CI=true``), where
``.ci/run`` installs them and the test must run.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import ssl
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from herding.record import read_trial
from tests.serverkit import TOKEN, launch, protocol

NGINX = shutil.which("nginx") or "/usr/sbin/nginx"
CHROMIUM = Path("/usr/bin/chromium")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
         "--disable-background-networking", "--no-first-run", "--disable-component-update",
         "--disable-sync"]
_missing = [what for what, there in (
    ("nginx", Path(NGINX).exists()), ("openssl", shutil.which("openssl")),
    ("chromium", CHROMIUM.exists()),
    ("playwright", __import__("importlib").util.find_spec("playwright"))) if not there]
if _missing:
    if os.environ.get("CI") == "true":
        raise RuntimeError(f"CI needs {', '.join(_missing)} (.ci/run installs them)")
    pytest.skip(f"no {', '.join(_missing)} here", allow_module_level=True)

from playwright.sync_api import sync_playwright  # noqa: E402


def _free_port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _serve(*args: str) -> tuple[subprocess.Popen[str], str, list[str]]:
    return launch([sys.executable, "-m", "server.cli", "serve", "--port", "0", "--partner",
                   "dpmp", "--countdown", "0", "--token", TOKEN, *args])


@pytest.fixture(scope="module")
def deployment(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    tmp = tmp_path_factory.mktemp("multihost")
    rec = tmp / "recordings"  # the shared folder
    short = tmp / "short.toml"
    short.write_text(protocol("dpmp", 1, 2.0))
    procs: list[subprocess.Popen[str]] = []
    try:
        hosts = {}
        for name, address in (("h1", "127.0.0.2"), ("h2", "127.0.0.3")):
            proc, url, _ = _serve("--worker-name", name, "--host", address, "--recordings",
                                  str(rec), "--protocol", str(short))
            procs.append(proc)
            hosts[name] = url
        hub_proc, hub, _ = _serve("--workers", "0", "--recordings", str(rec), "--protocol",
                                  str(short), "--trusted-proxy", "127.0.0.1",
                                  *[f"--remote={n}={u}" for n, u in hosts.items()])
        procs.append(hub_proc)
        cert, key = tmp / "cert.pem", tmp / "key.pem"
        subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days",
                        "1", "-subj", "/CN=127.0.0.1", "-addext", "subjectAltName=IP:127.0.0.1",
                        "-keyout", str(key), "-out", str(cert)], check=True, capture_output=True)
        port = _free_port("127.0.0.1")
        conf = tmp / "nginx" / "nginx.conf"
        subprocess.run([sys.executable, "-m", "server.cli", "proxy-config", "--hub", hub,
                        *[f"--worker={n}={u}" for n, u in hosts.items()],
                        "--listen", f"127.0.0.1:{port}", "--cert", str(cert), "--key", str(key),
                        "--standalone", str(tmp / "nginx"), "--out", str(conf)], check=True)
        nginx = subprocess.Popen([NGINX, "-p", str(tmp / "nginx"), "-c", str(conf)],
                                 stderr=subprocess.PIPE, text=True)
        procs.append(nginx)
        context = ssl.create_default_context(cafile=str(cert))
        base = f"https://127.0.0.1:{port}"
        deadline = time.monotonic() + 30
        while True:
            try:
                urllib.request.urlopen(base + "/", context=context, timeout=5).read()
                break
            except OSError:
                assert nginx.poll() is None, nginx.stderr.read()
                assert time.monotonic() < deadline, "nginx did not answer"
                time.sleep(0.2)
        yield {"base": base, "context": context, "hosts": hosts, "hub": hub, "rec": rec,
               "log": tmp / "nginx" / "access.log"}
    finally:
        for proc in reversed(procs):
            proc.terminate()
            proc.wait(60)


def _post(d: dict[str, Any], path: str, body: dict[str, Any]) -> dict[str, Any]:
    req = urllib.request.Request(d["base"] + path, data=json.dumps(body).encode(), headers={
        "Content-Type": "application/json", "Authorization": f"Bearer {TOKEN}"})
    with urllib.request.urlopen(req, context=d["context"], timeout=60) as r:
        return json.loads(r.read())


def _upstreams(log: Path, pattern: str) -> set[str]:
    """The upstreams nginx sent the requests matching ``pattern`` to."""
    return {m.group(1) for line in log.read_text().splitlines() if re.search(pattern, line)
            for m in [re.search(r"upstream=(\S+)", line)] if m}


def test_the_hub_places_sessions_on_both_hosts_and_lists_them_all(deployment):
    d = deployment
    made = [_post(d, "/api/sessions", {"participant": f"Q{i}", "protocol": "short"})["id"]
            for i in range(2)]
    assert {sid.split(".")[0] for sid in made} == {"h1", "h2"}
    req = urllib.request.Request(d["base"] + "/api/sessions",
                                 headers={"Authorization": f"Bearer {TOKEN}"})
    with urllib.request.urlopen(req, context=d["context"], timeout=30) as r:
        assert set(made) <= {s["id"] for s in json.loads(r.read())}


def test_a_participant_plays_through_the_proxy_and_its_sockets_reach_its_host(deployment):
    d = deployment
    session = _post(d, "/api/sessions", {"participant": "PX", "protocol": "short"})
    name = session["id"].split(".")[0]
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS)
        try:
            page = browser.new_context(ignore_https_errors=True,
                                       viewport={"width": 900, "height": 520}).new_page()
            page.goto(d["base"] + session["play_url"] + "&fixedDpr=0.25")
            page.wait_for_function("window.herding && window.herding.status && "
                                   "window.herding.status.state === 'ready'", timeout=60e3)
            page.keyboard.press("Space")
            page.wait_for_function("window.herding.status && "
                                   "window.herding.status.state === 'feedback'", timeout=60e3)
        finally:
            browser.close()
    (recording,) = d["rec"].rglob(f"*-{name}.{session['id'].split('.')[1][:8]}-*.jsonl.gz")
    assert read_trial(recording).frames > 50
    host = d["hosts"][name].removeprefix("http://")
    hub = d["hub"].removeprefix("http://")
    sid = re.escape(session["id"])
    # The session's page, play socket and viser stream went straight to its host ...
    for path in (f"GET /play/{sid}", f"GET /ws/play/{sid}", f"GET /viser/{sid}/0"):
        assert _upstreams(d["log"], path) == {host}, path
    # ... and the new session and the page's files to the hub.
    assert _upstreams(d["log"], r"POST /api/sessions ") == {hub}
    assert _upstreams(d["log"], r"GET /web/play\.js") == {hub}
