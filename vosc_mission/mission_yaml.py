"""Safe YAML reading of mission files: a size and node budget, no aliases, merge keys or
duplicate keys, one-line errors; `load_mission(path)` and `parse_mission(text)`."""

from __future__ import annotations

import contextlib
import difflib
import os
import stat
from pathlib import Path
from typing import Any

import yaml

from vosc_mission.mission_check import mission_from_dict
from vosc_mission.mission_model import (
    MAX_DEPTH,
    MAX_EVENTS,
    MAX_FILE_BYTES,
    Mission,
    MissionError,
)

# ---------------------------------------------------------------- YAML reading


class _Refused(Exception):
    def __init__(self, message: str, mark: Any = None) -> None:
        super().__init__(message)
        self.message = message
        self.mark = mark


class _NoDuplicateKeys:
    """Constructor mix-in: refuse merge keys and duplicate keys in a mapping."""

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        seen: set[tuple[str, str]] = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                raise _Refused("YAML merge keys (<<) are not allowed", key_node.start_mark)
            if isinstance(key_node, yaml.ScalarNode):
                k = (key_node.tag, key_node.value)
                if k in seen:
                    raise _Refused(f"duplicate key {key_node.value!r}", key_node.start_mark)
                seen.add(k)
        return super().construct_mapping(node, deep=deep)  # type: ignore[misc]


