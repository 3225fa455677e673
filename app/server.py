"""The lab's server: one viser server, access checks, one `Session` per browser tab.

Tabs are independent (`app.session`); jobs (`app.jobs`) and trained agents (`app.agents`)
are shared, read back from disk; each env's scene is built once (`app.scene_cache`).
"""

from __future__ import annotations

import errno
import socket
import threading
from pathlib import Path

import viser

from app.access import LOOPBACK_HOSTS, TOKEN_PATTERN, AccessPolicy, guarded_viser, new_token
from app.agents import Agents
from app.jobs import JobManager
from app.paths import CHECKPOINTS, REPO
from app.scene_cache import SceneCache
from app.session import Session

HELP = REPO / "static" / "help.md"  # the GUI's Help folder


def check_bind(host: str, port: int) -> None:
    """Refuse an address the lab cannot listen on, before viser tries it.

    viser takes any failure to bind for "port taken" and tries the next port, a thousand
    times, then waits for a server that never started: a host this machine does not have
    (or cannot resolve) or a port out of range would hang `protoge lab` with no word. A
    port that is merely in use passes: viser moves to the next free one (the CLI says so).
    """
    if not 0 <= port <= 65535:
        raise ValueError(f"port {port} is out of range (0-65535; 0 lets the system choose)")
    try:  # "" means every interface to asyncio, as None does to getaddrinfo
        infos = socket.getaddrinfo(host or None, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except (socket.gaierror, UnicodeError) as e:
        raise ValueError(f"cannot bind {host!r}: {getattr(e, 'strerror', None) or e}") from None
    errors = []
    for family, kind, proto, _, address in infos:  # the server binds every address it can
        try:
            with socket.socket(family, kind, proto) as probe:
                probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server will
                probe.bind(address)
            return
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                return
            errors.append(e.strerror or str(e))
    raise ValueError(f"cannot bind {host}:{port}: {'; '.join(dict.fromkeys(errors))}")


class Lab:
    """The server: scenes shared, sessions per client, jobs in the runs dir."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8080,
        runs_dir: Path = Path("runs"),
        checkpoints_dir: Path | None = None,
        max_jobs: int = 2,
        token: str | None = None,
        no_token: bool = False,
        read_only: bool = False,
    ):
        """`token`: the access token (a random one when None); `no_token`: none at all,
        which only loopback allows (any local user, but still no other website);
        `read_only`: no tab may start or stop a job (a classroom's visitors)."""
        loopback = host in LOOPBACK_HOSTS
        if no_token and not loopback:
            raise ValueError(f"--no-token is for loopback only; binding {host} needs the token")
        if token is not None and not TOKEN_PATTERN.fullmatch(token):
            raise ValueError(
                "the access token must be at least 16 characters of A-Z, a-z, 0-9, '-' and '_' "
                "(it travels in a URL and a cookie)"
            )
        check_bind(host, port)
        self.access = AccessPolicy(None if no_token else (token or new_token()), loopback)
        self.read_only = read_only
        self.help_text = HELP.read_text(encoding="utf-8")
        self.runs_dir = Path(runs_dir)
        self.agents = Agents(self.runs_dir, checkpoints_dir or CHECKPOINTS)
        self.jobs = JobManager(self.runs_dir, self.agents, max_running=max_jobs)
        self.scenes = SceneCache()
        self.sessions: dict[int, Session] = {}
        # viser may run a tab's disconnect before its connect has finished: remember it.
        self._gone: set[int] = set()
        self._stopped = False  # a tab still being built when the lab stops closes itself
        self._lock = threading.Lock()
        with guarded_viser(self.access):
            self.server = viser.ViserServer(host=host, port=port, label="ProtoGE Lab", verbose=False)
        self.access.port = self.server.get_port()
        self.server.scene.set_up_direction("+z")
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)

    @property
    def base_url(self) -> str:
        host = self.server.get_host()
        return f"http://{'[' + host + ']' if ':' in host else host}:{self.server.get_port()}"

    @property
    def url(self) -> str:
        """The URL to open: it carries the token, which the page swaps for a cookie."""
        token = self.access.token
        return self.base_url + (f"/?token={token}" if token else "/")

    def new_session(self, client: viser.ClientHandle) -> Session:
        return Session(client, self.scenes, self.agents, self.jobs, self.help_text, not self.read_only)

    def _connect(self, client: viser.ClientHandle) -> None:
        session = self.new_session(client)
        with self._lock:
            gone = client.client_id in self._gone or self._stopped
            self._gone.discard(client.client_id)
            if not gone:
                self.sessions[client.client_id] = session
        if gone:  # the tab closed (or the lab stopped) while its session was being built
            session.close()

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            session = self.sessions.pop(client.client_id, None)
            if session is None:
                self._gone.add(client.client_id)
        if session is not None:
            session.close()

    def stop(self) -> None:
        with self._lock:
            self._stopped = True
            sessions = list(self.sessions.values())
            self.sessions.clear()
        for s in sessions:
            s.close()
        self.jobs.shutdown()
        self.server.stop()
