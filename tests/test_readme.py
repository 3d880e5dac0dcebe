"""The README's tour works as written: its quick commands run on a fresh store, and every dataset id it
names is in the catalogue."""

import re
import shlex
from pathlib import Path

import pytest
from cli_runner import invoke

from icrl_bench.registry.catalog import CATALOGUE

pytestmark = pytest.mark.slow  # the slow tier: a dozen commands end to end (about a minute)

README = Path(__file__).resolve().parents[1] / "README.md"
#: Tour commands that take longer than a minute here (MuJoCo data and runs, the whole grid-world suite):
#: named so that a new tour command is either run below or listed here on purpose.
LONG = ("build-data --suite mujoco", "data subset mujoco/", "run --algo icsdice --dataset mujoco/",
        "run-suite --suite gridworld")


def tour_commands() -> list[list[str]]:
    """The commands of the README's tour block, continuation lines joined, comments dropped."""
    text = README.read_text()
    block = text.split("## A tour", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    commands = []
    for line in block.replace("\\\n", " ").splitlines():
        words = shlex.split(line, comments=True)
        if words:
            assert words[0] == "icrl-bench", line
            commands.append(words[1:])
    return commands


def test_the_tour_names_only_datasets_of_the_catalogue():
    ids = {r.id for r in CATALOGUE}
    named = re.findall(r"\b(?:gridworld|mujoco|driving)/[\w-]+/[\w-]+-v\d+\b", README.read_text())
    assert named and not [i for i in named if i not in ids and not i.endswith("-drop-violating-quick-v1")]


def test_the_tours_quick_commands_run_as_written(tmp_path, monkeypatch):
    (tmp_path / "docs").symlink_to(README.parent / "docs")  # the tour's map file, docs/maps/corridor.toml
    monkeypatch.setenv("ICRL_BENCH_HOME", str(tmp_path / "store"))
    ran, skipped = [], []
    for args in tour_commands():
        line = " ".join(args)
        if line.startswith(LONG):
            skipped.append(line)
            continue
        p = invoke(*args, cwd=tmp_path)
        assert p.returncode == 0, f"icrl-bench {line}: {p.stderr[-1500:]}"
        ran.append(line)
    assert len(skipped) == len(LONG) and len(ran) >= 12, (ran, skipped)
    assert (tmp_path / "e.mcap").is_file() and (tmp_path / "runs" / "report" / "report.md").is_file()


def test_the_readmes_headline_is_the_releases():
    """The README's results table is the shipped release's headline.md, word for word (between the
    markers); a README without a release shows none."""
    from icrl_bench.results import DEFAULT_RELEASE, HEADLINE, RESULTS_ROOT

    text = README.read_text()
    shown = text.split("<!-- headline -->")[1] if "<!-- headline -->" in text else None
    release = RESULTS_ROOT / DEFAULT_RELEASE / HEADLINE
    if not release.is_file():
        assert shown is None, "the README shows a headline table but results/ has no release"
        return
    assert shown is not None and shown.strip() == release.read_text().strip()
