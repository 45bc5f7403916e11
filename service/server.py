"""Run the service with uvicorn: :func:`serve` (called by ``latchgraph serve``) and ``python -m service.server``."""

from __future__ import annotations

import argparse
import ipaddress
import socket
import sys

from service.errors import SettingsError
from service.settings import Settings, load_settings

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8000


def is_loopback(host: str) -> bool:
    """True when every address ``host`` names is a loopback address."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None)
    except socket.gaierror:
        return False
    return bool(infos) and all(ipaddress.ip_address(info[4][0]).is_loopback for info in infos)


def check_bind(host: str, settings: Settings) -> str:
    """The start-up notice; raises :class:`SettingsError` for a non-loopback host without API keys."""
    if settings.api_keys:
        return f"latchgraph: {len(settings.api_keys)} API key(s) configured; requests need 'Authorization: Bearer'"
    if not is_loopback(host):
        raise SettingsError(
            f"refusing to listen on {host!r} without API keys: anyone who can reach it could use the service. "
            "Set LATCHGRAPH_API_KEYS (comma-separated) or bind to 127.0.0.1.")
    return (f"latchgraph: no API keys configured; listening on {host} only (this machine). "
            "Set LATCHGRAPH_API_KEYS to serve other hosts.")


def serve(host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, settings: Settings | None = None,
          log_level: str = "info") -> None:
    """Start the service and block until it stops."""
    import uvicorn

    from service.app import create_app

    settings = settings or load_settings()
    notice = check_bind(host, settings)
    print(notice, file=sys.stderr, flush=True)
    print(f"latchgraph: data in {settings.data_dir} (database {settings.database_path}); "
          f"{settings.workers} {settings.executor} worker(s)", file=sys.stderr, flush=True)
    uvicorn.run(create_app(settings), host=host, port=port, log_level=log_level, timeout_graceful_shutdown=5)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m service.server", description=serve.__doc__)
    parser.add_argument("--host", default=DEFAULT_HOST)
    parser.add_argument("--port", type=int, default=DEFAULT_PORT)
    parser.add_argument("--log-level", default="info")
    args = parser.parse_args(argv)
    try:
        serve(args.host, args.port, load_settings(), args.log_level)
    except SettingsError as exc:
        print(f"latchgraph: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
