"""A real Mosquitto broker for tests and demos, started and stopped by us (no MQTT import).

:class:`MosquittoBroker` writes a config into a folder of its own, with a password file made by
``mosquitto_passwd -b -c`` (``allow_anonymous false``), a listener on 127.0.0.1 only and a free
port, and starts ``mosquitto -c`` as a child process; :meth:`~MosquittoBroker.stop` ends that
process by its pid. With ``tls=True`` it first makes a throwaway CA and a server certificate
for 127.0.0.1/localhost with ``openssl`` (:func:`make_test_certificates`); clients verify the
broker with the CA file (:attr:`MosquittoBroker.ca_file`). No retained messages or sessions
survive a restart (``persistence false``), as after a real broker crash without a database.

``python -m agv_fleet_manager.vda5050.broker --dir out/broker --user fleet:secret`` runs one
until Ctrl-C (for trying the mock vehicle by hand).

Mosquitto comes from Debian's package (``apt-get install mosquitto``; scripts/setup.sh does
it when missing).
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from pathlib import Path

from .endpoint import BrokerEndpoint

__all__ = ["BrokerError", "MosquittoBroker", "find_program", "free_port",
           "make_test_certificates"]

_SBIN = ("/usr/sbin", "/usr/local/sbin", "/sbin")


class BrokerError(RuntimeError):
    """The broker could not be set up or started; the message says why and what to do."""


def find_program(name: str) -> str:
    """The path of ``name`` (also in the sbin folders a non-root PATH lacks).

    Raises:
        BrokerError: not installed (the message says how to install it).
    """
    found = shutil.which(name) or next(
        (str(Path(d) / name) for d in _SBIN if os.access(Path(d) / name, os.X_OK)), None)
    if found is None:
        package = "openssl" if name == "openssl" else "mosquitto"
        raise BrokerError(f"{name} is not installed; install it with 'apt-get install "
                          f"{package}' (scripts/setup.sh does this as root)")
    return found


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port on ``host`` that nobody listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _run(cmd: list[str], what: str, timeout_s: float = 30.0) -> None:
    try:
        subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.CalledProcessError as e:
        raise BrokerError(f"{what} failed ({' '.join(cmd[:2])} ...): "
                          f"{(e.stderr or e.stdout).strip()}") from e
    except subprocess.TimeoutExpired as e:
        raise BrokerError(f"{what} did not finish within {timeout_s} s") from e


def make_test_certificates(folder: Path, host: str = "127.0.0.1",
                           days: int = 2) -> tuple[Path, Path, Path]:
    """A throwaway CA and a server key and certificate it signs, for ``host`` (and
    localhost), made with openssl in ``folder``: (ca.crt, server.crt, server.key)."""
    openssl = find_program("openssl")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    ca_key, ca_crt = folder / "ca.key", folder / "ca.crt"
    key, csr, crt = folder / "server.key", folder / "server.csr", folder / "server.crt"
    ext = folder / "server.ext"
    san = f"IP:{host},DNS:localhost" if host.replace(".", "").isdigit() else \
        f"DNS:{host},DNS:localhost"
    ext.write_text(f"subjectAltName={san}\nbasicConstraints=CA:FALSE\n"
                   "keyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth\n")
    _run([openssl, "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(ca_key),
          "-out", str(ca_crt), "-days", str(days), "-subj", "/CN=agv_fleet_manager test CA"],
         "making the test CA")
    _run([openssl, "req", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out",
          str(csr), "-subj", f"/CN={host}"], "making the server key")
    _run([openssl, "x509", "-req", "-in", str(csr), "-CA", str(ca_crt), "-CAkey", str(ca_key),
          "-CAcreateserial", "-out", str(crt), "-days", str(days), "-extfile", str(ext)],
         "signing the server certificate")
    return ca_crt, crt, key


class MosquittoBroker:
    """A Mosquitto broker on 127.0.0.1 in ``folder`` (see the module doc).

    Args:
        folder: where its config, password file, certificates and log go.
        users: username -> password; at least one (anonymous logins are refused).
        port: None picks a free one (kept across :meth:`restart`).
        tls: a TLS listener with a throwaway CA (clients need :attr:`ca_file`).
    """

    def __init__(self, folder: Path, users: Mapping[str, str], port: int | None = None,
                 tls: bool = False, host: str = "127.0.0.1") -> None:
        if not users:
            raise ValueError("give at least one user: the broker refuses anonymous logins")
        for name, password in users.items():
            if not name or ":" in name or not password:
                raise ValueError(f"user {name!r}: a name without ':' and a non-empty "
                                 "password")
        self.folder = Path(folder)
        self.users = dict(users)
        self.host = host
        self.port = port
        self.tls = tls
        self.ca_file: Path | None = None
        self.process: subprocess.Popen | None = None
        self.log_file = self.folder / "mosquitto.log"
        self._configured = False

    def endpoint(self, user: str, password: str | None = None) -> BrokerEndpoint:
        """Where clients connect as ``user`` (its password unless ``password`` is given)."""
        pw = self.users.get(user, "") if password is None else password
        return BrokerEndpoint(self.host, self._port(), user, pw, self.tls,
                              str(self.ca_file) if self.tls else None)

    def url(self, user: str) -> str:
        return self.endpoint(user).url

    def _port(self) -> int:
        if self.port is None:
            raise BrokerError("the broker has no port yet; start() it first")
        return self.port

    def _configure(self) -> Path:
        mosquitto_passwd = find_program("mosquitto_passwd")
        self.folder.mkdir(parents=True, exist_ok=True)
        passwd = self.folder / "passwd"
        passwd.unlink(missing_ok=True)
        for k, (name, password) in enumerate(self.users.items()):
            _run([mosquitto_passwd, "-b", *(["-c"] if k == 0 else []), str(passwd), name,
                  password], "writing the password file")
        if self.port is None:
            self.port = free_port(self.host)
        lines = [
            f"listener {self.port} {self.host}",
            "allow_anonymous false",
            f"password_file {passwd}",
            "persistence false",
            "log_dest stderr",
            "log_type error",
            "log_type warning",
            "log_type notice",
            "log_type information",
            "connection_messages true",
            "user root" if os.geteuid() == 0 else "",  # root: keep reading our files
        ]
        if self.tls:
            ca, crt, key = make_test_certificates(self.folder / "tls", self.host)
            self.ca_file = ca
            lines += [f"cafile {ca}", f"certfile {crt}", f"keyfile {key}",
                      "tls_version tlsv1.2"]
        conf = self.folder / "mosquitto.conf"
        conf.write_text("\n".join(x for x in lines if x) + "\n")
        self._configured = True
        return conf

    def start(self, timeout_s: float = 10.0) -> MosquittoBroker:
        """Start it and wait until it accepts TCP connections.

        Raises:
            BrokerError: mosquitto is missing, exits, or does not listen in time (with the
                end of its log).
        """
        if self.process is not None and self.process.poll() is None:
            raise BrokerError(f"the broker is already running (pid {self.process.pid})")
        conf = self.folder / "mosquitto.conf" if self._configured else self._configure()
        mosquitto = find_program("mosquitto")
        log = open(self.log_file, "ab")  # noqa: SIM115 - the child keeps it
        try:
            self.process = subprocess.Popen([mosquitto, "-c", str(conf)], stdout=log,
                                            stderr=subprocess.STDOUT,
                                            stdin=subprocess.DEVNULL)
        finally:
            log.close()
        deadline = time.monotonic() + timeout_s
        for _ in range(int(timeout_s / 0.05) + 1):
            if self.process.poll() is not None:
                raise BrokerError(f"mosquitto exited with {self.process.returncode}: "
                                  f"{self.log_tail()}")
            try:
                with socket.create_connection((self.host, self._port()), timeout=0.5):
                    return self
            except OSError:
                pass
            if time.monotonic() > deadline:
                break
            time.sleep(0.05)
        self.stop()
        raise BrokerError(f"mosquitto does not listen on {self.host}:{self.port} after "
                          f"{timeout_s} s: {self.log_tail()}")

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the broker process (by its pid: SIGTERM, then SIGKILL)."""
        p, self.process = self.process, None
        if p is None or p.poll() is not None:
            return
        p.terminate()
        try:
            p.wait(timeout_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout_s)

    def restart(self, timeout_s: float = 10.0) -> None:
        """Stop and start again on the same port (clients have to reconnect)."""
        self.stop()
        self.start(timeout_s)

    @property
    def running(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def log_tail(self, lines: int = 20) -> str:
        try:
            text = self.log_file.read_text(errors="replace")
        except OSError:
            return "(no log)"
        return " | ".join(text.strip().splitlines()[-lines:])

    def __enter__(self) -> MosquittoBroker:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m agv_fleet_manager.vda5050.broker",
                                description="Run a Mosquitto broker on 127.0.0.1 with a "
                                "password file (Ctrl-C stops it).")
    p.add_argument("--dir", required=True, help="folder for config, passwords and log")
    p.add_argument("--user", action="append", required=True, metavar="NAME:PASSWORD")
    p.add_argument("--port", type=int, help="default: a free port")
    p.add_argument("--tls", action="store_true", help="TLS with a throwaway CA")
    p.add_argument("--max-runtime", type=float, default=86400.0, help="seconds")
    args = p.parse_args(argv)
    users = {}
    for u in args.user:
        name, sep, password = u.partition(":")
        if not sep:
            p.error(f"--user {u!r}: give NAME:PASSWORD")
        users[name] = password
    broker = MosquittoBroker(Path(args.dir), users, args.port, args.tls)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    try:
        broker.start()
    except BrokerError as e:
        print(f"broker: {e}", file=sys.stderr)
        return 1
    print(f"mosquitto (pid {broker.process.pid}) on {broker.url(next(iter(users)))}"
          + (f", CA {broker.ca_file}" if broker.tls else ""), flush=True)
    try:
        stop.wait(args.max_runtime)
    finally:
        broker.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
