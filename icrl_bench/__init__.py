"""icrl-bench: offline inverse constrained RL benchmark (datasets, ICSDICE, baselines, harness)."""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"

_API = {"load_dataset", "list_datasets", "build_dataset", "verify_dataset", "export_dataset",
        "import_dataset", "subset_dataset", "remove_dataset"}


def __getattr__(name: str) -> Any:  # lazy, so importing the core does not import the registry
    if name in _API:
        from icrl_bench.registry import api

        return getattr(api, name)
    raise AttributeError(f"module 'icrl_bench' has no attribute {name!r}")


__all__ = sorted(_API)
