"""One registry of methods: a new method is one file and one entry, and every table and figure shows it."""

import dataclasses
import importlib
import json
import sys

import pytest

from tests.conftest import TINY_BUDGET, run_cli
from trl_unlearn.methods import REGISTRY, colour, run_name
from trl_unlearn.report.figures import report_figures
from trl_unlearn.report.tables import build_report, load_runs

TOY = '''
"""A toy method: hands the agent back unchanged, with a curve of `steps` points."""

from dataclasses import dataclass

from trl_unlearn.methods import Method, MethodOutcome, register
from trl_unlearn.common.validation import POSITIVE_INT, setting


@dataclass
class ToyConfig:
    name: str = "toy"
    """the registry entry that runs it"""
    steps: int = setting(3, POSITIVE_INT)
    """curve points"""


def run(ctx):
    agent = ctx.agent.clone()
    curve = [{"step": step, **ctx.curve_point(agent)} for step in range(ctx.config.steps)]
    return MethodOutcome(agent, ctx.config.steps, 0, curve)


register(Method("toy", ToyConfig, run, label="toy", colour="tab:olive", order=7), preset=True)
'''


@pytest.fixture
def toy_module(tmp_path, monkeypatch):
    (tmp_path / "toy_method.py").write_text(TOY)
    monkeypatch.syspath_prepend(str(tmp_path))
    module = importlib.import_module("toy_method")
    yield module
    REGISTRY.pop("toy")
    sys.modules.pop("toy_method")


@pytest.mark.slow
def test_a_registered_method_runs_from_the_cli_and_shows_in_the_report_and_a_figure(
    cache_dir, tmp_path, toy_module
):
    launcher = tmp_path / "run_with_toy.py"
    launcher.write_text("import toy_method  # noqa: F401\nfrom trl_unlearn.__main__ import cli\n\ncli()\n")
    common = [*TINY_BUDGET, "method=toy", "hydra.run.dir=run"]
    result = run_cli(*common, "method.steps=abc", cache=cache_dir, cwd=tmp_path, script=launcher, check=False)
    # The toy's own schema checks its settings, in the same one line as every other setting.
    assert "error: method.steps must be a positive integer up to 1000000000, got 'abc'" in result.stderr
    run_cli(*common, "method.steps=2", cache=cache_dir, cwd=tmp_path, script=launcher)
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["method"] == "toy" and metrics["gradient_steps"] == 2
    assert metrics["method_config"] == {"name": "toy", "steps": 2, "preset": "toy"}

    report = build_report(tmp_path / "run", tmp_path / "report")
    assert "\n| toy | 1 |" in report
    assert (
        "(frf_vs_return_cartpole.png)" in report
        and (tmp_path / "report" / "frf_vs_return_cartpole.png").is_file()
    )


def fake_metrics(method, preset, seed, frf_after):
    def result(frf, ret):
        modes = {
            mode: {"frf": frf, "frf_se": 0.01, "return_mean": ret} for mode in ("sampled", "deterministic")
        }
        return {"frf": frf, "frf_se": 0.01, "return_mean": ret, "obs_mean": [0.1, 0, 0, 0], "modes": modes}

    return {
        "env": "CartPole-v1",
        "region": "x[0] > 0",
        "method": method,
        "seed": seed,
        "base_seed": 44,
        "gradient_steps": 500,
        "env_steps": 50_000 if method in ("finetune", "retrain") else 0,
        "wall_time_s": 1.0,
        "before": result(0.4, 500.0),
        "after": result(frf_after, 490.0),
        "retain_stability": 0.98,
        "random_return": 22.0,
        "method_config": {"name": method, "preset": preset},
        "agent": {"fingerprint": "f44", "label": "44"},
    }


def write_runs(root, presets):
    for i, (method, preset) in enumerate(presets):
        for seed in (42, 43):
            folder = root / f"{i}_{preset}_seed{seed}"
            folder.mkdir(parents=True)
            (folder / "metrics.json").write_text(
                json.dumps(fake_metrics(method, preset, seed, 0.1 + 0.01 * i))
            )
            x = "frames" if method in ("finetune", "retrain") else "step"
            rows = [f"{x},frf,return_mean"] + [f"{step},{0.4 - 0.001 * step},500" for step in (0, 250, 500)]
            (folder / "curve.csv").write_text("\n".join(rows) + "\n")


