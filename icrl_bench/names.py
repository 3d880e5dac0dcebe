"""How tables, figures and the leaderboard name and order methods and tasks (as the paper prints them)."""

from __future__ import annotations

from icrl_bench.envs.mujoco_tasks import TASKS

#: Method names as the paper prints them; the ablations are the rows of Table 3.
DISPLAY = {"icsdice": "ICSDICE", "bc": "BC", "ls-iq": "LS-IQ", "smodice": "SMODICE", "smodice-c": "SMODICE-c",
           "optidice-c": "OptiDICE-c", "icsdice-nodiscount": "w/o discount", "icsdice-noconstraint": "w/o constraint",
           "offline-il": "Offline IL", "offline-il-rewards": "Offline IL + rewards",
           "icsdice-forward": "ICSDICE forward stage"}
PAPER_ORDER = ["bc", "ls-iq", "smodice", "smodice-c", "offline-il", "offline-il-rewards", "optidice-c", "icsdice"]
ABLATIONS = ["icsdice", "icsdice-nodiscount", "icsdice-noconstraint"]


def display_method(algo: str) -> str:
    return DISPLAY.get(algo, algo)


def display_task(task: str) -> str:
    """``mujoco/ant-ls`` -> ``Ant(LS)``; ``gridworld/setting2`` -> ``Grid setting 2``."""
    kind, _, key = task.partition("/")
    if kind == "mujoco":
        return TASKS[key].name if key in TASKS else key
    if kind == "gridworld" and key.startswith("setting"):
        return f"Grid setting {key[len('setting'):]}"
    return task


def task_order(task: str) -> tuple:
    """Grid worlds first, then the MuJoCo tasks in the order of the paper's tables, then the rest."""
    kind, _, key = task.partition("/")
    keys = list(TASKS)
    return ({"gridworld": 0, "mujoco": 1}.get(kind, 2), keys.index(key) if key in keys else len(keys), task)


def method_order(algo: str) -> tuple:
    """The paper's order of methods, then the ablations, then any other method by name."""
    order = PAPER_ORDER + ABLATIONS[1:]
    return (order.index(algo) if algo in order else len(order), algo)
