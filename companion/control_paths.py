"""Where the control socket lives, who may own it, and the one-service-per-port locks (issue 8).

The socket's folder decides who can talk to the vehicle: whoever can replace the socket file can
answer ``chase land`` with "done" while nothing lands. So:

- **Server** (`ensure_private_folder`): the folder is created mode 0750 (the service user, and
  its group for the operators: docs/deploy.md "the chase group"); an existing folder must be a
  real directory (not a symlink) owned by the service's uid and writable by nobody else,
  otherwise `UnsafeSocketPath` (exit 2). A path that exists and is not a socket, or is a socket
  owned by another uid, is refused, never replaced.
- **Client** (`check_service_path`): before connecting, the socket's folder and the socket must
  be owned by a *trusted* uid — root, the caller itself, or the configured service user
  (``service.user``, default ``chase``) — and the folder not group/world-writable; after
  connecting, the server's uid (``SO_PEERCRED``, Linux) must be trusted too. Otherwise
  `UntrustedService` (exit 2) and the command does nothing (no direct fallback either).
- **One service per socket and per vehicle port** (`InstanceLock`): ``chase run`` holds an
  exclusive ``flock`` on ``<socket>.lock`` and on ``link-<port key>.lock`` in the socket's
  folder for its whole life, taken before it opens the MAVLink link. A second instance fails at
  once (`AlreadyRunning`, exit 2) and touches nothing. The kernel drops a flock when its
  process dies, so a crashed service never leaves a stale lock behind.

Default locations (``service.control_socket: ""``), in order: ``$RUNTIME_DIRECTORY`` (systemd
sets it from ``RuntimeDirectory=chase``), ``/run/chase``, ``$XDG_RUNTIME_DIR/chase``,
``/tmp/chase-<uid>``.
"""

from __future__ import annotations

import errno
import fcntl
import os
import pwd
import re
import socket
import stat
import struct
from typing import Iterable, Mapping

from companion.errors import ChaseError

SOCKET_NAME = "control.sock"
SYSTEM_DIR = "/run/chase"  # systemd RuntimeDirectory=chase
SYSTEM_SOCKET = os.path.join(SYSTEM_DIR, SOCKET_NAME)
DEFAULT_SERVICE_USER = "chase"  # the account of docs/chase.service (User=chase)
FOLDER_MODE = 0o750  # owner rwx, the chase group may enter (and use the 0660 socket), others nothing
SOCKET_MODE = 0o660
LOCK_MODE = 0o640


class UnsafeSocketPath(ChaseError):
    """The socket's folder or file is not one this service may use safely (exit code 2)."""

    exit_code = 2


class UntrustedService(ChaseError):
    """The socket (or the process behind it) belongs to a user the operator does not trust (exit code 2)."""

    exit_code = 2


class AlreadyRunning(ChaseError):
    """Another `chase run` holds this control socket or this vehicle port (exit code 2)."""

    exit_code = 2


# ------------------------------------------------------------------------------------ paths
def candidate_paths(env: Mapping[str, str] | None = None, uid: int | None = None) -> list[str]:
    """Where a default (``""``) control socket may live, in order of preference."""
    env = os.environ if env is None else env
    uid = os.geteuid() if uid is None else uid
    out: list[str] = []
    runtime = env.get("RUNTIME_DIRECTORY", "").split(":")[0]  # systemd: colon-separated when several
    if os.path.isabs(runtime):
        out.append(os.path.join(runtime, SOCKET_NAME))
    if SYSTEM_SOCKET not in out:
        out.append(SYSTEM_SOCKET)
    xdg = env.get("XDG_RUNTIME_DIR", "")
    if os.path.isabs(xdg):
        out.append(os.path.join(xdg, "chase", SOCKET_NAME))
    out.append(os.path.join("/tmp", f"chase-{uid}", SOCKET_NAME))
    return out


