"""``couav router``: run the ground station's Zenoh router until SIGINT/SIGTERM."""

from __future__ import annotations

import argparse
import re
import signal
import threading

from couav.cli.options import add_config


def _endpoint(text: str) -> str:
    if not re.fullmatch(r"(tcp|udp|tls|quic|ws)/.+:\d{1,5}", text):
        raise argparse.ArgumentTypeError(f"{text!r} is not an endpoint like tcp/127.0.0.1:7448")
    return text


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "router",
        help="run the ground station's Zenoh router",
        description="Run a Zenoh session in router mode. It joins the local "
        "rendezvous (tcp/127.0.0.1:7447, or $COUAV_RENDEZVOUS) unless "
        "--no-rendezvous, and listens on every --listen endpoint.",
    )
    p.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        default=[],
        type=_endpoint,
        help="endpoint to listen on, e.g. tcp/127.0.0.1:7448 (repeatable)",
    )
    add_config(
        p,
        "the deployment file (TOML); a secured one (docs/deployment.md) gives the router's TLS, "
        "user/password and ACL, and excludes the other options",
    )
    p.add_argument(
        "--auth", metavar="FILE", help="user/password file, one 'user:password' per line"
    )
    p.add_argument("--tls-cert", metavar="PEM", help="this router's TLS certificate")
    p.add_argument("--tls-key", metavar="PEM", help="this router's TLS private key")
    p.add_argument("--tls-root-ca", metavar="PEM", help="CA that client certificates must chain to")
    p.add_argument("--tls-mutual", action="store_true", help="require client certificates (mTLS)")
    p.add_argument("--no-rendezvous", action="store_true", help="do not join the local rendezvous")
    p.set_defaults(func=run)


def run(args) -> int:
    from couav.errors import ValidationError
    from couav.transport.deployment import is_secured, router_bus_config
    from couav.transport.router import serve

    if args.config and is_secured(args.config):
        if args.listen or args.auth or args.tls_cert or args.tls_key or args.tls_root_ca:
            raise ValidationError(
                "a secured deployment gives the router's whole configuration: drop --listen, "
                "--auth and --tls-*",
                path="config",
            )
        config = router_bus_config(args.config)
    else:
        config = _flags_config(args)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())

    def ready(bus) -> None:
        eps = list(config.listen) + ([config.rendezvous] if bus.holds_rendezvous else [])
        print(
            f"couav router {bus.zid} listening on {', '.join(eps) or 'an ephemeral port'}",
            flush=True,
        )

    serve(config, stop, ready)
    return 0


def _flags_config(args):
    from couav.transport.config import TlsConfig
    from couav.transport.router import router_config

    tls = None
    if args.tls_cert or args.tls_key or args.tls_root_ca:
        tls = TlsConfig(
            root_ca=args.tls_root_ca, cert=args.tls_cert, key=args.tls_key, mutual=args.tls_mutual
        )
    return router_config(
        args.config, args.listen, args.auth, tls, rendezvous=not args.no_rendezvous
    )
