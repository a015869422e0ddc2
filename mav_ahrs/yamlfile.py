"""Reading a user's YAML file (params, ``run --config``, CAN profiles) with one-line errors (what, where, what to do).

A settings file is small and flat, so the loader is strict:

* **anchors and aliases are refused** (``&a`` / ``*a``): an alias bomb expands a few hundred bytes into gigabytes;
* **duplicate keys are an error** (PyYAML silently keeps the last one);
* files larger than ``MAX_BYTES`` are refused, and a number too large for Python's int conversion is an error, not
  a traceback.

With libyaml (PyYAML's wheels have it) the file is read by its C parser, ten times faster than the Python one (the
default set is read on every replay: 0.02 s against 0.002); anchors and aliases are then refused from the parser's
events.  Without it, by the Python scanner's own hooks.

``short(value)`` is how an error shows a value: its repr cut to ``SHORT`` characters.
"""
from __future__ import annotations

from pathlib import Path

from .errors import MavAhrsError

MAX_BYTES = 1_000_000
SHORT = 60


def short(value, n: int = SHORT) -> str:
    """repr(value), at most ``n`` characters."""
    r = repr(value)
    return r if len(r) <= n else r[: n - 5] + " …" + r[-2:]


ALIAS_REFUSED = "YAML aliases (*name) are not allowed in a settings file"
ANCHOR_REFUSED = "YAML anchors (&name) are not allowed in a settings file"


def _no_duplicates(base):
    """``base`` (a SafeLoader or CSafeLoader) refusing a mapping with a key twice."""
    import yaml

    class StrictMappings(base):
        def construct_mapping(self, node, deep=False):
            seen = set()
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                try:
                    dup = key in seen
                except TypeError:  # an unhashable key: PyYAML reports it
                    dup = False
                if dup:
                    raise yaml.constructor.ConstructorError(None, None, f"duplicate key {short(key)}",
                                                            key_node.start_mark)
                try:
                    seen.add(key)
                except TypeError:
                    pass
            return super().construct_mapping(node, deep=deep)

    return StrictMappings


def _c_loader():
    """The strict loader on libyaml's parser, or None without libyaml."""
    import yaml

    base = getattr(yaml, "CSafeLoader", None)
    return _no_duplicates(base) if base is not None else None


def _refuse_anchors_c(text: str) -> None:
    """Anchors and aliases from libyaml's events (its scanner has no Python hooks)."""
    import yaml

    for ev in yaml.parse(text, Loader=yaml.CSafeLoader):
        if isinstance(ev, yaml.AliasEvent):
            raise yaml.scanner.ScannerError(None, None, ALIAS_REFUSED, ev.start_mark)
        if getattr(ev, "anchor", None) is not None:
            raise yaml.scanner.ScannerError(None, None, ANCHOR_REFUSED, ev.start_mark)


def _loader():
    import yaml

    class StrictLoader(_no_duplicates(yaml.SafeLoader)):
        def fetch_alias(self):
            raise yaml.scanner.ScannerError(None, None, ALIAS_REFUSED, self.get_mark())

        def fetch_anchor(self):
            raise yaml.scanner.ScannerError(None, None, ANCHOR_REFUSED, self.get_mark())

    return StrictLoader


def parse_yaml(text: str, what: str, error=MavAhrsError):
    """Parse YAML text with the strict loader; errors are one line naming ``what``."""
    import yaml

    try:
        c = _c_loader()
        if c is not None:
            _refuse_anchors_c(text)
            return yaml.load(text, Loader=c)  # noqa: S506 - a CSafeLoader subclass
        return yaml.load(text, Loader=_loader())  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        raise error(f"{what} is not valid YAML{at}: {getattr(e, 'problem', None) or e}") from None
    except (ValueError, OverflowError, RecursionError) as e:  # int('9' * 5000), deeply nested flow collections
        raise error(f"{what}: a value cannot be read ({type(e).__name__}: {short(str(e))})") from None


def read_yaml(path, what: str, missing_hint: str, error=MavAhrsError):
    """Parse ``path``; a missing, unreadable, oversized or invalid file raises ``error`` naming ``what`` and the
    file (with the YAML line where the parser stopped)."""
    p = Path(path)
    if not p.exists():
        raise error(f"{what} {p} not found: {missing_hint}")
    if p.is_dir():
        raise error(f"{what} {p} is a directory: {missing_hint}")
    try:
        size = p.stat().st_size
        if size > MAX_BYTES:
            raise error(f"{what} {p} is {size} bytes: a settings file is at most {MAX_BYTES} bytes")
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise error(f"{what} {p} cannot be read: {e}") from None
    return parse_yaml(text, f"{what} {p}", error)