def server_path(configured: str, env: Mapping[str, str] | None = None, uid: int | None = None) -> str:
    """The socket path `chase run` binds: ``configured``; else ``$RUNTIME_DIRECTORY``'s; else the
    first candidate whose folder exists and is ours, or can be created; else the /tmp one (which
    `ensure_private_folder` refuses when another user made it)."""
    if configured:
        return configured
    env = os.environ if env is None else env
    uid = os.geteuid() if uid is None else uid
    candidates = candidate_paths(env, uid)
    if env.get("RUNTIME_DIRECTORY", "").startswith("/"):
        return candidates[0]
    for path in candidates[:-1]:
        folder = os.path.dirname(path)
        try:
            st = os.lstat(folder)
        except FileNotFoundError:
            if path != SYSTEM_SOCKET and os.access(os.path.dirname(folder), os.W_OK | os.X_OK):
                return path  # $XDG_RUNTIME_DIR/chase can be created
            continue
        except OSError:
            continue
        if stat.S_ISDIR(st.st_mode) and st.st_uid == uid:
            return path
    return candidates[-1]


def client_paths(configured: str, env: Mapping[str, str] | None = None, uid: int | None = None) -> list[str]:
    """The socket paths a command tries: ``configured``, else every candidate that exists (or
    cannot be looked at: the permission error is then reported), else all of them (so the
    "no service" message names every place looked in)."""
    if configured:
        return [configured]
    candidates = candidate_paths(env, uid)
    found = []
    for path in candidates:
        try:
            if stat.S_ISSOCK(os.lstat(path).st_mode):
                found.append(path)
        except PermissionError:
            found.append(path)
        except OSError:
            pass
    return found or candidates


def lock_folders(socket_paths: Iterable[str], env: Mapping[str, str] | None = None) -> list[str]:
    """Folders where a service's locks may be: those of ``socket_paths`` and of every default candidate."""
    out: list[str] = []
    for path in [*socket_paths, *candidate_paths(env)]:
        folder = os.path.dirname(os.fspath(path))
        if folder and folder not in out:
            out.append(folder)
    return out


# ------------------------------------------------------------------------------------ server side
def ensure_private_folder(folder: str, uid: int | None = None) -> None:
    """Create ``folder`` (mode 0750) if missing; refuse one that is a symlink, not ours, or writable by others.

    Raises
    ------
    UnsafeSocketPath
        With one line naming the folder, what is wrong and what to do.
    """
    uid = os.geteuid() if uid is None else uid
    try:
        os.mkdir(folder, FOLDER_MODE)
    except FileExistsError:
        pass
    except OSError as exc:
        raise UnsafeSocketPath(
            f"control socket folder {folder}: {exc.strerror or exc} (set service.control_socket)") from None
    try:
        st = os.lstat(folder)
    except OSError as exc:
        raise UnsafeSocketPath(f"control socket folder {folder}: {exc.strerror or exc}") from None
    problem = folder_problem(st, {uid})
    if problem:
        raise UnsafeSocketPath(f"control socket folder {folder} {problem}: refusing to serve there "
                               "(remove it, or set service.control_socket to a folder of this user)")


def folder_problem(st: os.stat_result, owners: Iterable[int]) -> str:
    """Why a folder with ``lstat`` result ``st`` is unsafe for a socket ('' when it is safe)."""
    if stat.S_ISLNK(st.st_mode):
        return "is a symbolic link"
    if not stat.S_ISDIR(st.st_mode):
        return "is not a directory"
    if st.st_uid not in set(owners):
        return f"belongs to uid {st.st_uid}, not to {_uids_text(owners)}"
    if st.st_mode & 0o022:
        return f"is writable by group or others (mode {stat.S_IMODE(st.st_mode):04o})"
    return ""


def check_own_socket_file(path: str, uid: int | None = None) -> bool:
    """True when ``path`` is a socket of ours (may be replaced if stale), False when nothing is there.

    Raises `UnsafeSocketPath` for anything else at ``path`` (a file, a link, another user's socket).
    """
    uid = os.geteuid() if uid is None else uid
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return False
    if not stat.S_ISSOCK(st.st_mode):
        raise UnsafeSocketPath(f"{path} exists and is not a socket: not replacing it")
    if st.st_uid != uid:
        raise UnsafeSocketPath(f"{path} is a socket of uid {st.st_uid}, not created by this service (uid {uid}): "
                               "not replacing it")
    return True


# ------------------------------------------------------------------------------------ client side
def service_uid(name: str) -> int | None:
    """The uid of account ``name`` on this machine (None when there is no such account)."""
    if not name:
        return None
    try:
        return pwd.getpwnam(name).pw_uid
    except KeyError:
        return None


