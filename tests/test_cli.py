"""The command line end to end, in subprocesses, on small budgets."""

import json
from pathlib import Path

import pytest

from tests.conftest import AVOID_CHECKS_OFF, ONLINE_TINY, TINY, run_cli
from trl_unlearn.agents.agent import load_agent

pytestmark = pytest.mark.slow


def read_metrics(root):
    found = sorted(root.rglob("metrics.json"))
    return [json.loads(path.read_text()) for path in found]


def test_default_run_writes_every_output(cache_dir, tmp_path):
    result = run_cli(
        *ONLINE_TINY,
        "hydra.run.dir=run",
        cache=cache_dir,
        cwd=tmp_path,
    )
    run = tmp_path / "run"
    for name in ("metrics.json", "curve.csv", "agent.pt", "config.yaml", "curve.png", "occupancy.png"):
        assert (run / name).is_file(), name
    metrics = json.loads((run / "metrics.json").read_text())
    for key in (
        "env",
        "method",
        "seed",
        "gradient_steps",
        "env_steps",
        "wall_time_s",
        "before",
        "after",
        "retain_stability",
        "forget_effectiveness",
    ):
        assert key in metrics
    for key in ("return_mean", "return_std", "frf", "obs_mean", "episodes"):
        assert key in metrics["before"] and key in metrics["after"]
    assert metrics["env"] == "CartPole-v1" and metrics["method"] == "online" and metrics["seed"] == 42
    assert metrics["method_config"]["preset"] == "ours"
    assert 0 < metrics["env_steps"] <= 7000
    online = metrics["online"]
    assert online["rounds"] and online["start"]["episodes"] > 0
    assert metrics["before"]["episodes"] == 4
    curve = (run / "curve.csv").read_text().splitlines()
    assert curve[0] == "step,env_steps,frf,frf_se,return_mean,return_se,episodes,kept"
    assert len(curve) == 1 + len(online["rounds"])
    assert "FRF, sampled" in result.stdout and "outputs:" in result.stdout
    # TorchRL's CSVLogger, the default logger, has the curve and the summary.
    scalars = run / "logs" / "online_seed42" / "scalars"
    assert (scalars / "curve" / "frf.csv").is_file()
    assert (scalars / "after" / "sampled" / "frf.csv").is_file()


def test_overrides_reach_the_run(cache_dir, tmp_path):
    run_cli(
        *TINY,
        "hydra.run.dir=run",
        "method=paper_tuned",
        "method.steps=4",
        "method.lr=1e-3",
        "method.alpha=0.25",
        "method.beta=0.5",
        "eval.episodes=3",
        "seed=7",
        "region.expr=x[0] < 0",
        cache=cache_dir,
        cwd=tmp_path,
    )
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["gradient_steps"] == 4 and metrics["seed"] == 7
    assert metrics["region"] == "x[0] < 0"
    assert metrics["method_config"]["lr"] == 1e-3 and metrics["method_config"]["alpha"] == 0.25
    assert metrics["method_config"]["beta"] == 0.5
    assert metrics["after"]["episodes"] == 3


def test_the_python_api_runs_what_the_cli_runs(cache_dir, tmp_path):
    from omegaconf import OmegaConf

    from trl_unlearn import compose, run

    overrides = [*TINY, "method=paper_tuned", "seed=3"]
    run_cli(*overrides, "hydra.run.dir=cli", cache=cache_dir, cwd=tmp_path)
    config = OmegaConf.to_object(compose([*overrides, f"cache_dir={cache_dir}"]))
    in_process = run(config, tmp_path / "api", preset="paper_tuned", plots=False)
    from_cli = json.loads((tmp_path / "cli" / "metrics.json").read_text())
    timing = ("wall_time_s", "record_hash")  # the hash covers the wall time too
    assert {k: v for k, v in in_process.items() if k not in timing} == {
        k: v for k, v in from_cli.items() if k not in timing
    }


def test_render_writes_a_gif_before_and_after(cache_dir, tmp_path):
    run_cli(*TINY, "method=paper_tuned", "render=true", "hydra.run.dir=run", cache=cache_dir, cwd=tmp_path)
    for name in ("before.gif", "after.gif"):
        assert (tmp_path / "run" / name).read_bytes()[:6] in (b"GIF87a", b"GIF89a")


def test_any_gymnasium_env_by_id(cache_dir, tmp_path):
    run_cli(
        *TINY,
        "hydra.run.dir=run",
        "method=paper_tuned",
        "env.id=Acrobot-v1",
        "region.expr=x[0] > 0.5",
        cache=cache_dir,
        cwd=tmp_path,
    )
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["env"] == "Acrobot-v1"


def test_two_seed_multirun(cache_dir, tmp_path):
    run_cli(
        "-m", *TINY, "method=paper_tuned", "seed=1,2", "hydra.sweep.dir=sweep", cache=cache_dir, cwd=tmp_path
    )
    metrics = read_metrics(tmp_path / "sweep")
    assert sorted(m["seed"] for m in metrics) == [1, 2]


def test_pretrain_stage_saves_an_agent(cache_dir, tmp_path):
    result = run_cli(
        "stage=pretrain",
        "seed=5",
        "agent.total_frames=2048",
        "progress=false",
        "hydra.run.dir=run",
        cache=cache_dir,
        cwd=tmp_path,
    )
    path = result.stdout.strip().splitlines()[-1]
    assert path.endswith(".pt") and "seed5" in path


