"""Pin a store's catalogue builds: ``python -m icrl_bench.registry.pin [STORE]`` adds the digests of the
datasets built there from the current recipes to ``registry/digests.lock.json``, under this machine's
platform (:func:`icrl_bench.machine.platform_label`). It refuses any that differ from a digest
this platform already pinned: that machine does not reproduce its own platform's data (library versions?).
Builds a machine kept with ``ICRL_BENCH_ACCEPT_UNPINNED=1`` are what a new platform pins."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from icrl_bench.machine import platform_label
from icrl_bench.registry.catalog import DIGESTS_FILE, PINNED, PLATFORMS, lock_entries
from icrl_bench.registry.store import Store


def pin_store(root: Path | None = None) -> dict[str, str]:
    """The digests of the catalogue datasets in a store (built here from the current recipe), to pin."""
    store, fingerprints = Store(root), lock_entries()
    out = {}
    for i in store.ids():
        m = store.manifest(i)
        if fingerprints.get(i) is not None and m.get("recipe_fingerprint") == fingerprints[i] and "imported" not in m:
            out[i] = m["sha256"]
    return out


def machine_description() -> str:
    """The CPU model and count, for the lock's list of platforms."""
    model = next((line.partition(":")[2].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                  if line.startswith("model name")), "unknown CPU") if Path("/proc/cpuinfo").exists() else "unknown CPU"
    return f"{model}, {os.cpu_count()} vCPUs"


if __name__ == "__main__":
    here, new = platform_label(), pin_store(Path(sys.argv[1]) if len(sys.argv) > 1 else None)
    clash = [i for i in new if PINNED.get(i, {}).get(here, new[i]) != new[i]]
    if clash:
        raise SystemExit(f"{clash[0]}: built with digest {new[clash[0]]}, pinned {PINNED[clash[0]][here]} for "
                         f"{here}: this machine does not reproduce its platform's data (library versions?)")
    digests = {i: dict(PINNED.get(i, {})) for i in sorted({*PINNED, *new})}
    for i, sha in new.items():
        digests[i][here] = sha
    platforms = {**PLATFORMS, here: PLATFORMS.get(here, machine_description())}
    DIGESTS_FILE.write_text(json.dumps({"platforms": platforms, "digests": digests}, indent=2, sort_keys=True) + "\n")
    print(f"wrote {DIGESTS_FILE} ({len(new)} digests of {here} from the store, {len(digests)} ids in all)")
