"""``uanoa-deploy install``: validated config, systemd unit and sysusers entry, written under a root folder.

Everything is checked before anything is written: the config, the companion executable, the checkpoint,
and every target file. A target that exists with other content is left alone unless ``force``; one with
the same content is reported unchanged, so installing twice is harmless. Files are written atomically
(temporary file, then rename).
"""

from __future__ import annotations

import grp
import logging
import os
import pwd
import stat
from dataclasses import dataclass, replace
from pathlib import Path

from companion.deploy.config import ConfigError, DeployConfig, load_config, to_toml
from companion.deploy.systemd import (CONFIG_PATH, SYSUSERS_PATH, UNIT_PATH, UnsupportedOption, companion_argv,
                                      default_exec, render_sysusers, render_unit)
from sim.atomic_file import write_text_atomic

CONFIG_HEADER = ("UANOA companion config, written by `uanoa-deploy install` (reference: docs/deployment.md).\n"
                 "After editing, run `uanoa-deploy install --config THIS_FILE --force` to validate it and\n"
                 "regenerate the service, then `sudo systemctl restart uanoa-companion`.")


log = logging.getLogger(__name__)
SERVICE_GROUPS = ("dialout",)
"""Supplementary groups the unit gives the service user (systemd.render_unit, render_sysusers)."""


class InstallError(RuntimeError):
    """Nothing was written; the message says why and what to do."""


def _identity(user: str) -> tuple[int | None, set[int]]:
    """The user's uid and groups; (None, the service groups) for a user that sysusers has not made yet."""
    groups = set()
    for name in SERVICE_GROUPS:
        try:
            groups.add(grp.getgrnam(name).gr_gid)
        except KeyError:
            pass
    try:
        entry = pwd.getpwnam(user)
    except KeyError:
        return None, groups
    return entry.pw_uid, groups | set(os.getgrouplist(user, entry.pw_gid))


def _allowed(st: os.stat_result, uid: int | None, groups: set[int], bit: int) -> bool:
    """Whether the mode bits grant ``bit`` (4 read, 2 write, 1 execute/search) to that user (root aside)."""
    if uid is not None and st.st_uid == uid:
        return bool(st.st_mode & (bit << 6))
    if st.st_gid in groups:
        return bool(st.st_mode & (bit << 3))
    return bool(st.st_mode & bit)


def unreachable(path: str, user: str, execute: bool = False) -> str | None:
    """Why ``user`` could not read (or run) ``path``, or None: every folder on the way to the file it
    resolves to must be searchable by the user, the file readable (and executable)."""
    uid, groups = _identity(user)
    real = Path(os.path.realpath(path))
    for folder in reversed(real.parents):
        if not _allowed(folder.stat(), uid, groups, 1):
            return f"{user} cannot enter {folder} (mode {stat.S_IMODE(folder.stat().st_mode):o})"
    st = real.stat()
    for bit, what in ((4, "read"), *(((1, "run"),) if execute else ())):
        if not _allowed(st, uid, groups, bit):
            return f"{user} cannot {what} {real} (mode {stat.S_IMODE(st.st_mode):o})"
    return None


def _interpreter(script: str) -> str | None:
    """The #! interpreter of a console script (the venv's python), or None."""
    try:
        with open(script, "rb") as f:
            first = f.readline(4096)
    except OSError:
        return None
    if not first.startswith(b"#!"):
        return None
    words = first[2:].decode(errors="replace").split()
    return words[0] if words and words[0].startswith("/") else None


def _check_service_user_reach(cfg: DeployConfig, exec_path: str) -> None:
    """On a real install, the service user must reach what the unit names: else systemd fails it for ever
    (exit 203 for the executable) or the companion exits 2 (checkpoint, key) and stays down."""
    wanted = [(exec_path, True, "[service] exec")]
    interpreter = _interpreter(exec_path)
    if interpreter:
        wanted.append((interpreter, True, "[service] exec's interpreter"))
    wanted += [(p, False, key) for p, key in ((cfg.checkpoint, "[policy] checkpoint"),
                                              (cfg.signing_key, "[link] signing_key")) if p]
    for path, execute, key in wanted:
        why = unreachable(path, cfg.service_user, execute)
        if why:
            raise InstallError(f"{key}: {why}, so the service would fail at start; put it where the user can "
                               f"reach it (e.g. /opt/uanoa, /etc/uanoa), or chmod/chgrp it")


def _check_log_folder(cfg: DeployConfig, root: Path) -> None:
    """A log folder outside /var/log is not made by systemd (LogsDirectory= is only for /var/log): the
    service user must be able to reach it and write in it, or the companion exits 2 at start and stays
    down. Checked by mode bits on a real install; under ``--root`` only whether it exists."""
    folder, user = cfg.log_folder, cfg.service_user
    fix = f"sudo install -d -o {user} -g {user} {folder} (after systemd-sysusers), or a folder under /var/log"
    if not _exists(root, folder):
        log.warning("[log] folder: %s does not exist and systemd does not create it outside /var/log: %s", folder, fix)
        return
    why = unwritable(folder, user) if root == Path("/") else None
    if why:
        raise InstallError(f"[log] folder: {why}, so the companion would exit 2 at start; {fix}")


