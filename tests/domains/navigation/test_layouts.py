"""Procedural layouts: deterministic, connected, walled, and disjoint across splits."""

import numpy as np
import pytest

from tbro_domains.navigation.layouts import (
    DEFAULT_SPLIT_SIZE,
    SPLITS,
    generate_layout,
    is_connected,
    layout_from_strings,
    layout_split,
)


def test_same_seed_same_layout_and_different_seeds_differ():
    a = generate_layout(3, "rooms", 17)
    b = generate_layout(3, "rooms", 17)
    c = generate_layout(4, "rooms", 17)
    assert np.array_equal(a.walls, b.walls) and a.digest == b.digest
    assert not np.array_equal(a.walls, c.walls)


@pytest.mark.parametrize("family", ["rooms", "bsp"])
@pytest.mark.parametrize("size", [9, 17, 23])
def test_layouts_are_connected_walled_houses(family, size):
    for seed in range(15):
        lay = generate_layout(seed, family, size)
        w = lay.walls
        assert w.shape == (size, size)
        assert w[0].all() and w[-1].all() and w[:, 0].all() and w[:, -1].all()
        assert is_connected(w)
        # A house, not an empty box: some interior walls exist.
        assert w[1:-1, 1:-1].any()
        assert (~w).sum() >= size  # and a reasonable amount of floor


def test_connectivity_check_detects_split_rooms():
    lay = layout_from_strings(["#####", "#.#.#", "#####"])
    assert not is_connected(lay.walls)
    assert is_connected(layout_from_strings(["#####", "#...#", "#####"]).walls)


def test_splits_are_disjoint_by_seed_and_content():
    sets = {s: layout_split(s) for s in SPLITS}
    for s in SPLITS:
        assert len(sets[s]) == DEFAULT_SPLIT_SIZE[s]
        assert len({lay.digest for lay in sets[s]}) == len(sets[s])  # no duplicates inside
    assert DEFAULT_SPLIT_SIZE["train"] == 20  # data-scarce default
    for i, a in enumerate(SPLITS):
        for b in SPLITS[i + 1 :]:
            assert not {x.digest for x in sets[a]} & {y.digest for y in sets[b]}, (a, b)
            assert not {x.seed for x in sets[a]} & {y.seed for y in sets[b]}, (a, b)


def test_test_family_uses_a_generator_no_training_split_uses():
    assert {lay.family for lay in layout_split("test_family")} == {"bsp"}
    for s in ("train", "val", "test"):
        assert {lay.family for lay in layout_split(s)} == {"rooms"}


def test_split_size_and_grid_size_are_configurable():
    lays = layout_split("train", 5, 13)
    assert len(lays) == 5 and all(lay.walls.shape == (13, 13) for lay in lays)
    # The first n layouts of a bigger training set are the same layouts.
    assert [x.digest for x in layout_split("train", 8, 13)[:5]] == [x.digest for x in lays]


def test_invalid_arguments_raise():
    with pytest.raises(ValueError, match="split"):
        layout_split("dev")
    with pytest.raises(ValueError, match="family"):
        generate_layout(0, "maze")
    with pytest.raises(ValueError, match="size"):
        generate_layout(0, "rooms", 5)
    with pytest.raises(ValueError, match="n_layouts"):
        layout_split("train", 0)
    with pytest.raises(ValueError, match="border"):
        layout_from_strings(["#####", "#....", "#####"])