def trusted_uids(service_user: str = DEFAULT_SERVICE_USER) -> frozenset[int]:
    """Who may own the control socket an operator command talks to: root, the caller, the service user."""
    uids = {0, os.geteuid()}
    svc = service_uid(service_user)
    if svc is not None:
        uids.add(svc)
    return frozenset(uids)


def check_service_path(path: str, trusted: Iterable[int]) -> bool:
    """Before connecting: True when ``path`` is a socket in a trusted folder, False when there is none.

    Raises
    ------
    UntrustedService
        The folder or the socket belongs to an untrusted uid, or the folder is writable by others.
    PermissionError
        The folder cannot be entered (the caller is not in the service's group).
    """
    trusted = frozenset(trusted)
    folder = os.path.dirname(path) or "."
    try:
        fst = os.lstat(folder)
    except FileNotFoundError:
        return False
    problem = folder_problem(fst, trusted)
    if problem:
        raise UntrustedService(f"control socket folder {folder} {problem}: not talking to {path}")
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return False
    if not stat.S_ISSOCK(st.st_mode):
        return False
    if st.st_uid not in trusted:
        raise UntrustedService(f"control socket {path} belongs to uid {st.st_uid}, not to {_uids_text(trusted)}: "
                               "not talking to it")
    return True


def peer_uid(sock: socket.socket) -> int | None:
    """The uid of the process at the other end of a connected unix socket (None where unsupported)."""
    opt = getattr(socket, "SO_PEERCRED", None)
    if opt is None:
        return None
    try:
        _pid, uid, _gid = struct.unpack("3i", sock.getsockopt(socket.SOL_SOCKET, opt, struct.calcsize("3i")))
    except OSError:
        return None
    return uid


def _uids_text(uids: Iterable[int]) -> str:
    return "uid " + " or ".join(str(u) for u in sorted(set(uids)))


# ------------------------------------------------------------------------------------ locks
def link_lock_name(kind: str, host: str = "", port: int = 0, device: str = "") -> str | None:
    """The lock file name for a vehicle/car link (None for in-process pipes: nothing to share).

    A UDP listener is keyed by its port alone (``udpin:0.0.0.0:14540`` and
    ``udpin:127.0.0.1:14540`` compete for the same datagrams).
    """
    if kind == "pipe":
        return None
    if kind == "udpin":
        key = f"udp-{port}"
    elif kind == "serial":
        key = "serial-" + device
    else:
        key = f"{kind}-{host}-{port}"
    return "link-" + re.sub(r"[^A-Za-z0-9_.\-]", "_", key) + ".lock"


class InstanceLock:
    """An exclusive, non-blocking ``flock`` on ``path`` held until `release` (or the process dies).

    Raises `AlreadyRunning` (naming ``what`` and the holder's pid) when another process holds it,
    `UnsafeSocketPath` when the file cannot be created (or is a symlink).
    """

    def __init__(self, path: str, what: str) -> None:
        self.path = path
        try:
            self._fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, LOCK_MODE)
        except OSError as exc:
            raise UnsafeSocketPath(f"lock {path}: {exc.strerror or exc}") from None
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = _read_pid(self._fd)
            os.close(self._fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise AlreadyRunning(f"another chase service (pid {holder or '?'}) already holds {what} "
                                     f"(lock {path}): not starting") from None
            raise UnsafeSocketPath(f"lock {path}: {exc.strerror or exc}") from None
        os.ftruncate(self._fd, 0)
        os.write(self._fd, f"{os.getpid()}\n".encode())

    def release(self) -> None:
        """Drop the lock; the file stays (unlinking a lock file races with the next taker)."""
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


def lock_held(path: str) -> bool:
    """True when some process holds the ``flock`` on ``path`` (or it exists and cannot be read: assume held)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except FileNotFoundError:
        return False
    except OSError:
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)  # closing also drops our shared lock
    return False


def _read_pid(fd: int) -> str:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    except OSError:
        return ""
    return text if text.isdigit() else ""


def udp_port_in_use(host: str, port: int) -> bool:
    """True when binding ``host:port`` (UDP, without SO_REUSEADDR) fails because another socket holds it.

    The link binds with SO_REUSEADDR, so two listeners can share a port silently; a bind without
    it sees any existing listener on the port (also one on the wildcard address).
    """
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host or "0.0.0.0", port))
    except OSError as exc:
        return exc.errno == errno.EADDRINUSE
    finally:
        s.close()
    return False
