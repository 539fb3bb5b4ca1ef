"""Where the MQTT broker is and how to log in: :class:`BrokerEndpoint` (pure, no MQTT).

A broker URL is ``mqtt://[user@]host[:port]`` (plain TCP, port 1883 by default) or
``mqtts://[user@]host[:port]`` (TLS, 8883). The password is never part of the URL we print:
pass it on its own (the mock vehicle reads it from an environment variable).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from urllib.parse import unquote, urlsplit

__all__ = ["BrokerEndpoint", "parse_broker_url"]

_SCHEMES = {"mqtt": (False, 1883), "mqtts": (True, 8883)}


@dataclass(frozen=True)
class BrokerEndpoint:
    """An MQTT broker: host, port, credentials, and for TLS the CA file that signs the
    broker's certificate (None: the system's CAs)."""

    host: str
    port: int
    username: str | None = None
    password: str | None = field(default=None, repr=False)
    tls: bool = False
    ca_file: str | None = None
    cert_file: str | None = None  # the client's own certificate (TLS client auth), PEM
    key_file: str | None = None  # its private key

    def __post_init__(self) -> None:
        if not isinstance(self.host, str) or not self.host:
            raise ValueError(f"broker host must be a non-empty string, got {self.host!r}")
        if isinstance(self.port, bool) or not isinstance(self.port, int) \
                or not 0 < self.port < 65536:
            raise ValueError(f"broker port {self.port!r} is not a TCP port (1..65535)")
        if self.password is not None and self.username is None:
            raise ValueError("a broker password needs a username; give both")
        for name in ("ca_file", "cert_file", "key_file"):
            if getattr(self, name) is not None and not self.tls:
                raise ValueError(f"{name} {getattr(self, name)!r} is for TLS; use an mqtts:// "
                                 "URL")
        if (self.cert_file is None) != (self.key_file is None):
            raise ValueError("a client certificate needs its key: give both cert_file and "
                             "key_file, or neither")

    @property
    def url(self) -> str:
        """The URL, without the password."""
        user = f"{self.username}@" if self.username else ""
        return f"{'mqtts' if self.tls else 'mqtt'}://{user}{self.host}:{self.port}"


def parse_broker_url(url: str, password: str | None = None, ca_file: str | None = None,
                     cert_file: str | None = None, key_file: str | None = None
                     ) -> BrokerEndpoint:
    """A :class:`BrokerEndpoint` from ``mqtt://user@host:port`` or ``mqtts://...``.

    A password in the URL (``user:pass@``) is taken too, but ``password`` wins.

    Raises:
        ValueError: another scheme, no host, a bad port; the message shows the form.
    """
    if not isinstance(url, str):
        raise TypeError(f"broker URL must be a string, got {type(url).__name__}")
    parts = urlsplit(url)
    if parts.scheme not in _SCHEMES:
        raise ValueError(f"broker URL {url!r}: use mqtt://[user@]host[:port] or "
                         "mqtts://[user@]host[:port]")
    tls, default_port = _SCHEMES[parts.scheme]
    try:
        port = parts.port or default_port
    except ValueError:
        raise ValueError(f"broker URL {url!r} has a bad port; use host:1883") from None
    if not parts.hostname:
        raise ValueError(f"broker URL {url!r} has no host; e.g. mqtt://fleet@127.0.0.1:1883")
    if parts.path not in ("", "/") or parts.query:
        raise ValueError(f"broker URL {url!r}: no path or query, only mqtt://user@host:port")
    user = unquote(parts.username) if parts.username else None
    pw = password if password is not None else (
        unquote(parts.password) if parts.password else None)
    return BrokerEndpoint(parts.hostname, port, user, pw, tls, ca_file, cert_file, key_file)
