"""Every file the project reads from its user, checked before it is read, and every name
that becomes a path component, checked before it does (docs/scenarios.md "Files and
names").

Files (scenarios and their ``base`` chain, vehicle files, sweep files, MAVLink signing
key files, Zenoh credential files): a regular file (not a directory, device, FIFO or
socket; a symbolic link is followed, a loop of them is named), at most ``max_bytes``
(``TOML_MAX_BYTES`` for TOML, ``SECRET_MAX_BYTES`` for a key or credential); TOML arrays
and tables nested at most ``MAX_NESTING`` deep, refused by a scan before the parser
sees them (it recurses) and by a walk of what it returns. The file is opened
non-blocking and checked again on the open descriptor, and read no further than its
cap, so a file swapped for a FIFO or a device after the check is refused too.
Every refusal is one ConfigError naming the file and the rule (exit status 2).
The secrets the project writes (keys, credentials) are new 0600 files, never an
existing one (``write_new_secret``).

Names (``run.name``, a sweep's run ids): ``NAME`` (no separator, no ``..``, printable),
at most ``NAME_MAX`` characters; a default directory made of one is checked, resolved,
to be inside its root (``path_inside``).
"""
from __future__ import annotations

import errno
import os
import re
import stat
import tomllib
from pathlib import Path

from runtime.errors import ConfigError

TOML_MAX_BYTES = 4 * 2**20       # a scenario, vehicle or sweep file
SECRET_MAX_BYTES = 4 * 2**10     # a signing key file or a <user>.cred
DICTIONARY_MAX_BYTES = 2**20     # users.txt: one user:password line per process
MAX_NESTING = 32                 # arrays and tables in a TOML file
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
NAME_MAX = 64
_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
          (stat.S_ISSOCK, "a socket"))


def resolved(path) -> Path:
    """``path`` absolute with its symbolic links followed; a loop of them is left as it
    is (never an error here: reading it names the loop)."""
    return Path(os.path.realpath(os.path.expanduser(path)))


def _size(n: int) -> str:
    return f"{n // 2**20} MiB" if n >= 2**20 else f"{n // 2**10} KiB" if n >= 2**10 else f"{n} bytes"


def _refused(path, what: str, exc: OSError) -> ConfigError:
    if exc.errno == errno.ENOENT:
        dangling = " (a symbolic link to a missing file)" if os.path.islink(path) else ""
        return ConfigError(f"{what} not found: {path}{dangling}")
    if exc.errno == errno.ENOTDIR:
        return ConfigError(f"{what} not found: {path} (a part of the path is not a directory)")
    if exc.errno == errno.ELOOP:
        return ConfigError(f"{what} {path}: is a symbolic link loop (its links never reach a file)")
    if exc.errno in (errno.EACCES, errno.EPERM):
        return ConfigError(f"{what} {path}: cannot be read (permission denied)")
    return ConfigError(f"{what} {path}: cannot be read ({exc.strerror or type(exc).__name__})")


def _problem(st: os.stat_result, what: str, max_bytes: int) -> str | None:
    for test, kind in _KINDS:
        if test(st.st_mode):
            return f"is {kind}, not a regular file"
    if not stat.S_ISREG(st.st_mode):
        return "is not a regular file"
    if st.st_size > max_bytes:
        return f"is {st.st_size} bytes; a {what} may have at most {_size(max_bytes)}"
    return None


def check_file(path, what: str, max_bytes: int) -> None:
    """ConfigError unless ``path`` is a regular file of at most ``max_bytes`` (``what``
    names it in the message: "scenario file", "key file", ...). Opens nothing."""
    try:
        st = os.stat(path)
    except OSError as exc:
        raise _refused(path, what, exc) from None
    problem = _problem(st, what, max_bytes)
    if problem:
        raise ConfigError(f"{what} {path}: {problem}")


def read_file(path, what: str, max_bytes: int) -> bytes:
    """The bytes of ``path`` once ``check_file`` passes, checked again on the open file
    and read to at most ``max_bytes``; ConfigError naming the file and the rule."""
    check_file(path, what, max_bytes)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | os.O_NOCTTY)
    except OSError as exc:
        raise _refused(path, what, exc) from None
    try:
        problem = _problem(os.fstat(fd), what, max_bytes)   # swapped since the check?
        if problem:
            raise ConfigError(f"{what} {path}: {problem}")
        chunks, left = [], max_bytes + 1
        while left > 0:
            chunk = os.read(fd, min(left, 2**16))
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
    except OSError as exc:
        raise _refused(path, what, exc) from None
    finally:
        os.close(fd)
    data = b"".join(chunks)
    if len(data) > max_bytes:
        raise ConfigError(f"{what} {path}: is more than {max_bytes} bytes; a {what} may have "
                          f"at most {_size(max_bytes)}")
    return data


