"""Procedural layouts: deterministic, connected, walled, and disjoint across splits."""

import numpy as np
import pytest

from tbro_domains.navigation.env import MultiONEnv
from tbro_domains.navigation.layouts import (
    DEFAULT_SPLIT_SIZE,
    HOUSE_FAMILY,
    SPLIT_SEED_BASE,
    SPLITS,
    Layout,
    generate_layout,
    is_connected,
    layout_distance,
    layout_from_strings,
    layout_split,
    split_distance_report,
    training_pool,
)


def test_same_seed_same_layout_and_different_seeds_differ():
    a = generate_layout(3, "rooms", 17)
    b = generate_layout(3, "rooms", 17)
    c = generate_layout(4, "rooms", 17)
    assert np.array_equal(a.walls, b.walls) and a.digest == b.digest
    assert not np.array_equal(a.walls, c.walls)


@pytest.mark.parametrize("family", ["rooms", "bsp", "house"])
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


def walls_of(rows):
    return np.array([[ch == "#" for ch in row] for row in rows], dtype=bool)


def test_connectivity_check_detects_split_rooms():
    # on raw wall arrays: a disconnected map can no longer be a Layout
    assert not is_connected(walls_of(["#####", "#.#.#", "#####"]))
    assert is_connected(walls_of(["#####", "#...#", "#####"]))
    assert not is_connected(walls_of(["###", "###", "###"]))


def test_layout_rejects_open_border_and_disconnected_free_cells():
    with pytest.raises(ValueError, match=r"solid wall border.*\(4, 1\)"):
        Layout(walls=walls_of(["#####", "#....", "#####"]), family="custom", seed=0)
    with pytest.raises(ValueError, match=r"4-connected: cell \(x, y\) = \(3, 1\)"):
        Layout(walls=walls_of(["#####", "#.#.#", "#####"]), family="custom", seed=0)
    with pytest.raises(ValueError, match="4-connected"):  # a diagonal gap does not connect
        layout_from_strings(["####", "#.##", "##.#", "####"])
    with pytest.raises(ValueError, match="no free cell"):
        layout_from_strings(["###", "###", "###"])
    with pytest.raises(ValueError, match="3x3"):
        Layout(walls=np.ones((2, 5), dtype=bool), family="custom", seed=0)
    with pytest.raises(ValueError, match="same length"):
        layout_from_strings(["#####", "#..#", "#####"])
    ok = layout_from_strings(["#####", "#.#.#", "#...#", "#####"])  # connected through row 2
    assert ok.free_cells().shape == (5, 2)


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


def test_eval_splits_avoid_the_whole_training_pool_not_only_the_first_layouts():
    # 9x9 "rooms" houses have few distinct layouts, so val / test seeds often redraw a training one
    pool = training_pool(9, "rooms")
    assert len({lay.digest for lay in pool}) == len(pool) > 100
    pool_maps = {lay.walls.tobytes() for lay in pool}
    for split in ("val", "test", "test_family"):
        lays = layout_split(split, None, 9, "rooms")
        assert len(lays) == DEFAULT_SPLIT_SIZE[split]
        assert not {lay.walls.tobytes() for lay in lays} & pool_maps, split
    # the collision is real: raw val seeds hit training layouts beyond the first 20
    first_20 = {lay.walls.tobytes() for lay in layout_split("train", 20, 9, "rooms")}
    raw = {generate_layout(SPLIT_SEED_BASE["val"] + i, "rooms", 9).walls.tobytes() for i in range(60)}
    assert raw & (pool_maps - first_20)
    # every train split is a prefix of the pool; it cannot outgrow it
    assert [x.digest for x in layout_split("train", 50, 9, "rooms")] == [x.digest for x in pool[:50]]
    with pytest.raises(ValueError, match="n_layouts"):
        layout_split("train", len(pool) + 1, 9, "rooms")


def test_eval_split_layouts_do_not_depend_on_the_training_split_size():
    a = MultiONEnv(split="test", size=9, n_train_layouts=2, n_layouts=5)
    b = MultiONEnv(split="test", size=9, n_train_layouts=300, n_layouts=5)
    assert [lay.digest for lay in a.layouts] == [lay.digest for lay in b.layouts]


