"""MAVLink 2 signing keys: the key files a config names (``links.signing.key_file``, a
vehicle's ``signing_key_file``), read with every refusal naming the config file and key and
never showing the file's text; and each vehicle's key of a loaded scenario."""

from __future__ import annotations

import os
import stat
from pathlib import Path

from quadlink.config.node import Node
from quadlink.errors import QuadlinkError

KEY_FILE_MAX_BYTES = 4096  # a key file is 64 hex digits and a newline
KEY_HEX_DIGITS = 64
KEY_HINT = (
    '64 hexadecimal digits (a 32-byte MAVLink 2 signing key, e.g. from python -c "import secrets; '
    'print(secrets.token_hex(32))")'
)


def key_file_path(node: Node, name: str) -> str:
    """A key file's path as given (text), resolved against the config file's folder."""
    text = node.string(name, max_len=1000)
    path = Path(os.path.expanduser(text))
    if not path.is_absolute():
        # "<config>": a mapping that came from no file: relative to the working folder
        base = Path() if node.source.startswith("<") or not node.source else Path(node.source).parent
        path = base / path
    return str(path)


def read_key_file(source: str, key: str, path: str) -> tuple[bytes, str | None]:
    """(the key, a warning or None) of the key file at path; a QuadlinkError naming the config
    file, its key and what was expected otherwise. The file's text never goes into a message."""
    where = f"{source}: {key}: {path}"
    try:
        info = os.stat(path)
        if not stat.S_ISREG(info.st_mode):
            raise QuadlinkError(f"{where}: cannot read the key file: not a regular file; expected {KEY_HINT}")
        with open(path, "rb") as f:
            raw = f.read(KEY_FILE_MAX_BYTES + 1)
    except OSError as exc:
        raise QuadlinkError(
            f"{where}: cannot read the key file: {exc.strerror or exc}; expected a file of {KEY_HINT}"
        ) from None
    try:
        digits = raw.decode("ascii").strip()
    except UnicodeDecodeError:
        digits = None
    got = _key_text_problem(raw, digits)
    if got is not None:
        raise QuadlinkError(f"{where}: expected {KEY_HINT} and nothing else, got {got}")
    assert digits is not None
    warning = None
    if info.st_mode & 0o077:
        warning = (
            f"{where}: warning: the signing key file is readable by others (mode "
            f"{stat.S_IMODE(info.st_mode):04o}): chmod 600 it"
        )
    return bytes.fromhex(digits), warning


def _key_text_problem(raw: bytes, digits: str | None) -> str | None:
    """What a key file holds instead of a key (never the text itself), or None."""
    if len(raw) > KEY_FILE_MAX_BYTES:
        return f"more than {KEY_FILE_MAX_BYTES} bytes"
    if digits is None:
        return "bytes that are not ASCII text"
    if not digits:
        return "an empty file"
    if len(digits) != KEY_HEX_DIGITS:
        return f"{len(digits)} characters"
    if any(c not in "0123456789abcdefABCDEF" for c in digits):
        return "64 characters that are not all hexadecimal digits"
    return None
