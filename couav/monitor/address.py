"""Where the monitor serves its page (a light module: the CLI parses it before importing the
server)."""

from __future__ import annotations

from dataclasses import dataclass

from couav.errors import ValidationError


@dataclass(frozen=True)
class HttpAddress:
    host: str = "127.0.0.1"
    port: int = 8080

    @classmethod
    def parse(cls, text: str) -> HttpAddress:
        host, sep, port = text.rpartition(":")
        if not sep or not port.isdigit() or not 0 <= int(port) <= 65535:
            raise ValidationError(f"expected HOST:PORT, got {text!r}", path="--http")
        return cls(host or "127.0.0.1", int(port))
