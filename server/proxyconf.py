"""An nginx configuration for a multi-host deployment (``herding proxy-config``).

nginx (Debian's ``nginx`` package) terminates HTTPS and sends each request on:

- a path naming a session of host NAME (``/play/NAME.ID``, ``/watch/NAME.ID``,
  ``/ws/play/NAME.ID``, ``/ws/watch/NAME.ID``, ``/viser/NAME.ID/..``,
  ``/api/sessions/NAME.ID``) straight to that host's worker (``herding serve --worker-name
  NAME``), websocket upgrades included: a trial's traffic never passes another machine;
- everything else to the hub (``herding serve --workers 0 --remote NAME=URL ...``), which
  places new sessions on the least loaded host, gathers the experimenter's list, finds join
  codes and keeps each participant's visit on one host (``server.front``).

nginx puts the client's address in ``X-Forwarded-For`` (replacing what the client sent) and
the scheme in ``X-Forwarded-Proto``; the hub and the hosts believe them only from the
addresses given to their ``--trusted-proxy``. ``standalone`` wraps the server block in a
whole ``nginx.conf`` that runs without root (its files under one folder): for trying a
deployment out, and for the test that runs one on loopback addresses.
"""

from __future__ import annotations

import re
import urllib.parse
from pathlib import Path

from herding.errors import InputError
from server.front import SESSION_PATHS
from server.ids import WORKER_NAME

__all__ = ["Upstream", "nginx_server", "nginx_standalone", "parse_upstream"]

Upstream = tuple[str, str, int]
"""(name, host, port) of a hub or a worker host."""


def parse_upstream(text: str, named: bool = True) -> Upstream:
    """``NAME=http://HOST:PORT`` (or, with ``named=False``, ``http://HOST:PORT``, named
    "hub") as (name, host, port); ValueError if it is not one."""
    name, _, url = text.partition("=") if named else ("hub", "", text)
    parts = urllib.parse.urlsplit(url)
    if named and not WORKER_NAME.fullmatch(name):
        raise InputError(f"a worker name is a lower-case letter then up to 15 lower-case "
                         f"letters or digits, not {name!r} (in {text!r})")
    if parts.scheme != "http" or not parts.hostname or not parts.port or parts.path not in (
            "", "/"):
        raise InputError(f"expected {'NAME=' if named else ''}http://HOST:PORT, not {text!r}")
    return name, parts.hostname, parts.port


def _address(up: Upstream) -> str:
    """HOST:PORT as nginx takes it."""
    _, host, port = up
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def nginx_server(hub: Upstream, workers: list[Upstream], listen: str, server_name: str,
                 cert: Path, key: Path) -> str:
    """The ``http``-level configuration (upstreams, a websocket map, the HTTPS server) for
    nginx: the ``hub`` and the ``workers``, ``listen`` (what nginx's
    ``listen`` takes: a port, or ADDRESS:PORT), ``server_name``, and the certificate and key
    files."""
    for value in (listen, server_name, str(cert), str(key)):
        if not value or re.search(r"[\s;{}'\"]", value):
            raise InputError(f"{value!r} cannot go into an nginx configuration")
    names = [w[0] for w in workers]
    if len(set(names)) != len(names):
        raise InputError(f"two workers share a name: {names}")
    ups = [f"upstream herding_hub {{\n    server {_address(hub)};\n}}"]
    ups += [f"upstream herding_{w[0]} {{\n    server {_address(w)};\n}}" for w in workers]
    routes = "".join(
        f"    location ~ ^/({SESSION_PATHS})/{n}\\. {{\n"
        f"        proxy_pass http://herding_{n};\n    }}\n" for n in names)
    return f"""# Written by `herding proxy-config`: the hub and {len(workers)} worker host(s).
map $http_upgrade $connection_upgrade {{
    default upgrade;
    ''      close;
}}

{chr(10).join(ups)}

server {{
    listen {listen} ssl;
    server_name {server_name};
    ssl_certificate {cert};
    ssl_certificate_key {key};

    client_max_body_size 64k;
    proxy_http_version 1.1;
    proxy_buffering off;
    proxy_read_timeout 1h;
    proxy_set_header Host $host;
    proxy_set_header X-Forwarded-For $remote_addr;
    proxy_set_header X-Forwarded-Proto $scheme;
    proxy_set_header Upgrade $http_upgrade;
    proxy_set_header Connection $connection_upgrade;

    # A session's pages, websockets and viser stream: straight to the host that holds it.
{routes}
    # Everything else: the hub.
    location / {{
        proxy_pass http://herding_hub;
    }}
}}
"""


def nginx_standalone(server: str, prefix: Path) -> str:
    """A whole ``nginx.conf`` around ``server`` (``nginx_server``'s text) that runs without
    root in the foreground, its pid, logs and temporary files under ``prefix``: ``nginx -p
    PREFIX -c PREFIX/nginx.conf``. The access log names the upstream each request went to."""
    p = prefix.resolve()
    if re.search(r"[\s;{}'\"]", str(p)):
        raise InputError(f"{p} cannot go into an nginx configuration")
    temps = "".join(f"    {kind}_temp_path {p}/{kind};\n"
                    for kind in ("client_body", "proxy", "fastcgi", "uwsgi", "scgi"))
    body = "\n".join("    " + line if line else "" for line in server.splitlines())
    return f"""daemon off;
worker_processes 1;
pid {p}/nginx.pid;
error_log {p}/error.log warn;
events {{
    worker_connections 1024;
}}
http {{
    log_format herding '$remote_addr "$request" $status upstream=$upstream_addr';
    access_log {p}/access.log herding;
{temps}{body}
}}
"""
