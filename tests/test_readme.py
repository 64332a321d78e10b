"""The README's quick start, each command run as written (plus small budgets) on the shipped agents.

Each command's outcome is held to what its comment says. A command added to or changed in
the README without an entry here fails the first test, so the two cannot drift apart.
"""

import json
import re
import shlex
from pathlib import Path

import pytest

from tests.conftest import ROOT, run_cli

pytestmark = pytest.mark.slow

# Small budgets that leave every stage in place: fewer stored and evaluation episodes.
SMALL = ["progress=false", "data.episodes=60", "eval.episodes=20", "eval.curve_episodes=4"]


def quick_start() -> list[tuple[str, str]]:
    """``(command, comment)`` for each line of the README's quick-start block."""
    text = (ROOT / "README.md").read_text()
    block = re.search(r"## Quick start\s+```bash\n(.*?)```", text, re.DOTALL).group(1)
    lines = [line.split("  #", 1) for line in block.strip().splitlines()]
    return [(command.strip(), comment.strip()) for command, comment in lines]


def runs(root: Path) -> list[dict]:
    return [json.loads(path.read_text()) for path in sorted(root.rglob("metrics.json"))]


def removes_the_cart_from_the_right(metrics, result):
    (run,) = metrics
    assert not run.get("declined"), run.get("declined")
    assert run["after"]["frf"] <= 0.5 * run["before"]["frf"], (run["before"]["frf"], run["after"]["frf"])


def runs_the_pole_region(metrics, result):
    (run,) = metrics
    assert run["region"] == "x[2] > 0.01" and run["base_seed"] == 44


def runs_agent_42(metrics, result):
    (run,) = metrics
    assert run["base_seed"] == 42 and run["env"] == "CartPole-v1"


def runs_lunarlanders_preset(metrics, result):
    # The cut by about 40% is measured at full budget (benchmarks/results/lunarlander_ours); at these
    # budgets the run holds to the preset and to do-no-harm: kept with no warning, or declined unchanged
    # with a next step.
    (run,) = metrics
    assert run["env"] == "LunarLander-v3" and run["method_config"]["round_return_tolerance"] == 0.2
    assert run["method_config"]["return_tolerance"] == 0.05
    if run["declined"]:
        assert run["after"]["frf"] == run["before"]["frf"], "a decline hands the agent back unchanged"
        assert any(
            line.strip().startswith("next: python -m trl_unlearn") for line in result.stdout.splitlines()
        )
    else:
        assert "warning:" not in result.stdout, result.stdout[-2000:]


def runs_an_action_behaviour(metrics, result):
    (run,) = metrics
    assert run["region"] == "action == 1 and cart_position > 0"


def sweeps_three_agents_and_two_seeds(metrics, result):
    assert sorted((m["base_seed"], m["seed"]) for m in metrics) == [
        (a, s) for a in (42, 43, 44) for s in (1, 2)
    ]


def reports_the_sweep(metrics, result, sweep: Path):
    assert (sweep / "report.md").is_file(), sorted(p.name for p in sweep.iterdir())
    assert list(sweep.glob("*.png")), "the report draws its figures"


def runs_the_papers_setting(metrics, result):
    (run,) = metrics
    assert run["method"] == run["method_config"]["preset"] == "paper"


def trains_and_runs_acrobot(metrics, result):
    (run,) = metrics
    assert run["env"] == "Acrobot-v1"


# One round of 4,000 env steps (and its most likely actions', twice 2,000 in the first round)
# beside the check's 8,000 (two episodes in each of its parts).
LUNARLANDER_SMALL = [
    "method.env_steps=16000",
    "method.round_steps=4000",
    "method.deterministic_steps=2000",
    "method.check_steps=8000",
    "data.episodes=20",
]

# For the commands whose promise is what was run, not what it achieved: the online method at the least
# budget its check allows on CartPole (tests/conftest.py's ONLINE_TINY).
LEAST = [
    "method.env_steps=7000",
    "method.round_steps=1000",
    "method.check_steps=4000",
    "method.deterministic_steps=1000",
    "method.stored_steps=2000",
]

# What each command's comment promises, and the budgets it runs at here beside SMALL.
EXPECTED = {
    "python -m trl_unlearn": (removes_the_cart_from_the_right, []),
    "python -m trl_unlearn region.expr='x[2] > 0.01'": (runs_the_pole_region, LEAST),
    "python -m trl_unlearn base_seed=42": (runs_agent_42, LEAST),
    "python -m trl_unlearn method=ours env=lunarlander": (
        runs_lunarlanders_preset,
        LUNARLANDER_SMALL,
    ),
    "python -m trl_unlearn region.expr='action == 1 and cart_position > 0'": (
        runs_an_action_behaviour,
        LEAST,
    ),
    "python -m trl_unlearn -m base_seed=42,43,44 seed=1,2": (
        sweeps_three_agents_and_two_seeds,
        [*LEAST, "data.episodes=30"],
    ),
    "python -m trl_unlearn.report multirun/<date>/<time>": (reports_the_sweep, []),
    "python -m trl_unlearn method=paper": (runs_the_papers_setting, []),
    "python -m trl_unlearn env.id=Acrobot-v1 region.expr='x[0] > 0.5'": (
        trains_and_runs_acrobot,
        ["agent.total_frames=4096", *LEAST, "data.episodes=20"],
    ),
}


def test_every_quick_start_command_has_its_promise_checked_here():
    assert [command for command, _ in quick_start()] == list(EXPECTED)
    assert all(comment for _, comment in quick_start()), "each command says what it does"


def _runs_on_its_own(command: str) -> bool:
    return not command.startswith("python -m trl_unlearn.report")


# One test per command, so that the workers share them out; the report reads the sweep before it.
@pytest.mark.parametrize(
    "command", [command for command, _ in quick_start() if _runs_on_its_own(command)], ids=str
)
def test_each_quick_start_command_does_what_its_comment_says(command, tmp_path):
    cache = tmp_path / "cache"
    work = tmp_path / "work"
    work.mkdir()
    commands = [line for line, _ in quick_start()]
    following = commands[commands.index(command) + 1 :]
    reports = following[: next((i for i, c in enumerate(following) if _runs_on_its_own(c)), None)]
    args = shlex.split(command)[3:]  # after `python -m trl_unlearn`
    check, budget = EXPECTED[command]
    output = work / "run"
    where = "hydra.sweep.dir" if "-m" in args else "hydra.run.dir"
    result = run_cli(*args, *SMALL, *budget, f"{where}={output}", cache=cache, cwd=work, timeout=900)
    check(runs(output), result)
    for report in reports:
        report_check, _ = EXPECTED[report]
        report_check(
            runs(output), run_cli(str(output), module="trl_unlearn.report", cache=cache, cwd=work), output
        )
