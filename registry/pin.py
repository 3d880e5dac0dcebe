"""Pin a store's catalogue builds: ``python -m icrl_bench.registry.pin [STORE]`` adds the digests of the
datasets built there from the current recipes to ``registry/digests.lock.json`` (refusing any that differ
from a digest already pinned: that machine does not reproduce the pinned data)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from icrl_bench.registry.catalog import DIGESTS_FILE, PINNED, lock_entries
from icrl_bench.registry.store import Store


def pin_store(root: Path | None = None) -> dict[str, str]:
    """The digests of the catalogue datasets in a store (those built from the current recipe), to pin."""
    store, fingerprints = Store(root), lock_entries()
    out = {}
    for i in store.ids():
        m = store.manifest(i)
        if fingerprints.get(i) is not None and m.get("recipe_fingerprint") == fingerprints[i] and "imported" not in m:
            out[i] = m["sha256"]
    return out


if __name__ == "__main__":
    new = pin_store(Path(sys.argv[1]) if len(sys.argv) > 1 else None)
    clash = [i for i in new if PINNED.get(i, new[i]) != new[i]]
    if clash:
        raise SystemExit(f"{clash[0]}: built with digest {new[clash[0]]}, pinned {PINNED[clash[0]]}: this "
                         f"machine does not reproduce the pinned data (library versions?)")
    DIGESTS_FILE.write_text(json.dumps({**PINNED, **new}, indent=2, sort_keys=True) + "\n")
    print(f"wrote {DIGESTS_FILE} ({len(new)} digests from the store, {len({**PINNED, **new})} in all)")
