"""Pin a store's catalogue builds: ``python -m icrl_bench.registry.pin [STORE]`` adds the digests of the
datasets built there from the current recipes to ``registry/digests.lock.json``, under this machine's
platform (:func:`icrl_bench.machine.platform_label`). It refuses any that differ from a digest
this platform already pinned: that machine does not reproduce its own platform's data (library versions?).
Builds a machine kept with ``ICRL_BENCH_ACCEPT_UNPINNED=1`` are what a new platform pins: every id
whose bytes match the pins already there, and smoke ids whose bytes differ (test data); an id used for
results keeps one dataset, its first platform's."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from icrl_bench.machine import platform_label
from icrl_bench.registry.catalog import CATALOGUE, DIGESTS_FILE, PINNED, PLATFORMS, lock_entries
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


def merge_pins(pinned: dict[str, dict[str, str]], new: dict[str, str], here: str,
               test_ids: set[str]) -> tuple[dict[str, dict[str, str]], list[str]]:
    """The lock's digests with ``new`` (this platform's builds) added, and the ids left out.

    An id names one dataset: a platform whose build differs from the pins of others adds its own pin
    only for ``test_ids`` (the smoke preset's: test data every CI platform must build); for the rest
    the first platform's bytes stay the catalogue's, and other machines import them (icrl-bench data
    import FILE). A build that differs from this platform's own pin is an error: this machine does not reproduce it."""
    clash = [i for i in new if pinned.get(i, {}).get(here, new[i]) != new[i]]
    if clash:
        raise ValueError(f"{clash[0]}: built with digest {new[clash[0]]}, pinned {pinned[clash[0]][here]} for "
                         f"{here}: this machine does not reproduce its platform's data (library versions?)")
    kept = {i: sha for i, sha in new.items() if not pinned.get(i) or sha in pinned[i].values() or i in test_ids}
    digests = {i: dict(pinned.get(i, {})) for i in sorted({*pinned, *kept})}
    for i, sha in kept.items():
        digests[i][here] = sha
    return digests, sorted(set(new) - set(kept))


if __name__ == "__main__":
    here, new = platform_label(), pin_store(Path(sys.argv[1]) if len(sys.argv) > 1 else None)
    try:
        digests, left_out = merge_pins(PINNED, new, here, {r.id for r in CATALOGUE if r.preset == "smoke"})
    except ValueError as e:
        raise SystemExit(str(e))
    for i in left_out:
        print(f"{i}: left out, this build ({new[i][:12]}) differs from its pins on {', '.join(PINNED[i])}, "
              f"which stay the catalogue's data")
    platforms = {**PLATFORMS, here: PLATFORMS.get(here, machine_description())}
    DIGESTS_FILE.write_text(json.dumps({"platforms": platforms, "digests": digests}, indent=2, sort_keys=True) + "\n")
    print(f"wrote {DIGESTS_FILE} ({len(new) - len(left_out)} digests of {here} from the store, {len(digests)} ids in all)")
