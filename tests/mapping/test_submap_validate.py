"""Submap validation in whole-array form accepts exactly what the per-item loop accepts.

`Submap.validate` first runs every item check at once (`_items_ok`) and only walks the
items one by one (`_validate_items`, which names the first bad one) when that fails. The
shortcut must never let a bad item through, and a bad submap must get the loop's message.
Each example corrupts one item of a valid submap in one of the ways the loop refuses.
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.mapping import LocalMap, MappingError, Submap


def _valid() -> Submap:
    lm = LocalMap(3)
    rng = np.random.default_rng(1)
    p, yaw = np.zeros(3), 0.0
    for k in range(120):
        p = p + rng.normal(0, 0.6, 3)
        yaw += rng.normal(0, 0.1)
        lm.add_odometry(k * 200_000, p, yaw)
        if k % 3 == 0:
            lm.add_observation(k * 200_000, int(rng.integers(0, 6)), p + rng.normal(0, 2, 3),
                               np.diag(rng.uniform(0.01, 0.1, 3)))
    lm.add_loop_closure(2, 3, 7, np.eye(4), np.eye(6) * 0.01)
    lm.add_loop_closure(4, 9, 1, np.eye(4), np.eye(6) * 0.01)
    lm.flush()
    return lm.view().submap()


BASE = _valid()

CORRUPT = {
    # name -> (field, function(array item) -> corrupted item)
    "nan": ("kf_poses", lambda t: _set(t, (0, 3), np.nan)),
    "skew_rotation": ("kf_poses", lambda t: _set(t, (0, 1), t[0, 1] + 1e-4)),
    "mirror": ("edge_rel", lambda t: t @ np.diag([1.0, 1.0, -1.0, 1.0])),
    "last_row": ("edge_rel", lambda t: _set(t, (3, 0), 1e-6)),
    "asymmetric": ("edge_cov", lambda c: _set(c, (0, 5), c[0, 5] + 1e-3)),
    "not_pd": ("edge_cov", lambda c: c - np.eye(6) * 2 * np.abs(c).max()),
    "obs_not_pd": ("obs_cov_m2", lambda c: _set(_set(c, (0, 1), 5.0), (1, 0), 5.0)),
    "obs_inf": ("obs_pos_m", lambda v: _set(v, (1,), np.inf)),
    "edge_kind": ("edge_kind", lambda _: 7),
    "edge_from": ("edge_from", lambda _: 10_000),
    "edge_to_negative": ("edge_to", lambda _: -1),
    "obs_kf": ("obs_kf", lambda _: -2),
    "obs_tag": ("obs_tag", lambda _: 2**33),
    "fine": ("kf_poses", lambda t: t),
}


def _set(a: np.ndarray, idx: tuple[int, ...], v: float) -> np.ndarray:
    a = np.array(a, dtype=float)
    a[idx] = v
    return a


def _unchecked(**changes: object) -> Submap:
    """A Submap built without validation (so both checks can be run on it)."""
    s = object.__new__(Submap)
    for f in fields(Submap):
        object.__setattr__(s, f.name, changes.get(f.name, getattr(BASE, f.name)))
    s._normalise()
    return s


def _error(fn: object) -> str | None:
    try:
        fn()  # type: ignore[operator]
    except MappingError as e:
        return str(e)
    return None


@settings(max_examples=150, deadline=None, derandomize=True)
@given(kind=st.sampled_from(sorted(CORRUPT)), where=st.floats(0, 1, exclude_max=True))
def test_the_array_checks_pass_exactly_what_the_item_loop_passes(kind: str,
                                                                  where: float) -> None:
    name, bad = CORRUPT[kind]
    arr = np.array(getattr(BASE, name))
    i = int(where * len(arr))
    arr[i] = bad(arr[i])
    s = _unchecked(**{name: arr})
    loop = _error(s._validate_items)
    assert _error(s.validate) == loop
    if loop is not None:
        assert not s._items_ok(), f"{kind} at {i} passed the array checks: {loop}"
    assert (loop is None) == (kind == "fine")


def test_a_valid_submap_takes_the_array_path() -> None:
    assert BASE._items_ok()
    assert BASE.n_keyframes > 15 and len(BASE.edge_kind) > 15 and len(BASE.obs_kf) > 5