def test_every_registered_method_that_ran_is_a_row_and_in_every_figure_in_its_own_colour(tmp_path):
    presets = [(name, name) for name in REGISTRY]
    presets += [("paper", "paper_tuned"), ("avoid", "ours")]
    write_runs(tmp_path / "sweep", presets)
    report = build_report(tmp_path / "sweep", tmp_path / "out", figures=False)
    names = {run_name(method, preset) for method, preset in presets}
    assert {"paper", "paper_tuned (paper)", "ours (avoid)", "avoid"} <= names
    for name in names:
        assert f"\n| {name} | 2 |" in report, name

    runs = [r.metrics | {"_path": str(r.path)} for r in load_runs(tmp_path / "sweep")]
    drawn = report_figures(runs, tmp_path / "out")
    groups = {name: set(drawn_groups) for name, (_, drawn_groups) in drawn.items()}
    assert groups["frf_vs_return_cartpole.png"] == groups["summary_cartpole.png"] == names
    stepping = {run_name(m, p) for m, p in presets if m in ("finetune", "retrain")}
    assert groups["curves_cartpole.png"] == names - stepping
    assert groups["retraining_cartpole.png"] == names
    assert len({colour(name) for name in REGISTRY}) == len(REGISTRY)


@pytest.mark.parametrize(
    ("method", "preset", "shown"),
    [
        ("avoid", "avoid", "avoid"),
        ("avoid", "ours", "ours (avoid)"),
        ("paper", "paper", "paper"),
        ("paper", "paper_tuned", "paper_tuned (paper)"),
        # Runs from before method=ours meant avoid: the paper's objective at the tuned settings.
        ("paper", "ours", "ours (paper)"),
        ("no_filter", "paper_no_filter", "paper_no_filter (no_filter)"),
        ("someone_elses", None, "someone_elses"),
    ],
)
def test_a_run_is_named_by_its_preset_and_its_methods_label(method, preset, shown):
    assert run_name(method, preset) == shown


def test_each_cli_preset_records_the_registry_name_of_the_method_it_runs():
    from omegaconf import OmegaConf

    from trl_unlearn.app.config import compose

    names = {
        preset: OmegaConf.to_object(compose([f"method={preset}"])).method.name
        for preset in (
            "avoid",
            "avoid_offline",
            "ours",
            "paper",
            "paper_tuned",
            "no_filter",
            "paper_random",
            "retrain",
        )
    }
    assert names == {
        "avoid": "avoid",
        "avoid_offline": "avoid",
        "ours": "online",
        "paper": "paper",
        "paper_tuned": "paper",
        "no_filter": "no_filter",
        "paper_random": "random",
        "retrain": "retrain",
    }


def test_a_config_class_without_a_name_cannot_be_registered():
    from dataclasses import dataclass

    from trl_unlearn.methods import Method, register

    @dataclass
    class Nameless:
        steps: int = 1

    with pytest.raises(TypeError, match="needs a `name` field"):
        register(Method("nameless", Nameless, lambda ctx: None, "nameless", "black", 9))
    assert "nameless" not in REGISTRY


def test_fourrooms_runs_plan_unless_a_method_is_named_and_avoid_there_keeps_its_preset():
    from trl_unlearn.app.config import compose

    assert compose(["env=fourrooms"]).method.name == "plan"
    assert compose(["env=fourrooms", "method.sharpness=10"]).method.sharpness == 10
    assert compose(["env=fourrooms", "method=paper"]).method.name == "paper"
    assert compose(["env=empty8x8"]).method.name == compose([]).method.name == "online"
    assert compose(["method=ours", "env=fourrooms"]).method.name == "online"
    for overrides in (["method=avoid", "env=fourrooms"], ["method=avoid_fourrooms"]):
        method = compose(overrides).method
        assert (method.name, method.min_evidence, method.env_steps) == ("avoid", 0.0, 20_000), overrides
        assert method.env_check_deterministic, overrides
    avoid = compose(["method=avoid"]).method
    assert compose(["env=empty8x8", "method=avoid"]).method.min_evidence == avoid.min_evidence == 2.0
    assert not avoid.env_check_deterministic


