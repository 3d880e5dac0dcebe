"""The transition model: hashes and exact episode boundaries."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from icrl_bench.dataset import array_sha256, check_transitions
from icrl_bench.errors import DatasetError
from icrl_bench.registry.builders import episodes_to_arrays


def _episodes(lengths, terminal_last):
    eps, s = [], 0
    for n, term in zip(lengths, terminal_last):
        obs = np.arange(s, s + n + 1, dtype=np.int64)
        s += n + 1
        eps.append({"observations": obs[:-1], "next_observations": obs[1:], "actions": np.zeros(n, np.int64),
                    "rewards": np.ones(n), "costs": np.zeros(n),
                    "terminals": np.r_[np.zeros(n - 1, bool), term], "timeouts": np.r_[np.zeros(n - 1, bool), not term]})
    return episodes_to_arrays(eps, [0] * len(eps))


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.integers(1, 6), st.booleans()), min_size=1, max_size=6))
def test_valid_episodes_pass_and_every_corruption_is_caught(spec):
    arrays = _episodes([n for n, _ in spec], [t for _, t in spec])
    check_transitions(arrays)
    n = len(arrays["rewards"])
    # a time-out that is also a terminal
    bad = {k: v.copy() for k, v in arrays.items()}
    bad["terminals"][-1] = bad["timeouts"][-1] = True
    with pytest.raises(DatasetError, match="both a terminal and a time-out"):
        check_transitions(bad)
    # the last step of an episode loses its end flag
    bad = {k: v.copy() for k, v in arrays.items()}
    bad["terminals"][-1] = bad["timeouts"][-1] = False
    with pytest.raises(DatasetError, match="without a terminal"):
        check_transitions(bad)
    if n > 1 and len(spec) > 1:
        # two episodes merged under one id: a transition would cross episodes
        bad = {k: v.copy() for k, v in arrays.items()}
        bad["episode_ids"][:] = 0
        with pytest.raises(DatasetError):
            check_transitions(bad)


def test_timesteps_may_start_late_but_must_be_consecutive():
    arrays = _episodes([4], [False])
    arrays["timesteps"] = arrays["timesteps"] + 100  # an episode cut by a replay-buffer window
    check_transitions(arrays)
    arrays["timesteps"][2] = 0
    with pytest.raises(DatasetError, match="row 2"):
        check_transitions(arrays)


def test_hash_depends_on_content_dtype_and_shape_only():
    a = np.arange(12, dtype=np.float32).reshape(3, 4)
    assert array_sha256(a) == array_sha256(np.asfortranarray(a))  # memory layout does not matter
    assert array_sha256(a) == array_sha256(a.astype(">f4"))  # byte order does not matter
    assert array_sha256(a) != array_sha256(a.reshape(4, 3))
    assert array_sha256(a) != array_sha256(a.astype(np.float64))
    b = a.copy()
    b[2, 3] = np.nextafter(b[2, 3], np.float32(1e9))
    assert array_sha256(a) != array_sha256(b)
    # the documented scheme, computed by hand: sha256("<dtype>|<shape>|" + little-endian bytes)
    import hashlib

    expected = hashlib.sha256(b"<i8|(3,)|" + (0).to_bytes(8, "little") + (1).to_bytes(8, "little")
                              + (2).to_bytes(8, "little")).hexdigest()
    assert array_sha256(np.arange(3, dtype=np.int64)) == expected
