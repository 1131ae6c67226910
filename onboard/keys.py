"""Signing key files: ``onboard keygen`` writes them, the router loads them.

A key file holds the 32-byte secret as 64 hexadecimal characters on one line,
the form PX4's SETUP_SIGNING and pymavlink's ``setup_signing`` take as bytes
(``bytes.fromhex``). It is created with mode 0600 and never overwritten
without ``force``. Loading refuses a file that group or others may access:
whoever can read the key can command the vehicle, and whoever can write it
can lock the ground station out. Nothing here ever prints the key; the
:func:`~onboard.signing.key_fingerprint` tells keys apart.

Configs and missions refer to key files by path, never to key material: a
config value that looks like a key is refused (:func:`check_key_path`).
"""

from __future__ import annotations

import contextlib
import os
import re
import secrets
import stat
from pathlib import Path

from onboard.errors import ConfigError
from onboard.signing import KEY_LEN

__all__ = ["KeyFileError", "check_key_path", "generate_key_file", "load_key"]

_HEX_KEY = re.compile(r"[0-9a-fA-F]{64}")


class KeyFileError(ConfigError):
    """A key file cannot be written or used; ``key`` names the option or config key."""


def check_key_path(text: str, key: str) -> Path:
    """A key file path from an option or config value (refusing key material in its place).

    Raises
    ------
    KeyFileError
        The value is empty or is itself 64 hexadecimal characters.
    """
    if not text:
        raise KeyFileError(key, "must be the path of a key file, got an empty string")
    if _HEX_KEY.fullmatch(text.strip()):
        raise KeyFileError(
            key,
            "this looks like key material: give the path of a key file instead "
            "(create one with `onboard keygen PATH`); configs never hold keys",
        )
    return Path(text).expanduser()


def generate_key_file(path: Path, *, force: bool = False, key: str = "PATH") -> bytes:
    """Write a new random key to ``path`` (mode 0600) and return it.

    The file is written under a temporary name in the same directory and renamed
    into place, so a reader never sees half a key and ``force`` never leaves the
    old file's mode on the new key.

    Raises
    ------
    KeyFileError
        ``path`` exists and ``force`` is false, or it cannot be written.
    """
    if path.exists() and not force:
        raise KeyFileError(key, f"{path} exists; use --force to replace it")
    secret = secrets.token_bytes(KEY_LEN)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        try:
            os.fchmod(fd, 0o600)  # whatever the umask
            os.write(fd, (secret.hex() + "\n").encode("ascii"))
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise KeyFileError(key, f"cannot write {path}: {exc.strerror or exc}") from None
    return secret


def load_key(path: Path, *, key: str = "--key") -> bytes:
    """The 32-byte secret in key file ``path``.

    Raises
    ------
    KeyFileError
        The file is missing, unreadable, accessible by group or others, or does not
        hold exactly 64 hexadecimal characters (the message never shows its content).
    """
    try:
        st = path.stat()
    except OSError as exc:
        raise KeyFileError(key, f"cannot read key file {path}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise KeyFileError(key, f"key file {path} is not a regular file")
    mode = stat.S_IMODE(st.st_mode)
    if mode & 0o077:
        raise KeyFileError(
            key,
            f"key file {path} has mode {mode:04o}: group or others may access it, and whoever "
            f"reads it can command the vehicle; run `chmod 600 {path}`",
        )
    try:
        text = path.read_bytes().decode("ascii").strip()
    except (OSError, UnicodeDecodeError) as exc:
        detail = exc.strerror if isinstance(exc, OSError) else "not ASCII text"
        raise KeyFileError(key, f"cannot read key file {path}: {detail}") from None
    if not _HEX_KEY.fullmatch(text):
        raise KeyFileError(
            key,
            f"key file {path} must hold the {KEY_LEN}-byte key as 64 hexadecimal characters "
            f"on one line (it holds {len(text)} characters; `onboard keygen` writes one)",
        )
    secret = bytes.fromhex(text)
    if not any(secret):
        # PX4 reads an all-zero key as "signing disabled".
        raise KeyFileError(key, f"key file {path} holds the all-zero key, which disables signing")
    return secret
