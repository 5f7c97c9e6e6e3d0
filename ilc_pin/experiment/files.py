"""Scenario and sweep files: shipped ones by name, any TOML file by path; their raw tables.

A file must be a regular file of UTF-8 TOML, at most
:data:`~ilc_pin.experiment.limits.MAX_FILE_BYTES` long and nested at most
:data:`~ilc_pin.experiment.limits.MAX_DEPTH` levels; anything else (a folder,
a device, a pipe, bytes that are not UTF-8, a syntax error) is one
:class:`~ilc_pin.errors.ConfigError` line naming the file.
"""

from __future__ import annotations

import copy
import errno
import stat
import sys
from pathlib import Path
from typing import Any

from ..atomic import read_regular
from ..errors import ConfigError
from ..model.loading import BYTE_ORDER_MARKS
from .limits import MAX_DEPTH, MAX_FILE_BYTES, _bytes, check_depth, one_line, plain_name
from .schema import show

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib


def read_named_toml(
    name_or_path: str | Path, folder: Path, kind: str, other: str
) -> dict[str, Any]:
    """A shipped TOML file of ``folder`` by name (no suffix), or any TOML file by path.

    Its table gets ``name`` (the file's stem, made a plain name) unless it names itself.

    Args:
        name_or_path: ``"paper-s1"`` or ``"path/to/file.toml"``.
        folder: Where the shipped files live.
        kind: What they are, for messages ("scenario", "sweep").
        other: How to pass a file of one's own, for messages.
    """
    if not isinstance(name_or_path, (str, Path)) or not str(name_or_path).strip():
        raise ConfigError(f"give a {kind} name or a TOML file, got {show(name_or_path)}")
    if "\0" in str(name_or_path):
        raise ConfigError(f"a {kind} file name cannot hold a NUL character: {show(name_or_path)}")
    text = str(name_or_path)
    path = Path(text)
    if not path.suffix:  # a shipped name, unless it is a path to something on disk
        shipped = folder / f"{text}.toml"
        plain = "/" not in text and "\\" not in text
        if plain and _file_kind(shipped) == "file":
            path = shipped
        elif _file_kind(path) == "missing":
            names = ", ".join(sorted(p.stem for p in folder.glob("*.toml")))
            raise ConfigError(f"no {kind} named {show(text)}; shipped {kind}s: {names} ({other})")
    data = read_toml(path, kind)
    data.setdefault("name", plain_name(path.stem, kind))
    resolve_paths(data, path.resolve().parent)
    return data


def resolve_paths(data: dict[str, Any], folder: Path) -> None:
    """Make a scenario table's relative ``[arm]`` paths absolute, from ``folder`` (in place)."""
    arm = data.get("arm")
    if not isinstance(arm, dict):
        return
    if isinstance(arm.get("urdf"), str) and "\0" not in arm["urdf"]:
        arm["urdf"] = str(folder / Path(arm["urdf"]).expanduser())
    if isinstance(arm.get("package_dirs"), list):
        arm["package_dirs"] = [
            str(folder / Path(p).expanduser()) if isinstance(p, str) and "\0" not in p else p
            for p in arm["package_dirs"]
        ]


def _file_kind(path: Path) -> str:
    """``"file"``, ``"folder"``, ``"missing"``, ``"other"`` (a device, a pipe) or an OS error."""
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        return "missing"
    except NotADirectoryError:
        return "missing"
    except (OSError, ValueError) as e:
        return getattr(e, "strerror", None) or str(e)
    if stat.S_ISREG(mode):
        return "file"
    return "folder" if stat.S_ISDIR(mode) else "other"


def read_toml(path: Path, kind: str = "TOML") -> dict[str, Any]:
    """The table of a TOML file; any problem reading it is one :class:`~.ConfigError` line.

    The file must be a regular file of UTF-8 TOML (a byte-order mark is allowed), at most
    :data:`~.limits.MAX_FILE_BYTES` long and nested at most :data:`~.limits.MAX_DEPTH` levels.
    """
    path = Path(path)
    found = _file_kind(path)
    if found == "missing":
        raise ConfigError(f"{path}: no such {kind} file")
    if found == "folder":
        raise ConfigError(f"{path} is a folder, not a {kind} file; give the .toml file in it")
    if found == "other":
        raise ConfigError(f"{path} is not a regular file (a device or a pipe); give a .toml file")
    if found != "file":
        raise ConfigError(f"{path}: cannot read it ({found})")
    try:
        raw = read_regular(path, MAX_FILE_BYTES)  # /proc/kmsg: EAGAIN, not a hang
    except OSError as e:
        if e.errno == errno.EFBIG:
            raise ConfigError(
                f"{path} is larger than {_bytes(MAX_FILE_BYTES)}, the most a {kind} file may be; "
                "is it the right file?"
            ) from None
        advice = "" if e.errno == errno.EINVAL else "; check its permissions"
        raise ConfigError(f"{path}: cannot read it ({e.strerror or e}){advice}") from e
    encoding = next((name for bom, name in BYTE_ORDER_MARKS if raw.startswith(bom)), "utf-8")
    try:
        text = raw.decode(encoding)  # a byte-order mark (as some editors write) is no TOML
    except UnicodeDecodeError as e:
        line = raw[: e.start].count(b"\n") + 1
        raise ConfigError(
            f"{path}: not {'UTF-8' if encoding == 'utf-8' else encoding.upper()} text (byte "
            f"0x{raw[e.start]:02x} on line {line}); "
            "save the file as UTF-8"
        ) from e
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(one_line(f"{path}: malformed TOML: {e}")) from e
    except RecursionError as e:
        raise ConfigError(
            f"{path}: malformed TOML: nested more than {MAX_DEPTH} levels deep (tables in "
            "tables, lists in lists)"
        ) from e
    check_depth(data, str(path))
    return data


def apply_overrides(data: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """A copy of a scenario table with ``section.key`` (and ``name``, ``description``) values set.

    A None value leaves the key as it is.

    Raises:
        ConfigError: A key that is not ``section.key``, or a section that is not a table.
    """
    data = copy.deepcopy(data)
    for dotted, value in overrides.items():
        if value is None:
            continue
        if dotted in ("name", "description"):
            data[dotted] = value
            continue
        section, _, key = str(dotted).partition(".")
        if not section or not key:
            raise ConfigError(
                f"override {show(dotted)} must be section.key (e.g. learning.trials), "
                "or name or description"
            )
        table = data.setdefault(section, {})
        if not isinstance(table, dict):
            raise ConfigError(f"[{section}] must be a table, got {show(table)}")
        table[key] = value
    return data
