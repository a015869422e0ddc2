"""Reading a user's YAML file with one-line errors (what, where, what to do)."""
from __future__ import annotations

from pathlib import Path

from .errors import MavAhrsError


def read_yaml(path, what: str, missing_hint: str, error=MavAhrsError):
    """Parse ``path``; a missing, unreadable or invalid file raises ``error`` naming ``what`` and the file
    (with the YAML line where the parser stopped)."""
    import yaml

    p = Path(path)
    if not p.exists():
        raise error(f"{what} {p} not found: {missing_hint}")
    try:
        return yaml.safe_load(p.read_text())
    except (OSError, UnicodeDecodeError) as e:
        raise error(f"{what} {p} cannot be read: {e}") from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        raise error(f"{what} {p} is not valid YAML{at}: {getattr(e, 'problem', e)}") from None