def unwritable(folder: str, user: str) -> str | None:
    """Why ``user`` could not create files in ``folder``, or None (also for a user not made yet): every
    folder on the way searchable, the folder itself writable and searchable."""
    uid, groups = _identity(user)
    if uid is None:
        return None
    real = Path(os.path.realpath(folder))
    for parent in reversed(real.parents):
        if not _allowed(parent.stat(), uid, groups, 1):
            return f"{user} cannot enter {parent} (mode {stat.S_IMODE(parent.stat().st_mode):o})"
    st = real.stat()
    if not (_allowed(st, uid, groups, 2) and _allowed(st, uid, groups, 1)):
        return f"{user} cannot write in {real} (mode {stat.S_IMODE(st.st_mode):o})"
    return None


@dataclass(frozen=True)
class Planned:
    path: Path  # where it is written (under root)
    target: str  # where it lives on the boat
    text: str
    status: str  # "new", "unchanged", "differs"


def _under(root: Path, absolute: str) -> Path:
    return root / absolute.lstrip("/")


def _exists(root: Path, path: str) -> bool:
    """``path`` is on the boat: under ``root``, or (when it is not there) on this machine, with a warning
    for a root other than / (an image built here names this machine's path)."""
    if _under(root, path).exists():
        return True
    if Path(path).exists():
        if root != Path("/"):
            log.warning("%s exists on this machine but not under %s: the boat must have it at that path", path,
                        root)
        return True
    return False


def _check_policy_loads(cfg: DeployConfig, root: Path) -> None:
    """Load the policy with the companion's own loader, so a service that could only exit 2 is never installed."""
    from companion.deploy.preflight import load_like_companion
    from companion.policy_runtime import PolicyLoadError

    ckpt = cfg.checkpoint
    if ckpt and not Path(ckpt).exists():
        ckpt = str(_under(root, ckpt))
    try:
        load_like_companion(cfg.policy, ckpt)
    except PolicyLoadError as exc:
        raise InstallError(f"[policy]: the companion could not load it: {exc}") from None


def plan(cfg: DeployConfig, root: Path, options: set[str] | None = None, check_policy: bool = True) -> list[Planned]:
    """The files to write for ``cfg`` under ``root`` and how each compares with what is there.
    ``check_policy``: load the policy as the companion will (imports torch)."""
    exec_path = cfg.exec_path or default_exec()
    if not _exists(root, exec_path):
        raise InstallError(f"[service] exec: {exec_path} does not exist; install the package on the boat "
                           "(pip install uanoa-companion) or set [service] exec to uanoa-companion's path")
    if cfg.checkpoint and not _exists(root, cfg.checkpoint):
        raise InstallError(f"[policy] checkpoint: {cfg.checkpoint} does not exist; copy the checkpoint there "
                           "(uanoa-deploy export makes a TorchScript one) or fix the path")
    if cfg.signing_key:
        if not _exists(root, cfg.signing_key):
            raise InstallError(f"[link] signing_key: {cfg.signing_key} does not exist; write the key there (32 raw "
                               "bytes or a passphrase line), readable by the service user only")
        from sim.mavlink.signing import SigningKeyError, load_key

        try:
            under = _under(root, cfg.signing_key)
            load_key(under if under.exists() else cfg.signing_key)
        except SigningKeyError as exc:
            raise InstallError(f"[link] signing_key: {exc}") from None
    if cfg.log_folder and not Path(cfg.log_folder).is_relative_to("/var/log"):
        _check_log_folder(cfg, root)
    if root == Path("/"):
        _check_service_user_reach(cfg, exec_path)
    if check_policy:
        _check_policy_loads(cfg, root)
    cfg = replace(cfg, exec_path=exec_path)
    try:
        argv = companion_argv(cfg, options)
    except UnsupportedOption as exc:
        raise InstallError(str(exc)) from None
    texts = [(CONFIG_PATH, to_toml(cfg, CONFIG_HEADER)), (UNIT_PATH, render_unit(cfg, exec_path, argv, options)),
             (SYSUSERS_PATH, render_sysusers(cfg))]
    out = []
    for target, text in texts:
        path = _under(root, target)
        if root != Path("/") and not path.resolve().is_relative_to(root.resolve()):
            raise InstallError(f"{path} resolves to {path.resolve()}, outside --root {root} (a symlink?); "
                               "refusing to write there")
        if not path.exists():
            status = "new"
        else:
            try:
                status = "unchanged" if path.read_text() == text else "differs"
            except (OSError, UnicodeDecodeError):
                status = "differs"
        out.append(Planned(path, target, text, status))
    return out


def _write_atomic(path: Path, text: str) -> None:
    write_text_atomic(path, text, mode=0o644)


def install(config_file: str | Path, root: str | Path | None = None, force: bool = False,
            options: set[str] | None = None, check_policy: bool = True) -> list[Planned]:
    """Install under ``root`` (default ``/``, which needs root privileges). Returns the files with their
    status before writing; raises ConfigError or InstallError, in which case nothing was written."""
    cfg = load_config(config_file)
    if root is None:
        if hasattr(os, "geteuid") and os.geteuid() != 0:
            raise InstallError("writing /etc needs root: run `sudo uanoa-deploy install ...`, or pass --root DIR "
                               "to write into a folder")
        root_path = Path("/")
    else:
        root_path = Path(root)
        if root_path.resolve() == Path("/"):
            raise InstallError("--root / would write the real /etc; leave --root out (and use sudo) for that")
    planned = plan(cfg, root_path, options, check_policy)
    differs = [p for p in planned if p.status == "differs"]
    if differs and not force:
        raise InstallError("refusing to overwrite " + ", ".join(str(p.path) for p in differs) +
                           " (different content); compare it with the new one, then rerun with --force")
    for p in planned:
        if p.status != "unchanged":
            _write_atomic(p.path, p.text)
    return planned


__all__ = ["ConfigError", "InstallError", "Planned", "install", "plan"]
