"""The recently opened faces and the last folder, kept in the user's Qt settings."""

from __future__ import annotations

import json
from pathlib import Path

from .state import ROLES

RECENT_LIMIT = 8


class RecentFiles:
    """(role, path) of the faces opened lately, newest first, in a ``QSettings``."""

    def __init__(self, settings):
        self.settings = settings

    def entries(self) -> list[tuple[str, str]]:
        try:
            entries = json.loads(self.settings.value("recent", "[]"))
        except (TypeError, ValueError):
            return []
        return [
            (role, path)
            for role, path in (entry for entry in entries if isinstance(entry, list) and len(entry) == 2)
            if role in ROLES and isinstance(path, str)
        ]

    def remember(self, role: str, path) -> None:
        entry = (role, str(Path(path).resolve()))
        entries = [entry] + [e for e in self.entries() if e != entry]
        self.settings.setValue("recent", json.dumps(entries[:RECENT_LIMIT]))
        self.settings.setValue("folder", str(Path(entry[1]).parent))

    def folder(self) -> str:
        """The folder of the last face opened ("" before any)."""
        return str(self.settings.value("folder", ""))
