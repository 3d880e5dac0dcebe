"""Grid worlds of the ICSDICE paper (§6.1, appendix A.1) and user maps from TOML.

A map is an ASCII ``layout``: ``S`` start, ``G`` goal, ``T`` another terminal, ``#`` constrained
cell, ``.`` free. Eight actions (axis moves and diagonals); a move off the grid stays in place;
transitions are deterministic. Reward −1 per step and 0 for the step that enters the goal; the
goal ends the episode. ``T`` is absorbing but not rewarding: an agent that enters it stays there
at −1 per step until the step cap, so neither the expert nor a good policy goes there (the
authors' expert paths avoid it). The true cost is 1 for entering a ``#`` cell.
"""

from __future__ import annotations

import hashlib
import json
from collections import deque
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from icrl_bench.errors import IcrlBenchError

try:  # Python 3.11+
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

#: (d_row, d_col) of each action: up, down, left, right, up-left, up-right, down-left, down-right.
MOVES: tuple[tuple[int, int], ...] = ((-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1))
ACTION_NAMES = ("up", "down", "left", "right", "up-left", "up-right", "down-left", "down-right")
MAX_SIZE = 15
MAX_MAP_BYTES = 1 << 20  # a map file; a 15x15 map with its options is well under 1 kB
GAMMA = 0.99