class _StrictLoader(_NoDuplicateKeys, yaml.SafeLoader):
    """Pure-Python SafeLoader refusing anchors, aliases, merge/duplicate keys, deep nesting."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0
        self._nodes = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        event = self.peek_event()
        _check_event(event, self._depth + 1)
        self._nodes += 1
        if self._nodes > MAX_EVENTS:
            raise _Refused(f"too many YAML nodes (> {MAX_EVENTS})", event.start_mark)
        self._depth += 1
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


_CSafeLoader = getattr(yaml, "CSafeLoader", None)  # libyaml: ~20x faster on big hostile files

if _CSafeLoader is not None:

    class _CStrictLoader(_NoDuplicateKeys, _CSafeLoader):  # type: ignore[valid-type,misc]
        """libyaml SafeLoader with the duplicate/merge key checks (events pre-scanned)."""


def _check_event(event: Any, depth: int) -> None:
    if isinstance(event, yaml.AliasEvent):
        raise _Refused(f"YAML aliases are not allowed (*{event.anchor})", event.start_mark)
    if getattr(event, "anchor", None) is not None:
        raise _Refused(f"YAML anchors are not allowed (&{event.anchor})", event.start_mark)
    if depth > MAX_DEPTH:
        raise _Refused(f"nesting deeper than {MAX_DEPTH} levels", event.start_mark)


def _scan_events(text: str) -> None:
    """Refuse anchors, aliases and deep nesting from the libyaml event stream."""
    parser = _CSafeLoader(text)  # type: ignore[misc]
    depth = 0
    count = 0
    try:
        while parser.check_event():
            event = parser.get_event()
            count += 1
            if count > MAX_EVENTS:
                raise _Refused(f"too many YAML nodes (> {MAX_EVENTS})", event.start_mark)
            if isinstance(event, (yaml.SequenceEndEvent, yaml.MappingEndEvent)):
                depth -= 1
                continue
            _check_event(event, depth + 1)
            if isinstance(event, (yaml.SequenceStartEvent, yaml.MappingStartEvent)):
                depth += 1
    finally:
        parser.dispose()


def _where(mark: Any) -> str:
    if mark is None:
        return "<yaml>"
    return f"line {mark.line + 1} column {mark.column + 1}"


def _read_yaml(text: str, source: str) -> Any:
    loader = None
    try:
        if _CSafeLoader is not None:
            _scan_events(text)
            loader = _CStrictLoader(text)
        else:  # pragma: no cover - PyYAML without libyaml
            loader = _StrictLoader(text)
        return loader.get_single_data()
    except _Refused as e:
        raise MissionError(source, _where(e.mark), e.message) from None
    except yaml.reader.ReaderError as e:
        raise MissionError(source, "<yaml>", f"YAML error: unacceptable character "
                           f"#x{e.character:04x} at position {e.position}: {e.reason}") from None
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        parts = [str(x) for x in (e.context, e.problem) if x] or ["unparseable"]
        problem = " ".join(", ".join(parts).split())
        raise MissionError(source, _where(mark), f"YAML error: {problem}") from None
    except yaml.YAMLError as e:
        raise MissionError(source, "<yaml>", f"YAML error: {' '.join(str(e).split())}") from None
    except RecursionError:
        raise MissionError(source, "<yaml>", "nesting too deep") from None
    finally:
        if loader is not None:
            loader.dispose()


def _decode(raw: bytes, source: str) -> str:
    if b"\x00" in raw:
        raise MissionError(source, "<file>", "binary file (contains NUL bytes), not YAML text")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise MissionError(
            source, "<file>",
            f"not UTF-8 text (byte 0x{raw[e.start]:02x} at offset {e.start})",
        ) from None


def _near_misses(path: Path) -> str:
    """'; did you mean A?' naming the mission file whose name is closest to path's, from its
    directory, ./missions and ./missions/cases; '' when none is close."""
    found: dict[str, Path] = {}
    for folder in (path.parent, Path("missions"), Path("missions") / "cases"):
        with contextlib.suppress(OSError):
            for f in sorted(folder.iterdir()):
                if f.suffix in (".yaml", ".yml") and f.is_file():
                    found.setdefault(f.name, f)
    names = difflib.get_close_matches(path.name, list(found), n=1, cutoff=0.6)
    if not names:
        return ""
    return "; did you mean " + " or ".join(str(found[n]) for n in names) + "?"


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission YAML file. Raises MissionError (never another error)."""
    source = str(path)
    p = Path(path)
    try:
        st = os.stat(p)
        if stat.S_ISDIR(st.st_mode):
            raise MissionError(source, "<file>", "is a directory, not a mission file")
        if not stat.S_ISREG(st.st_mode):
            raise MissionError(source, "<file>", "not a regular file")
        if st.st_size > MAX_FILE_BYTES:
            raise MissionError(
                source, "<file>", f"file too large ({st.st_size} bytes > {MAX_FILE_BYTES})"
            )
        with open(p, "rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
    except MissionError:
        raise
    except FileNotFoundError:
        raise MissionError(source, "<file>", "no such file" + _near_misses(p)) from None
    except PermissionError:
        raise MissionError(source, "<file>", "permission denied") from None
    except IsADirectoryError:
        raise MissionError(source, "<file>", "is a directory, not a mission file") from None
    except (OSError, ValueError) as e:
        reason = getattr(e, "strerror", None) or str(e)
        raise MissionError(source, "<file>", f"cannot read ({reason})") from None
    if len(raw) > MAX_FILE_BYTES:
        raise MissionError(source, "<file>", f"file too large (> {MAX_FILE_BYTES} bytes)")
    return parse_mission(raw, source)


def parse_mission(text: str | bytes, source: str = "<string>") -> Mission:
    """Validate mission YAML given as text (or bytes). Raises MissionError."""
    if isinstance(text, bytes):
        if len(text) > MAX_FILE_BYTES:
            raise MissionError(source, "<file>", f"too large (> {MAX_FILE_BYTES} bytes)")
        text = _decode(text, source)
    if len(text) > MAX_FILE_BYTES:
        raise MissionError(source, "<file>", f"too large (> {MAX_FILE_BYTES} characters)")
    if "\x00" in text:
        raise MissionError(source, "<file>", "binary data (contains NUL characters), not YAML")
    data = _read_yaml(text, source)
    if data is None:
        raise MissionError(source, "<document>", "empty file: no mission in it")
    return mission_from_dict(data, source)
