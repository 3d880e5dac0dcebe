"""A recipe: how one dataset id is built (builder, config, seed), and its fingerprint."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Recipe:
    """How one dataset id is built."""

    id: str
    builder: str
    config: dict[str, Any] = field(hash=False)
    seed: int
    description: str
    suite: str
    preset: str | None = None  # None: the same data for every preset
    #: A variant of a task's data for an ablation (e.g. the expert's safe trajectories only): selected by
    #: its full id, never by a task prefix, so a task's default data stays what it was.
    by_id_only: bool = False

    @property
    def version(self) -> int:
        return int(self.id.rsplit("-v", 1)[1])

    @property
    def task(self) -> str:
        """The id's ``namespace/env`` prefix, e.g. ``gridworld/setting1``."""
        return self.id.rsplit("/", 1)[0]

    def fingerprint(self) -> str:
        blob = json.dumps({"builder": self.builder, "config": self.config, "seed": self.seed}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()