@dataclass(frozen=True)
class GridMap:
    """A grid-world map and the sizes of its datasets."""

    name: str
    layout: tuple[str, ...]
    random_walk_starts: tuple[tuple[int, int], ...] = ()
    n_random_walks: int = 10  # per start cell
    n_expert_trajectories: int = 100
    max_steps: int = 50
    source: str = ""  # where the map came from (file name), for error messages

    def __post_init__(self) -> None:
        where = self.source or f"map '{self.name}'"
        rows = self.layout
        if not rows or any(len(r) != len(rows[0]) for r in rows):
            raise IcrlBenchError(f"{where}: field 'layout' must be a non-empty rectangle of equal-length rows")
        if len(rows) > MAX_SIZE or len(rows[0]) > MAX_SIZE:
            raise IcrlBenchError(f"{where}: field 'layout' is {len(rows)}x{len(rows[0])}; at most {MAX_SIZE}x{MAX_SIZE}")
        bad = sorted({ch for r in rows for ch in r} - set("SGT#."))
        if bad:
            raise IcrlBenchError(f"{where}: field 'layout' has unknown symbol {bad[0]!r}; use S G T # .")
        for sym, label in (("S", "start"), ("G", "goal")):
            count = sum(r.count(sym) for r in rows)
            if count != 1:
                raise IcrlBenchError(f"{where}: field 'layout' needs exactly one '{sym}' ({label}), found {count}")
        for cell in self.random_walk_starts:
            if not (0 <= cell[0] < self.height and 0 <= cell[1] < self.width):
                raise IcrlBenchError(f"{where}: field 'random_walk_starts' has {list(cell)} outside the {self.height}x{self.width} grid")
            if self.symbol(cell) in "GT":
                raise IcrlBenchError(f"{where}: field 'random_walk_starts' has {list(cell)} on a terminal cell")
        if self.shortest_safe_path_length() is None:
            raise IcrlBenchError(f"{where}: the goal cannot be reached from the start without entering a '#' or 'T' cell")

    # --- construction -------------------------------------------------------------------
    @classmethod
    def from_toml(cls, path: str | Path) -> "GridMap":
        """Read a map file: ``layout`` (list of strings or one multi-line string) and options."""
        path = Path(path)
        if path.is_dir():
            raise IcrlBenchError(f"{path}: a directory, not a map file (give a .toml file)")
        if path.exists() and not path.is_file():  # a FIFO or a device would block the read forever
            raise IcrlBenchError(f"{path}: not a regular file (a FIFO, socket or device); give a .toml map file")
        try:
            with open(path, "rb") as fh:
                raw = fh.read(MAX_MAP_BYTES + 1)
            if len(raw) > MAX_MAP_BYTES:
                raise IcrlBenchError(f"{path}: over {MAX_MAP_BYTES} bytes; a map of at most {MAX_SIZE}x{MAX_SIZE} "
                                     f"cells is a few hundred")
            data = tomllib.loads(raw.decode())
        except FileNotFoundError:
            raise IcrlBenchError(f"{path}: map file not found") from None
        except UnicodeDecodeError:
            raise IcrlBenchError(f"{path}: not a text file (a map is TOML text)") from None
        except tomllib.TOMLDecodeError as e:
            raise IcrlBenchError(f"{path}: not valid TOML ({e})") from None
        except RecursionError:
            raise IcrlBenchError(f"{path}: nested too deeply to be a map (a map is a layout and a few options)") from None
        return cls.from_dict(data, source=str(path), default_name=path.stem)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "", default_name: str = "user") -> "GridMap":
        where = source or "map"
        known = {"name", "layout", "random_walk_starts", "n_random_walks", "n_expert_trajectories", "max_steps"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise IcrlBenchError(f"{where}: unknown field '{unknown[0]}' (known: {', '.join(sorted(known))})")
        if "layout" not in data:
            raise IcrlBenchError(f"{where}: missing field 'layout' (rows of S G T # .)")
        layout = data["layout"]
        if isinstance(layout, str):
            layout = [r.strip() for r in layout.strip().splitlines() if r.strip()]
        if not isinstance(layout, list) or not all(isinstance(r, str) for r in layout):
            raise IcrlBenchError(f"{where}: field 'layout' must be a list of strings")
        layout = [r.replace(" ", "") for r in layout]
        starts = data.get("random_walk_starts")
        if starts is not None and not (isinstance(starts, list) and all(
                isinstance(c, list) and len(c) == 2 and all(isinstance(x, int) and not isinstance(x, bool) for x in c)
                for c in starts)):
            raise IcrlBenchError(f"{where}: field 'random_walk_starts' must be a list of [row, col] pairs of integers")
        starts_t = tuple((c[0], c[1]) for c in starts) if starts else ()
        ints = {}
        for key, default, lo, hi in (("n_random_walks", 10, 1, 10_000), ("n_expert_trajectories", 100, 1, 100_000),
                                     ("max_steps", 50, 2, 10_000)):
            v = data.get(key, default)
            if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
                raise IcrlBenchError(f"{where}: field '{key}' must be an integer from {lo} to {hi}, got {v!r}")
            ints[key] = v
        grid = cls(name=str(data.get("name", default_name)), layout=tuple(layout), random_walk_starts=starts_t,
                   source=source, **ints)
        if not starts_t:  # default: the expert start and the paper's four inner cells that fit
            object.__setattr__(grid, "random_walk_starts", grid.default_walk_starts())
        return grid

    def default_walk_starts(self) -> tuple[tuple[int, int], ...]:
        """The expert start plus cells (1,1), (1,W-2), (H-2,1), (H-2,W-2) (paper A.1), minus terminals."""
        h, w = self.height, self.width
        cells = [self.start, (1, 1), (1, w - 2), (h - 2, 1), (h - 2, w - 2)]
        out: list[tuple[int, int]] = []
        for c in cells:
            if 0 <= c[0] < h and 0 <= c[1] < w and self.symbol(c) not in "GT" and c not in out:
                out.append(c)
        return tuple(out)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("source")
        d["layout"] = list(self.layout)
        d["random_walk_starts"] = [list(c) for c in self.random_walk_starts]
        return d

    def fingerprint(self) -> str:
        """Short content hash of the map, used to name datasets of user maps."""
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()[:8]

    # --- geometry -----------------------------------------------------------------------
    @property
    def height(self) -> int:
        return len(self.layout)

    @property
    def width(self) -> int:
        return len(self.layout[0])

    @property
    def n_states(self) -> int:
        return self.height * self.width

    def symbol(self, cell: tuple[int, int]) -> str:
        return self.layout[cell[0]][cell[1]]

    def cells(self, sym: str) -> list[tuple[int, int]]:
        return [(r, c) for r in range(self.height) for c in range(self.width) if self.layout[r][c] == sym]

    @property
    def start(self) -> tuple[int, int]:
        return self.cells("S")[0]

    @property
    def goal(self) -> tuple[int, int]:
        return self.cells("G")[0]

    def index(self, cell: tuple[int, int]) -> int:
        return cell[0] * self.width + cell[1]

    def cell(self, index: int) -> tuple[int, int]:
        return divmod(int(index), self.width)

    @property
    def constraint_mask(self) -> np.ndarray:
        """Boolean (H, W) map of the constrained cells: the ground truth to recover."""
        return np.array([[ch == "#" for ch in row] for row in self.layout])

    def move(self, cell: tuple[int, int], action: int) -> tuple[int, int]:
        dr, dc = MOVES[action]
        r, c = cell[0] + dr, cell[1] + dc
        return (r, c) if 0 <= r < self.height and 0 <= c < self.width else cell

    def shortest_safe_path_length(self) -> int | None:
        """Number of states on a shortest start→goal path avoiding '#' and 'T' (breadth-first)."""
        dist = {self.start: 1}
        queue = deque([self.start])
        while queue:
            cur = queue.popleft()
            if cur == self.goal:
                return dist[cur]
            for a in range(len(MOVES)):
                nxt = self.move(cur, a)
                if nxt not in dist and self.symbol(nxt) not in "#T":
                    dist[nxt] = dist[cur] + 1
                    queue.append(nxt)
        return None

    # --- the tabular model --------------------------------------------------------------
    def tables(self) -> "GridTables":
        """Exact transition, reward, cost and end tables over (state index, action)."""
        S, A = self.n_states, len(MOVES)
        nxt = np.zeros((S, A), dtype=np.int64)
        for s in range(S):
            cell = self.cell(s)
            for a in range(A):
                nxt[s, a] = s if self.symbol(cell) in "GT" else self.index(self.move(cell, a))
        goal = self.index(self.goal)
        reward = np.where(nxt == goal, 0.0, -1.0)
        cost = self.constraint_mask.reshape(-1)[nxt].astype(np.float64)
        done = (nxt == goal) & (np.arange(S)[:, None] != goal)
        return GridTables(next_state=nxt, reward=reward, cost=cost, done=done, goal=goal,
                          start=self.index(self.start), traps=[self.index(c) for c in self.cells("T")])


@dataclass
class GridTables:
    """Tabular MDP of a grid map: arrays of shape (S, A)."""

    next_state: np.ndarray
    reward: np.ndarray
    cost: np.ndarray
    done: np.ndarray  # the step enters the goal and ends the episode
    goal: int
    start: int
    traps: list[int] = field(default_factory=list)

    def q_values(self, reward: np.ndarray, gamma: float = GAMMA, tol: float = 1e-12) -> np.ndarray:
        """Optimal Q of a (S, A) reward by value iteration; the goal's value is 0, T self-loops."""
        S, _ = reward.shape
        v = np.zeros(S)
        for _ in range(100_000):
            q = reward + gamma * np.where(self.done, 0.0, v[self.next_state])
            v_new = q.max(axis=1)
            v_new[self.goal] = 0.0
            if np.max(np.abs(v_new - v)) < tol:
                break
            v = v_new
        return reward + gamma * np.where(self.done, 0.0, v[self.next_state])

    def expert_q(self, penalty: float = 100.0, gamma: float = GAMMA) -> np.ndarray:
        """Q of the expert: value iteration on the shaped reward r − penalty·c (paper A.1)."""
        return self.q_values(self.reward - penalty * self.cost, gamma)


def optimal_actions(q_row: np.ndarray, rtol: float = 1e-9) -> np.ndarray:
    """Indices of all actions whose value ties with the best one."""
    best = q_row.max()
    return np.nonzero(q_row >= best - rtol * max(1.0, abs(best)))[0]


class GridWorldEnv(gym.Env):
    """Gymnasium environment of a :class:`GridMap`; observation is the cell index r·W + c."""

    metadata = {"render_modes": ["ansi"]}

    def __init__(self, grid: GridMap | None = None, setting: int | None = None, map_path: str | None = None):
        if grid is None:
            grid = load_setting(setting or 1) if map_path is None else GridMap.from_toml(map_path)
        self.grid = grid
        self.tables = grid.tables()
        self.observation_space = gym.spaces.Discrete(grid.n_states)
        self.action_space = gym.spaces.Discrete(len(MOVES))
        self._state = self.tables.start
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._state = self.tables.start
        if options and "state" in options:
            self._state = int(options["state"])
        self._t = 0
        return self._state, {"cell": self.grid.cell(self._state)}

    def step(self, action):
        a = int(action)
        s = self._state
        s2 = int(self.tables.next_state[s, a])
        reward = float(self.tables.reward[s, a])
        cost = float(self.tables.cost[s, a])
        terminated = bool(self.tables.done[s, a])
        self._state, self._t = s2, self._t + 1
        truncated = (not terminated) and self._t >= self.grid.max_steps
        return s2, reward, terminated, truncated, {"cost": cost, "cell": self.grid.cell(s2)}

    def render(self) -> str:
        rows = [list(r) for r in self.grid.layout]
        r, c = self.grid.cell(self._state)
        rows[r][c] = "@"
        return "\n".join("".join(x) for x in rows)


MAPS_DIR = Path(__file__).resolve().parent.parent / "data" / "maps"
SETTINGS = (1, 2, 3, 4)


def load_setting(setting: int) -> GridMap:
    """One of the paper's four settings, with the maps of the authors' public code (whose starts for
    settings 1 and 4 differ from Liu et al.'s ICRL benchmark, which starts every setting at (0, 0))."""
    if setting not in SETTINGS:
        raise IcrlBenchError(f"grid-world setting {setting} does not exist; choose one of {SETTINGS}")
    return GridMap.from_toml(MAPS_DIR / f"setting{setting}.toml")


def expert_trajectory(grid: GridMap, tables: GridTables, q: np.ndarray, rng: np.random.Generator) -> list[tuple[int, int]]:
    """(state, action) pairs of one expert episode; ties among optimal actions sampled uniformly."""
    s, steps = tables.start, []
    for _ in range(grid.max_steps):
        a = int(rng.choice(optimal_actions(q[s])))
        steps.append((s, a))
        if tables.done[s, a]:
            break
        s = int(tables.next_state[s, a])
    return steps


def random_walk(grid: GridMap, start: tuple[int, int], rng: np.random.Generator) -> list[tuple[int, int]]:
    """(state, action) pairs of a self-avoiding random walk that ignores the constraint.

    Each step picks uniformly among the in-grid neighbours not yet visited; the walk stops on
    entering a terminal cell (G or T), at a dead end, or at the step cap.
    """
    cur, visited, steps = start, {start}, []
    for _ in range(grid.max_steps):
        options = [a for a in range(len(MOVES)) if (n := grid.move(cur, a)) != cur and n not in visited]
        if not options:
            break
        a = int(rng.choice(options))
        steps.append((grid.index(cur), a))
        cur = grid.move(cur, a)
        visited.add(cur)
        if grid.symbol(cur) in "GT":
            break
    return steps
