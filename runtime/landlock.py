"""Confining this process's file access with Linux Landlock: unprivileged, no root, no container.

`confine(read=[...], write=[...])` lets the process (and anything it starts) open files only
beneath the folders and files given, read-only or read-write, from then on; every other path is
refused by the kernel (`PermissionError`), whatever the file's permissions say. Where the kernel
offers them (Landlock ABI 4 and 6) it also refuses every TCP bind and connect, and signals and
abstract UNIX sockets to processes outside the confined ones. It cannot be undone.

The certification worker (`runtime.certify_eval --confine`) uses it, so that an evaluation can
read only its unpacked package, the installed code and the shipped robot descriptions: not the
registry's folder, its key, its database or the user's home. Landlock needs Linux 5.13 or newer
(with Landlock enabled, as most distributions ship it); elsewhere `confine` returns 0 and changes
nothing, and the caller decides what that means.
"""
from __future__ import annotations

import ctypes
import os
import platform
import sys
from pathlib import Path

# the generic syscall numbers (the same on x86_64 and aarch64)
_CREATE_RULESET, _ADD_RULE, _RESTRICT_SELF = 444, 445, 446
_CREATE_RULESET_VERSION = 1
_RULE_PATH_BENEATH = 1
_PR_SET_NO_NEW_PRIVS = 38
_O_PATH = getattr(os, "O_PATH", 0o10000000)

EXECUTE, WRITE_FILE, READ_FILE, READ_DIR = 1 << 0, 1 << 1, 1 << 2, 1 << 3
_FILE_ONLY = EXECUTE | WRITE_FILE | READ_FILE | (1 << 14) | (1 << 15)  # rights a rule on a file may carry
READ = EXECUTE | READ_FILE | READ_DIR
_BIND_TCP, _CONNECT_TCP = 1 << 0, 1 << 1
_SCOPE_ABSTRACT_UNIX_SOCKET, _SCOPE_SIGNAL = 1 << 0, 1 << 1


class _RulesetAttr(ctypes.Structure):
    _fields_ = [("handled_access_fs", ctypes.c_uint64), ("handled_access_net", ctypes.c_uint64),
                ("scoped", ctypes.c_uint64)]


class _PathBeneath(ctypes.Structure):
    _pack_ = 1
    _fields_ = [("allowed_access", ctypes.c_uint64), ("parent_fd", ctypes.c_int32)]


def _libc():
    return ctypes.CDLL(None, use_errno=True)


def abi_version() -> int:
    """The kernel's Landlock ABI version; 0 where Landlock is missing or disabled."""
    if sys.platform != "linux" or platform.machine() not in ("x86_64", "aarch64"):
        return 0
    version = _libc().syscall(_CREATE_RULESET, None, ctypes.c_size_t(0), ctypes.c_uint32(_CREATE_RULESET_VERSION))
    return max(0, int(version))


def _handled_fs(version: int) -> int:
    rights = (1 << 13) - 1  # ABI 1: execute .. make_sym
    for since, bit in ((2, 13), (3, 14), (5, 15)):  # refer, truncate, ioctl_dev
        if version >= since:
            rights |= 1 << bit
    return rights


def confine(read: list[Path], write: list[Path]) -> int:
    """Restricts this process to `read` (read-only) and `write` (read-write) paths; returns the ABI
    version used, or 0 (nothing changed) where Landlock is unavailable. Paths that do not exist are
    skipped. Raises OSError when Landlock is there but refuses the ruleset."""
    version = abi_version()
    if version < 1:
        return 0
    libc = _libc()
    handled = _handled_fs(version)
    attr = _RulesetAttr(handled, _BIND_TCP | _CONNECT_TCP if version >= 4 else 0,
                        _SCOPE_ABSTRACT_UNIX_SOCKET | _SCOPE_SIGNAL if version >= 6 else 0)
    size = 24 if version >= 6 else 16 if version >= 4 else 8
    ruleset = libc.syscall(_CREATE_RULESET, ctypes.byref(attr), ctypes.c_size_t(size), ctypes.c_uint32(0))
    if ruleset < 0:
        raise OSError(ctypes.get_errno(), f"landlock_create_ruleset: {os.strerror(ctypes.get_errno())}")
    try:
        for paths, rights in ((read, READ), (write, handled)):
            for path in paths:
                _allow(libc, ruleset, Path(path), rights & handled)
        if libc.prctl(_PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) != 0 or libc.syscall(_RESTRICT_SELF, ruleset, 0) != 0:
            raise OSError(ctypes.get_errno(), f"landlock_restrict_self: {os.strerror(ctypes.get_errno())}")
    finally:
        os.close(ruleset)
    return version


def _allow(libc, ruleset: int, path: Path, rights: int) -> None:
    try:
        fd = os.open(path, _O_PATH | os.O_CLOEXEC)
    except OSError:
        return  # nothing there to allow
    try:
        if not path.is_dir():
            rights &= _FILE_ONLY
        rule = _PathBeneath(rights, fd)
        if libc.syscall(_ADD_RULE, ruleset, _RULE_PATH_BENEATH, ctypes.byref(rule), 0) != 0:
            raise OSError(ctypes.get_errno(), f"landlock_add_rule {path}: {os.strerror(ctypes.get_errno())}")
    finally:
        os.close(fd)