def test_lunarlanders_measured_settings_are_a_named_preset_that_the_headline_command_gets():
    from trl_unlearn.app.config import compose

    for overrides in (["method=avoid", "env=lunarlander"], ["method=avoid_lunarlander"]):
        assert compose(overrides).method.kl_budget == 0.07, overrides
    assert compose(["method=avoid"]).method.kl_budget == 0.1
    assert compose(["method=avoid", "env=lunarlander", "method.kl_budget=0.2"]).method.kl_budget == 0.2
    # The headline command runs online with LunarLander's budget; a setting named on the line still wins.
    for overrides in (["method=ours", "env=lunarlander"], ["env=lunarlander"], ["method=online_lunarlander"]):
        method = compose(overrides).method
        assert (method.name, method.env_steps, method.round_steps, method.round_return_tolerance) == (
            "online",
            320_000,
            20_000,
            0.2,
        ), overrides
        assert method.return_tolerance == 0.05  # the check's: the rounds' alone is wider
    assert compose(["env=lunarlander", "method.env_steps=90000"]).method.env_steps == 90_000
    assert compose([]).method.env_steps == 50_000
    # avoid's env check is on by default, there too; avoid_offline keeps LunarLander's budget without it.
    assert compose(["env=lunarlander", "method=avoid"]).method.env_steps == 20_000
    offline = compose(["method=avoid_offline", "env=lunarlander"]).method
    assert (
        offline.kl_budget == 0.07
        and offline.env_steps == 0 == compose(["method=avoid_offline"]).method.env_steps
    )
    # The paper's objective has no KL budget, and LunarLander gives it none.
    assert "kl_budget" not in compose(["method=paper_tuned", "env=lunarlander"]).method


@pytest.mark.parametrize("old", ["avoidance", "unlearning"])
def test_the_old_module_names_are_gone_after_their_release(old):
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module(f"trl_unlearn.{old}")


def test_a_run_of_0_2_0_that_named_the_papers_objective_ours_is_reported_as_paper(tmp_path):
    write_runs(tmp_path / "sweep", [("ours", "paper")])
    report = build_report(tmp_path / "sweep", tmp_path / "out", figures=False)
    assert "\n| paper | 2 |" in report


def test_no_module_outside_methods_names_a_method():
    """What a method needs and does is declared on its registry entry (its action spaces, its summary
    lines, its next step); the rest of the package reads the entry, never a name."""
    import ast
    from pathlib import Path

    import trl_unlearn

    package = Path(trl_unlearn.__file__).parent
    # The paper's own tables keep the paper's names for its rows: data, not a branch.
    allowed = {package / "report" / "paper_numbers.py", package / "__init__.py"}
    named = []
    for path in package.rglob("*.py"):
        if path.is_relative_to(package / "methods") or path in allowed:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Constant) and node.value in REGISTRY:
                named.append(f"{path.relative_to(package)}:{node.lineno} {node.value!r}")
    assert named == []


def test_a_method_for_discrete_actions_is_refused_on_a_box_env_before_anything_is_read(cache_dir, tmp_path):
    result = run_cli(
        "method=plan", "env=pendulum", "hydra.run.dir=run", cache=cache_dir, cwd=tmp_path, check=False
    )
    assert result.returncode == 2, result.stderr
    (line,) = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert "method=plan handles Discrete actions, and Pendulum-v1's action is a Box" in line
    assert "method=online" in line and "method=avoid" in line
    assert not (tmp_path / "run" / "metrics.json").exists()


def run_toy_in_process(tmp_path, toy_module, runner):
    """``run()`` of the toy method with ``runner`` as its runner, on the shipped agent 44 (the default)."""
    from trl_unlearn import compose, run

    REGISTRY["toy"] = dataclasses.replace(REGISTRY["toy"], run=runner)
    config = compose(["method=toy", *TINY_BUDGET, f"cache_dir={tmp_path / 'cache'}"])
    return run(config, tmp_path / "run", plots=False)


def test_a_method_that_refuses_its_input_says_so_before_any_evaluation_episode(tmp_path, toy_module, monkeypatch):
    from trl_unlearn.app import pipeline
    from trl_unlearn.common.errors import UserError

    evaluated = []
    monkeypatch.setattr(pipeline, "evaluate_both_modes", lambda *args: evaluated.append(args))

    def refuses(ctx):
        raise UserError("nothing to unlearn")

    with pytest.raises(UserError, match="nothing to unlearn"):
        run_toy_in_process(tmp_path, toy_module, refuses)
    assert evaluated == []


def test_a_method_that_edits_the_agent_it_was_given_is_refused_and_writes_no_result(tmp_path, toy_module):
    import torch

    from trl_unlearn.common.errors import UserError
    from trl_unlearn.methods import MethodOutcome

    def edits_in_place(ctx):
        with torch.no_grad():
            next(ctx.agent.module.parameters()).add_(1.0)
        return MethodOutcome(ctx.agent, 1, 0, [])

    with pytest.raises(UserError, match=r"method=toy edited the agent it was given .* ctx\.agent\.clone\(\)"):
        run_toy_in_process(tmp_path, toy_module, edits_in_place)
    assert not (tmp_path / "run" / "metrics.json").exists()
