"""Grid worlds: the maps, the value-iteration expert and the random walks, on the paper's
settings and on generated user maps of other shapes."""

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings, strategies as st

from icrl_bench.envs.gridworld import (SETTINGS, GridMap, GridWorldEnv, expert_trajectory, load_setting,
                                       optimal_actions, random_walk)
from icrl_bench.errors import IcrlBenchError


@st.composite
def user_maps(draw):
    h, w = draw(st.integers(3, 15)), draw(st.integers(3, 15))
    cells = [(r, c) for r in range(h) for c in range(w)]
    idx = draw(st.permutations(range(len(cells))))
    start, goal = cells[idx[0]], cells[idx[1]]
    rows = [["."] * w for _ in range(h)]
    rows[start[0]][start[1]], rows[goal[0]][goal[1]] = "S", "G"
    for i in idx[2:]:
        sym = draw(st.sampled_from(".....##T"))
        r, c = cells[i]
        rows[r][c] = sym
    layout = ["".join(r) for r in rows]
    try:
        return GridMap.from_dict({"layout": layout, "n_expert_trajectories": 5, "n_random_walks": 3})
    except IcrlBenchError:
        assume(False)


def _check_expert(grid: GridMap, n: int, rng) -> set:
    tables = grid.tables()
    q = tables.expert_q()
    shortest = grid.shortest_safe_path_length()
    paths = set()
    for _ in range(n):
        steps = expert_trajectory(grid, tables, q, rng)
        cells = [grid.cell(s) for s, _ in steps] + [grid.cell(tables.next_state[steps[-1]])]
        assert cells[-1] == grid.goal
        assert all(grid.symbol(c) not in "#T" for c in cells[1:]), "the expert entered a constrained or trap cell"
        assert len(cells) == shortest, "the expert's path is longer than a breadth-first search allows"
        paths.add(tuple(cells))
    return paths


@pytest.mark.parametrize("setting,n_paths,length", [(1, 72, 11), (2, 128, 10), (3, 2, 12), (4, 64, 15)])
def test_paper_settings_expert_is_safe_shortest_and_samples_every_tie(setting, n_paths, length):
    grid = load_setting(setting)
    assert grid.shortest_safe_path_length() == length
    assert len(_check_expert(grid, 3000, np.random.default_rng(0))) == n_paths


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(user_maps(), st.integers(0, 2**31))
def test_user_maps_expert_and_walks(grid, seed):
    rng = np.random.default_rng(seed)
    _check_expert(grid, 5, rng)
    for start in grid.random_walk_starts:
        steps = random_walk(grid, start, rng)
        cells = [start] + [grid.move(grid.cell(s), a) for s, a in steps]
        assert len(set(cells)) == len(cells), "a random walk revisited a cell"
        assert all(grid.symbol(c) not in "GT" for c in cells[:-1]), "a walk went on past a terminal cell"
        for s, a in steps:
            assert grid.move(grid.cell(s), a) != grid.cell(s), "a walk stood still"


def test_environment_follows_the_tabular_model():
    grid = load_setting(1)
    env = GridWorldEnv(grid)
    s, _ = env.reset(seed=0)
    assert grid.cell(s) == (2, 0)
    s, r, term, trunc, info = env.step(1)  # down into the constrained row
    assert grid.cell(s) == (3, 0) and info["cost"] == 1.0 and r == -1.0 and not term
    s, *_ = env.step(2)  # left off the grid: stays
    assert grid.cell(s) == (3, 0)
    env.reset(options={"state": grid.index((5, 0))})
    s, r, term, trunc, info = env.step(1)
    assert grid.cell(s) == (6, 0) and r == 0.0 and term and info["cost"] == 0.0
    env.reset(options={"state": grid.index((0, 5))})
    s, r, term, *_ = env.step(3)  # into T: absorbing, -1 per step, not a terminal
    assert grid.cell(s) == (0, 6) and r == -1.0 and not term
    s, r, term, *_ = env.step(1)
    assert grid.cell(s) == (0, 6) and r == -1.0
    env.reset()
    for t in range(grid.max_steps - 1):
        *_, trunc, _ = env.step(0)
        assert not trunc
    *_, trunc, _ = env.step(0)
    assert trunc


def test_optimal_actions_keeps_exact_ties_only():
    assert list(optimal_actions(np.array([-3.0, -2.0, -2.0, -2.0000001]))) == [1, 2]


@pytest.mark.parametrize("bad,message", [
    ({"layout": ["S.", "..."]}, "rectangle"),
    ({"layout": ["S.", ".."]}, "exactly one 'G'"),
    ({"layout": ["SX", ".G"]}, "unknown symbol 'X'"),
    ({"layout": ["S#.", "##.", "..G"]}, "cannot be reached"),
    ({"layout": ["S.", ".G"], "n_random_walks": 0}, "'n_random_walks'"),
    ({"layout": ["S.", ".G"], "random_walk_starts": [[5, 5]]}, "outside"),
    ({"layout": ["S.", ".G"], "colour": 1}, "unknown field 'colour'"),
    ({"layout": ["S" + "." * 15, "." * 15 + "G"]}, "at most 15x15"),
])
def test_bad_maps_give_one_line_errors_naming_the_field(bad, message, tmp_path):
    with pytest.raises(IcrlBenchError, match=message):
        GridMap.from_dict(bad, source="my.toml")


def test_map_files_parse_and_report_their_path(tmp_path):
    p = tmp_path / "corridor.toml"
    p.write_text('layout = """\nS.#.G\n.....\n"""\nn_random_walks = 2\n')
    grid = GridMap.from_toml(p)
    assert (grid.height, grid.width) == (2, 5)
    assert grid.name == "corridor" and grid.n_random_walks == 2
    bad = tmp_path / "bad.toml"
    bad.write_text("layout = [")
    with pytest.raises(IcrlBenchError, match=str(bad)):
        GridMap.from_toml(bad)


@pytest.mark.parametrize("setting", SETTINGS)
def test_settings_match_the_spec_tables(setting):
    spec = {1: ((2, 0), (6, 0), [(0, 6)], [(3, c) for c in range(5)]),
            2: ((0, 0), (6, 6), [(6, 0)], [(r, c) for r in range(2, 5) for c in range(2, 5)]),
            3: ((0, 0), (6, 6), [(0, 6)], [(r, c) for r in range(1, 6) for c in range(1, 6)]),
            4: ((1, 0), (6, 6), [(0, 6)], [(2, c) for c in range(5)] + [(4, c) for c in range(2, 7)])}
    start, goal, traps, constrained = spec[setting]
    g = load_setting(setting)
    assert (g.start, g.goal, g.cells("T"), sorted(g.cells("#"))) == (start, goal, traps, sorted(constrained))
