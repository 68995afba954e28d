"""Starting the project's server binary for tests and notebooks."""

from __future__ import annotations

import atexit
import os
import pathlib
import secrets
import select
import shutil
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass, field


def find_binary() -> str:
    """The `towline` binary: `$TOWLINE_BIN`, else `towline` on the PATH, else
    `target/release/towline` in the working directory or a folder above it."""
    named = os.environ.get("TOWLINE_BIN")
    if named:
        return named
    on_path = shutil.which("towline")
    if on_path:
        return on_path
    for folder in [pathlib.Path.cwd(), *pathlib.Path.cwd().parents]:
        candidate = folder / "target" / "release" / "towline"
        if candidate.is_file():
            return str(candidate)
    raise FileNotFoundError(
        "no towline binary: set TOWLINE_BIN, put `towline` on the PATH, or run from the repository after `cargo build --release`"
    )


@dataclass
class Server:
    """A running `towline serve` child process on a loopback port, with its
    tokens. Stops on `close()`, at the end of a `with` block, or at exit."""

    address: str
    """host:port of the gRPC listener."""
    operator_token: str
    trainer_token: str
    viewer_token: str
    process: subprocess.Popen = field(repr=False)
    _record_dir: tempfile.TemporaryDirectory = field(repr=False)

    def close(self) -> None:
        """Stops the server (SIGTERM, then SIGKILL after 5 s)."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self._record_dir.cleanup()

    def __enter__(self) -> "Server":
        return self

    def __exit__(self, *_exc) -> None:
        self.close()


def _drain(stream) -> None:
    for _ in stream:
        pass


def launch(binary: str | None = None, *, args: tuple[str, ...] = (), timeout_s: float = 30.0) -> Server:
    """Starts `towline serve` on a free loopback port with fresh tokens.

    `args` are extra `towline serve` flags (e.g. `("--max-episodes", "8")`).
    Raises RuntimeError with the server's output if it does not come up.
    """
    tokens = {k: secrets.token_hex(16) for k in ("operator", "trainer", "viewer")}
    env = dict(os.environ)
    env.update(
        TOWLINE_OPERATOR_TOKEN=tokens["operator"],
        TOWLINE_TRAINER_TOKEN=tokens["trainer"],
        TOWLINE_VIEWER_TOKEN=tokens["viewer"],
    )
    record_dir = tempfile.TemporaryDirectory(prefix="towline-replays-")
    command = [binary or find_binary(), "serve", "--listen", "127.0.0.1:0", "--record-dir", record_dir.name, *args]
    process = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    seen = []
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        if left <= 0 or process.poll() is not None:
            process.kill()
            record_dir.cleanup()
            raise RuntimeError(f"towline serve did not start: {' '.join(command)}\n" + "".join(seen))
        ready, _, _ = select.select([process.stdout], [], [], left)
        if not ready:
            continue
        line = process.stdout.readline()
        seen.append(line)
        marker = "listening on "
        if marker in line:
            address = line.split(marker, 1)[1].strip()
            break
    # Keep draining the server's output so that it never blocks on a full pipe.
    threading.Thread(target=_drain, args=(process.stdout,), daemon=True).start()
    server = Server(address, tokens["operator"], tokens["trainer"], tokens["viewer"], process, record_dir)
    atexit.register(server.close)
    return server
