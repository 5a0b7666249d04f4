"""Tests of symform.layout: (drone, field) <-> slices of flat vectors, labels, packing.

Expected offsets and labels are written out by hand for small layouts; round trips use
random arrays from the seeded ``rng`` fixture. Every comparison is exact: the layout only
copies floats, it never computes with them.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from symform.layout import AXES, Block, FormationLayout

# one drone: theta (3), omega (3), z (2, default components "0", "1"), flag (1, no component),
# q (2, named components a, b); block size 3 + 3 + 2 + 1 + 2 = 11
BLOCK_SPEC = [("theta", 3, "attitude", "rad"), ("omega", 3, "rate", "rad/s"), ("z", 2),
              ("flag", 1), ("q", 2, "pair", "", ("a", "b"))]
OFFSETS = {"theta": 0, "omega": 3, "z": 6, "flag": 8, "q": 9}   # by hand from BLOCK_SPEC
SIZES = {"theta": 3, "omega": 3, "z": 2, "flag": 1, "q": 2}
BLOCK_SIZE = 11
SHARED_SPEC = [("leader", 3), ("residual", 1)]
SHARED_OFFSETS = {"leader": 0, "residual": 3}
SHARED_SIZES = {"leader": 3, "residual": 1}


@pytest.fixture
def block():
    return Block(BLOCK_SPEC)


@pytest.fixture(params=[1, 3, 5], ids=lambda n: f"N{n}")
def layout(request):
    return FormationLayout(Block(BLOCK_SPEC), request.param, Block(SHARED_SPEC))


def test_block_offsets_and_size(block):
    assert block.size == BLOCK_SIZE
    assert block.names == ("theta", "omega", "z", "flag", "q")
    for name, off in OFFSETS.items():
        assert block.slice(name) == slice(off, off + SIZES[name])
    assert block.field("theta").components == AXES == ("roll", "pitch", "yaw")
    assert block.field("z").components == ("0", "1")
    assert block.field("q").components == ("a", "b")
    assert block.field("theta").unit == "rad" and block.field("theta").doc == "attitude"


def test_layout_size(layout):
    assert layout.size == BLOCK_SIZE * layout.n + 4


def test_slices_contiguous_per_drone(layout):
    n = layout.n
    covered = []
    for drone in range(1, n + 1):
        start = (drone - 1) * BLOCK_SIZE
        stop = start
        for name in ("theta", "omega", "z", "flag", "q"):        # in block order, no gaps
            s = layout.slice(drone, name)
            assert s == slice(start + OFFSETS[name], start + OFFSETS[name] + SIZES[name])
            assert s.start == stop
            stop = s.stop
            covered += list(range(s.start, s.stop))
        assert stop == drone * BLOCK_SIZE                     # drone's block ends where the next begins
    for name in ("leader", "residual"):                        # shared fields after the N blocks
        s = layout.slice(None, name)
        off = n * BLOCK_SIZE + SHARED_OFFSETS[name]
        assert s == slice(off, off + SHARED_SIZES[name])
        covered += list(range(s.start, s.stop))
    assert covered == list(range(layout.size))                # every entry exactly once


@pytest.mark.parametrize("name, component, k", [
    ("theta", "roll", 0), ("theta", "pitch", 1), ("theta", "yaw", 2), ("theta", 2, 2),
    ("omega", "yaw", 2), ("z", "1", 1), ("z", 0, 0), ("flag", "", 0), ("flag", 0, 0), ("q", "b", 1),
])
def test_index_by_component(layout, name, component, k):
    for drone in range(1, layout.n + 1):
        assert layout.index(drone, name, component) == (drone - 1) * BLOCK_SIZE + OFFSETS[name] + k


def test_index_shared(layout):
    base = layout.n * BLOCK_SIZE
    assert layout.index(None, "leader", "pitch") == base + 1
    assert layout.index(None, "residual") == base + 3


def test_indices_match_slices(layout):
    for name in SIZES:
        idx = layout.indices(name)
        assert idx.shape == (layout.n, SIZES[name])
        for drone in range(1, layout.n + 1):
            s = layout.slice(drone, name)
            assert idx[drone - 1].tolist() == list(range(s.start, s.stop))


def test_labels_by_hand():
    lay = FormationLayout(Block([("theta", 3), ("flag", 1)]), 2,
                          Block([("residual", 1), ("leader", 2, "", "", ("x", "y"))]))
    assert lay.labels() == [
        "theta[1].roll", "theta[1].pitch", "theta[1].yaw", "flag[1]",
        "theta[2].roll", "theta[2].pitch", "theta[2].yaw", "flag[2]",
        "residual", "leader.x", "leader.y",
    ]
    assert Block([("theta", 3), ("flag", 1)]).labels() == ["theta.roll", "theta.pitch", "theta.yaw", "flag"]


def test_labels_drones_from_one(layout):
    labels = layout.labels()
    assert len(labels) == layout.size
    assert len(set(labels)) == layout.size                    # unique, so label_index is well defined
    assert labels[layout.index(1, "theta", "roll")] == "theta[1].roll"
    assert labels[layout.index(layout.n, "q", "b")] == f"q[{layout.n}].b"
    assert "theta[0].roll" not in labels
    assert f"theta[{layout.n + 1}].roll" not in labels


def test_label_index_inverts_labels(layout):
    labels = layout.labels()
    for k, lab in enumerate(labels):
        assert layout.label_index(lab) == k
    if layout.n >= 2:
        assert layout.label_index("theta[2].roll") == BLOCK_SIZE + 0
        assert layout.label_index("omega[2].yaw") == BLOCK_SIZE + 5


def test_get_pack_round_trip(layout, rng):
    per_drone = {name: rng.standard_normal((layout.n, size)) for name, size in SIZES.items()}
    shared = {name: rng.standard_normal(size) for name, size in SHARED_SIZES.items()}
    flat = layout.pack({**per_drone, **shared})
    assert flat.shape == (layout.size,)
    for name, v in per_drone.items():
        np.testing.assert_array_equal(layout.get(flat, name), v)
        for drone in range(1, layout.n + 1):                   # and the slices agree with get
            np.testing.assert_array_equal(flat[layout.slice(drone, name)], v[drone - 1])
    for name, v in shared.items():
        np.testing.assert_array_equal(layout.get(flat, name), v)
    # and the other way: a random flat vector survives get -> pack
    x = rng.standard_normal(layout.size)
    names = list(SIZES) + list(SHARED_SIZES)
    np.testing.assert_array_equal(layout.pack({k: layout.get(x, k) for k in names}), x)


def test_get_batched(layout, rng):
    x = rng.standard_normal((4, 2, layout.size))
    got = layout.get(x, "omega")
    assert got.shape == (4, 2, layout.n, 3)
    for drone in range(1, layout.n + 1):
        np.testing.assert_array_equal(got[..., drone - 1, :], x[..., layout.slice(drone, "omega")])
    assert layout.get(x, "leader").shape == (4, 2, 3)


def test_pack_broadcast_and_fill(layout):
    flat = layout.pack({"theta": [1.0, 2.0, 3.0], "flag": 7.0}, fill=-1.0)
    for drone in range(1, layout.n + 1):
        assert flat[layout.slice(drone, "theta")].tolist() == [1.0, 2.0, 3.0]
        assert flat[layout.index(drone, "flag")] == 7.0
        assert flat[layout.slice(drone, "omega")].tolist() == [-1.0] * 3
    assert flat[layout.slice(None, "leader")].tolist() == [-1.0] * 3


def test_block_split(block, rng):
    v = rng.standard_normal(BLOCK_SIZE)
    parts = block.split(v)
    assert list(parts) == list(SIZES)
    for name, part in parts.items():
        np.testing.assert_array_equal(part, v[OFFSETS[name]:OFFSETS[name] + SIZES[name]])


def test_to_dict_round_trip(layout):
    d = layout.to_dict()
    back = FormationLayout.from_dict(json.loads(json.dumps(d)))   # as a result file stores it
    assert back == layout
    assert back.labels() == layout.labels()
    assert back.size == layout.size
    assert back.block.field("q").components == ("a", "b")
    assert back.block.field("theta").unit == "rad"
    assert Block.from_dict(layout.block.to_dict()) == layout.block


def test_layout_equality_distinguishes():
    b = Block(BLOCK_SPEC)
    assert FormationLayout(b, 2) != FormationLayout(b, 3)
    assert FormationLayout(b, 2) != FormationLayout(b, 2, Block([("r", 1)]))
    assert FormationLayout(b, 2) != FormationLayout(Block([("theta", 3)]), 2)


# ---------------------------------------------------------------------- errors
@pytest.mark.parametrize("call", [
    lambda lay: lay.slice(1, "thetaa"),
    lambda lay: lay.index(1, "thetaa"),
    lambda lay: lay.indices("thetaa"),
    lambda lay: lay.get(np.zeros(lay.size), "thetaa"),
    lambda lay: lay.pack({"thetaa": 1.0}),
], ids=["slice", "index", "indices", "get", "pack"])
def test_unknown_field(layout, call):
    with pytest.raises(KeyError) as ei:
        call(layout)
    msg = str(ei.value)
    assert "unknown field 'thetaa'" in msg
    assert "theta, omega, z, flag, q" in msg                  # what was expected


@pytest.mark.parametrize("call", [lambda lay: lay.get(np.zeros(lay.size), "thetaa"),
                                  lambda lay: lay.pack({"thetaa": 1.0})], ids=["get", "pack"])
def test_unknown_field_lists_shared_fields_too(layout, call):
    with pytest.raises(KeyError) as ei:
        call(layout)
    assert "leader, residual" in str(ei.value)


def test_per_drone_field_asked_as_shared(layout):
    with pytest.raises(KeyError, match="unknown field 'theta'; expected one of leader, residual"):
        layout.slice(None, "theta")


@pytest.mark.parametrize("drone", [0, -1, "N+1", True, 1.5])
def test_bad_drone_number(layout, drone):
    drone = layout.n + 1 if drone == "N+1" else drone
    with pytest.raises(IndexError) as ei:
        layout.slice(drone, "theta")
    msg = str(ei.value)
    assert f"between 1 and {layout.n}" in msg and f"received {drone!r}" in msg
    with pytest.raises(IndexError):
        layout.index(drone, "theta", "roll")


@pytest.mark.parametrize("length_change", [-1, 1])
def test_get_wrong_length(layout, length_change):
    bad = np.zeros(layout.size + length_change)
    with pytest.raises(ValueError) as ei:
        layout.get(bad, "theta")
    msg = str(ei.value)
    assert f"length {layout.size}" in msg and f"received shape ({layout.size + length_change},)" in msg


def test_pack_wrong_shape(layout):
    with pytest.raises(ValueError) as ei:
        layout.pack({"theta": np.zeros((layout.n + 1, 3))})
    msg = str(ei.value)
    assert "field 'theta'" in msg and f"shape ({layout.n}, 3)" in msg and f"received shape ({layout.n + 1}, 3)" in msg
    with pytest.raises(ValueError) as ei:
        layout.pack({"leader": [1.0, 2.0]})
    msg = str(ei.value)
    assert "field 'leader'" in msg and "shape (3,)" in msg and "received shape (2,)" in msg


def test_bad_component(layout):
    with pytest.raises(KeyError) as ei:
        layout.index(1, "theta", "roll_")
    msg = str(ei.value)
    assert "'theta'" in msg and "('roll', 'pitch', 'yaw')" in msg and "'roll_'" in msg
    for k in (3, -1):
        with pytest.raises(IndexError) as ei:
            layout.index(1, "theta", k)
        assert "3 components" in str(ei.value) and f"received index {k}" in str(ei.value)


def test_unknown_label(layout):
    with pytest.raises(KeyError) as ei:
        layout.label_index(f"theta[{layout.n + 1}].roll")
    msg = str(ei.value)
    assert f"'theta[{layout.n + 1}].roll'" in msg and "'theta[1].roll'" in msg
    with pytest.raises(KeyError, match="no entries"):
        FormationLayout(Block([]), 2).label_index("x")


@pytest.mark.parametrize("spec, fragments", [
    ([("a", 2), ("a", 1)], ["duplicate field 'a'"]),
    ([("a", 0)], ["field 'a'", "size >= 1"]),
    ([("a", 2, "", "", ("x",))], ["field 'a'", "2 component names", "received 1"]),
], ids=["duplicate", "size-zero", "components"])
def test_block_errors(spec, fragments):
    with pytest.raises(ValueError) as ei:
        Block(spec)
    for frag in fragments:
        assert frag in str(ei.value)