def write_new_secret(path, text: str) -> None:
    """A new file ``path`` holding ``text`` (ASCII), mode 0600 whatever the umask; an
    existing file (or link) is never overwritten: FileExistsError."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC | os.O_NOFOLLOW, 0o600)
    try:
        os.fchmod(fd, 0o600)
        data = text.encode("ascii")
        while data:
            data = data[os.write(fd, data):]
    finally:
        os.close(fd)


def check_directory(path, what: str) -> None:
    """ConfigError unless ``path`` is a directory (a symbolic link to one is followed)."""
    try:
        st = os.stat(path)
    except OSError as exc:
        raise _refused(path, what, exc) from None
    if not stat.S_ISDIR(st.st_mode):
        kind = next((k for test, k in _KINDS if test(st.st_mode)), "a regular file")
        raise ConfigError(f"{what} {path}: is {kind}, not a directory")


# ---- TOML --------------------------------------------------------------------------------

_NEXT = re.compile(r"[#\"'\[\]{}]")
_BASIC = re.compile(r'(?:[^"\\\n]|\\.)*')                # inside "...", up to its end
_BASIC_MULTI = re.compile(r'(?:[^"\\]|\\.|"(?!""))*', re.S)   # inside """...""", up to its end


def _string_end(text: str, i: int) -> int:
    """Where the string starting at ``text[i]`` (a quote) ends (past its closing quote)."""
    if text.startswith('"""', i):
        end = _BASIC_MULTI.match(text, i + 3).end()
        return end + 3
    if text.startswith("'''", i):
        end = text.find("'''", i + 3)
        return len(text) if end < 0 else end + 3
    if text[i] == '"':
        return _BASIC.match(text, i + 1).end() + 1
    ends = [e for e in (text.find("'", i + 1), text.find("\n", i + 1)) if e >= 0]
    return min(ends) + 1 if ends else len(text)


def too_deep(text: str, limit: int = MAX_NESTING) -> bool:
    """True if the brackets and braces of TOML ``text`` (outside strings and comments)
    nest more than ``limit`` deep: a linear scan, no recursion."""
    depth, i = 0, 0
    while (m := _NEXT.search(text, i)) is not None:
        i, c = m.start(), m.group()
        if c == "#":
            nl = text.find("\n", i)
            if nl < 0:
                return False
            i = nl + 1
        elif c in "\"'":
            i = _string_end(text, i)
        elif c in "[{":
            depth += 1
            if depth > limit:
                return True
            i += 1
        else:
            depth, i = max(0, depth - 1), i + 1
    return False


def nesting(value) -> int:
    """How deep the dicts and lists of ``value`` nest (a table of scalars: 1), by an
    iterative walk."""
    deepest, todo = 0, [(value, 1)]
    while todo:
        v, d = todo.pop()
        if isinstance(v, dict):
            v = v.values()
        elif not isinstance(v, list):
            continue
        deepest = max(deepest, d)
        todo.extend((c, d + 1) for c in v)
    return deepest


def nesting_rule(limit: int = MAX_NESTING) -> str:
    return f"arrays and tables nest more than {limit} levels deep; at most {limit} are allowed"


def loads_toml(text: str, where: str) -> dict:
    """Parse TOML ``text`` within the nesting rule; ``where`` begins the message
    (e.g. "scenario file x.toml"). TOMLDecodeError is the caller's."""
    if too_deep(text):
        raise ConfigError(f"{where}: {nesting_rule()}")
    try:
        data = tomllib.loads(text)
    except RecursionError:      # the scan should have caught it; never shown as such
        raise ConfigError(f"{where}: {nesting_rule()}") from None
    if nesting(data) > MAX_NESTING:
        raise ConfigError(f"{where}: {nesting_rule()}")
    return data


def read_toml(path, what: str) -> dict:
    """The table of TOML file ``path`` (``what``: "scenario file", "vehicle file",
    "sweep file"): the file rules, UTF-8, valid TOML, the nesting rule; ConfigError
    naming the file otherwise."""
    data = read_file(path, what, TOML_MAX_BYTES)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{what} {path}: is not a text file (TOML expected)") from None
    try:
        return loads_toml(text, f"{what} {path}")
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{what} {path} is not valid TOML: {exc}") from None


# ---- names that become path components ----------------------------------------------------

def shown(value: str, n: int = 40) -> str:
    """``value`` quoted for a message, cut to ``n`` characters."""
    return repr(value) if len(value) <= n else repr(value[:n]) + f"... ({len(value)} characters)"


def name_problem(value: str, limit: int = NAME_MAX, pattern: re.Pattern = NAME,
                 allowed: str = "letters, digits, '.', '_' and '-'") -> str | None:
    """Why ``value`` cannot be a file name of ours, or None: ``pattern`` (by default
    ``NAME``: ``allowed``, starting with a letter or digit; no separator, nothing
    unprintable), no '..', at most ``limit`` characters."""
    if not isinstance(value, str) or not value:
        return "must be a non-empty name"
    if len(value) > limit:
        return f"is {len(value)} characters long; at most {limit}"
    if not pattern.fullmatch(value) or ".." in value:
        return f"must be {allowed} only, starting with a letter or digit, without '..'"
    return None


def path_inside(root: Path, name: str, what: str, option: str = "--out") -> Path:
    """``root / name``, a default directory: ``name`` one safe path component
    (``name_problem`` with room for the suffixes added to it) and the path, resolved,
    inside ``root`` resolved; ConfigError naming ``what`` (and ``option``, the way to
    choose another directory) otherwise."""
    problem = name_problem(name, limit=255)
    if problem:
        raise ConfigError(f"{what} {shown(name)}: {problem}; choose the directory with {option}")
    path = Path(root) / name
    if resolved(path).parent != resolved(root):
        raise ConfigError(f"{what} {path} resolves to {resolved(path)}, outside {root}/ "
                          f"(a symbolic link?); choose the directory with {option}")
    return path