def test_test_family_uses_a_generator_no_training_split_uses():
    assert {lay.family for lay in layout_split("test_family")} == {"bsp"}
    assert HOUSE_FAMILY == "house"
    for s in ("train", "val", "test"):
        assert {lay.family for lay in layout_split(s)} == {"house"}
        assert {lay.family for lay in layout_split(s, None, 17, "rooms")} == {"rooms"}
    assert {lay.family for lay in layout_split("test_family", None, 17, "rooms")} == {"bsp"}
    with pytest.raises(ValueError, match="held out"):
        layout_split("train", None, 17, "bsp")
    assert {lay.family for lay in MultiONEnv(split="val", layout_family="rooms", n_layouts=3).layouts} == {
        "rooms"
    }
    with pytest.raises(ValueError, match="layout_family"):
        MultiONEnv(layout_family="maze")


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
    with pytest.raises(ValueError, match="n_layouts"):
        layout_split("val", True)


def test_layout_distance_is_a_metric_on_small_maps():
    maps = [
        walls_of(["#####", "#...#", "#...#", "#####"]),
        walls_of(["#####", "#.#.#", "#...#", "#####"]),
        walls_of(["#####", "#.#.#", "#.#.#", "#####"]),
        walls_of(["#####", "##..#", "#..##", "#####"]),
    ]
    assert layout_distance(maps[0], maps[1]) == 1 and layout_distance(maps[0], maps[2]) == 2
    assert layout_distance(maps[0], maps[3]) == 2 and layout_distance(maps[1], maps[3]) == 3
    for a in maps:
        assert layout_distance(a, a) == 0
        assert layout_distance(a, a.copy()) == 0
        for b in maps:
            assert layout_distance(a, b) == layout_distance(b, a)
            assert (layout_distance(a, b) == 0) == np.array_equal(a, b)
            for c in maps:
                assert layout_distance(a, c) <= layout_distance(a, b) + layout_distance(b, c)
    lay = layout_from_strings(["#####", "#.#.#", "#...#", "#####"])
    assert layout_distance(lay, maps[0]) == 1  # Layout objects or raw wall maps
    with pytest.raises(ValueError, match="same shape"):
        layout_distance(maps[0], np.ones((3, 5), dtype=bool))


@pytest.mark.parametrize("family", ["house", "rooms"])
def test_split_distance_report_matches_brute_force(family):
    rep = split_distance_report("test", 4, 11, family)
    pool = training_pool(11, family)
    lays = layout_split("test", 4, 11, family)
    brute = [min(layout_distance(lay, p) for p in pool) for lay in lays]
    assert rep["distances"] == brute and rep["n_layouts"] == 4 and rep["pool_size"] == len(pool)
    assert rep["min"] == min(brute) and rep["max"] == max(brute)
    assert rep["median"] == float(np.median(brute)) and rep["mean"] == pytest.approx(np.mean(brute))
    assert min(brute) >= 1  # content-disjoint from the whole pool
    train = split_distance_report("train", 5, 11, family)
    assert train["distances"] == [0] * 5
    assert split_distance_report("test_family", 3, 11, family)["family"] == "bsp"


def test_test_layouts_at_17_are_far_from_every_training_layout():
    # measured (benchmarks/results/nav_layout_distance.md): median 25 cells for "house" (min 5),
    # 9.5 for the earlier "rooms" family; require clearly more than rooms ever gave
    house = split_distance_report("test", None, 17)
    rooms = split_distance_report("test", None, 17, "rooms")
    assert house["family"] == "house" and house["n_layouts"] == 50
    assert house["median"] >= 20 and house["min"] >= 3
    assert house["median"] >= 2 * rooms["median"]
    assert split_distance_report("test_family", None, 17)["median"] >= 20


def test_house_layouts_are_valid_deterministic_and_varied():
    from tbro_domains.navigation.layouts import check_walls

    lays = [generate_layout(seed, "house", 17) for seed in range(40)]
    for seed, lay in enumerate(lays):
        check_walls(lay.walls)
        assert is_connected(lay.walls) and lay.family == "house"
        again = generate_layout(seed, "house", 17)
        assert np.array_equal(again.walls, lay.walls) and again.digest == lay.digest
    assert len({lay.digest for lay in lays}) == 40
    # more structure than a bare box: interior walls and, on average, more than 2 x 2 rooms
    interior = np.array([lay.walls[1:-1, 1:-1].sum() for lay in lays])
    assert (interior >= 15).all()
    for size in (9, 11, 23):
        for seed in range(10):
            check_walls(generate_layout(seed, "house", size).walls)


def test_navigation_config_layout_family_key():
    from tbro_domains.navigation.domain import NavigationConfig

    assert NavigationConfig().layout_family == "house"
    assert NavigationConfig(layout_family="rooms").layout_family == "rooms"
    with pytest.raises(ValueError, match="layout_family"):
        NavigationConfig(layout_family="bsp")