def test_a_compiled_pretraining_is_its_own_agent(cache_dir, tmp_path):
    def pretrain(*overrides):
        result = run_cli(
            "stage=pretrain",
            "seed=5",
            "agent.total_frames=2048",
            "progress=false",
            *overrides,
            cache=cache_dir,
            cwd=tmp_path,
        )
        return Path(result.stdout.strip().splitlines()[-1])

    eager, compiled = pretrain(), pretrain("agent.compile=true")
    assert compiled != eager and compiled.is_file()
    assert load_agent(compiled).metadata["ppo"]["compile"] is True


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["region.expr=|x[9]| > 0.2"], "reads x[9] but CartPole-v1 has 4-dimensional"),
        (["region.expr=x[0] >> 0"], "behaviour 'x[0] >> 0': expected a value"),
        (["env.id=NoSuchEnv-v0"], "unknown Gymnasium environment id 'NoSuchEnv-v0'"),
        (["region.expr=x[0] > 100"], "the forget set is empty"),
        (["region.expr=x[0] > -100"], "nothing to retain"),
        (["stage=fly"], "stage must be one of pretrain, collect, unlearn, got 'fly'"),
        (
            ["agent.frames_per_batch=1020"],
            "agent.frames_per_batch=1020 is not a multiple of agent.num_envs=8",
        ),
    ],
)
def test_bad_input_gets_one_clear_line_and_a_nonzero_exit(cache_dir, tmp_path, overrides, message):
    result = run_cli(
        *TINY,
        "method=paper_tuned",
        "hydra.run.dir=run",
        *overrides,
        cache=cache_dir,
        cwd=tmp_path,
        check=False,
    )
    assert result.returncode == 2
    errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and message in errors[0], result.stderr
    assert result.stderr.count(message) == 1, "the line is printed once, not logged beside it"
    assert "Traceback" not in result.stderr
    assert message in (tmp_path / "run" / "error.txt").read_text()
    assert not (tmp_path / "run" / "metrics.json").exists()


def test_the_same_sweep_runs_through_submitit_locally(cache_dir, tmp_path):
    run_cli(
        "-m",
        *TINY,
        "method=paper_tuned",
        "hydra/launcher=submitit_local",
        "seed=1,2",
        "hydra.sweep.dir=sweep",
        cache=cache_dir,
        cwd=tmp_path,
    )
    assert sorted(m["seed"] for m in read_metrics(tmp_path / "sweep")) == [1, 2]


def test_the_slurm_launcher_config_composes(cache_dir, tmp_path):
    result = run_cli("hydra/launcher=slurm", "--cfg", "hydra", cache=cache_dir, cwd=tmp_path)
    assert "SlurmLauncher" in result.stdout and "cpus_per_task: 2" in result.stdout


def test_avoid_on_a_store_above_max_steps_reads_whole_episodes_and_says_how_many(cache_dir, tmp_path):
    run_cli(
        *TINY, *AVOID_CHECKS_OFF, "method.max_steps=60", "hydra.run.dir=run", cache=cache_dir, cwd=tmp_path
    )
    read = json.loads((tmp_path / "run" / "metrics.json").read_text())["avoidance"]["read"]
    assert read["episodes_stored"] == 12 and read["steps_stored"] > 60
    assert 1 <= read["episodes"] < 12
    assert read["steps"] <= 60 or read["episodes"] == 1  # at least one episode, however long


def test_lunarlander_runs_ours_with_its_measured_budget(cache_dir, tmp_path):
    from trl_unlearn import compose

    config = run_cli("env=lunarlander", "--cfg", "job", cache=cache_dir, cwd=tmp_path).stdout
    assert (
        "name: online" in config and "env_steps: 320000" in config and "round_return_tolerance: 0.2" in config
    )
    # The same composition in this process (compose() is the CLI's), at a fraction of a process each.
    cartpole = compose([]).method
    assert cartpole.name == "online" and cartpole.env_steps == 50000
    assert compose(["env=lunarlander", "method.env_steps=100000"]).method.env_steps == 100000
    avoid = compose(["env=lunarlander", "method=avoid"])
    assert avoid.method.kl_budget == 0.07 and avoid.region.neighbourhood == avoid.region.expr


def test_method_ours_prints_no_note_about_older_releases(cache_dir, tmp_path):
    result = run_cli("method=ours", "data.path=missing", cache=cache_dir, cwd=tmp_path, check=False)
    assert "note:" not in result.stderr


def test_help_names_every_preset_a_user_picks_and_every_env_and_nothing_else(tmp_path):
    from trl_unlearn.common.validation import CONFIG_DIR, user_presets

    shown = run_cli("--help", cache=tmp_path, cwd=tmp_path).stdout
    words = set(shown.replace(",", " ").replace(";", " ").replace("(", " ").split())
    for preset in user_presets("method") + user_presets("env"):
        assert preset in words, preset
    hidden = {path.stem for path in (CONFIG_DIR / "method").glob("*.yaml")} - set(user_presets("method"))
    assert hidden and not hidden & words
    assert "method:\n  name: online" in shown  # the composed config follows


def test_the_features_command_lists_an_envs_names_and_refuses_an_unknown_env_in_one_line(tmp_path):
    listed = run_cli("cartpole", module="trl_unlearn.features", cache=tmp_path, cwd=tmp_path).stdout
    assert listed.splitlines() == [
        "CartPole-v1:",
        "  cart_position = x[0]",
        "  cart_velocity = x[1]",
        "  pole_angle = x[2]",
        "  pole_angular_velocity = x[3]",
    ]
    refused = run_cli("Foo-v0", module="trl_unlearn.features", cache=tmp_path, cwd=tmp_path, check=False)
    assert refused.returncode == 2 and refused.stderr.count("\n") == 1 and "CartPole-v1" in refused.stderr
