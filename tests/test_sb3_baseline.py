"""scripts/sb3_baseline.py: its options fail clearly before anything is imported or trained, and (with the `[sb3]`
extra; CI installs `[dev]` only, so there it is skipped) its train -> save -> evaluate path writes the
comparison's metric on the comparison's realisations."""

from __future__ import annotations

import json
import runpy
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def _main(argv: list[str]) -> dict:
    # run_name: not "__main__", so the script's own main() does not run on load
    return runpy.run_path(str(REPO / "scripts" / "sb3_baseline.py"), run_name="sb3_baseline")["main"](argv)


@pytest.mark.parametrize("argv, message", [
    (["--timesteps", "0"], "--timesteps must be >= 1, got 0"),
    (["--batch-size", "4096", "--n-envs", "2", "--n-steps", "256"], "larger than a rollout"),
    (["--net-arch", "64,x"], "--net-arch must be positive integers"),
    (["--algo", "sac", "--sac-ent-coef", "lots"], "--sac-ent-coef must be 'auto' or a positive number"),
])
def test_a_bad_option_fails_before_training(argv, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        _main(argv + ["--model-dir", str(tmp_path / "m"), "--out", str(tmp_path / "r.json")])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "m").exists() and not (tmp_path / "r.json").exists()


def test_an_existing_output_is_not_replaced_silently(tmp_path, capsys):
    out = tmp_path / "r.json"
    out.write_text("{}")
    with pytest.raises(SystemExit):
        _main(["--model-dir", str(tmp_path / "m"), "--out", str(out)])
    assert "exists: choose another path or add --overwrite" in capsys.readouterr().err
    assert out.read_text() == "{}"


@pytest.mark.heavy
@pytest.mark.parametrize("algo, extra", [
    ("ppo", ["--n-envs", "2", "--n-steps", "128", "--batch-size", "64", "--n-epochs", "1"]),
    ("sac", ["--n-envs", "2", "--learning-starts", "100", "--batch-size", "32", "--buffer-size", "1000"]),
])
def test_train_save_and_evaluate_write_the_metric(algo, extra, tmp_path):
    pytest.importorskip("stable_baselines3")
    model_dir, out = tmp_path / "model", tmp_path / f"{algo}.json"
    result = _main(["--algo", algo, "--timesteps", "300", *extra, "--model-dir", str(model_dir),
                          "--out", str(out)])
    written = json.loads(out.read_text())
    assert written["distance"]["steps_101_200"]["median"] == pytest.approx(result["distance"]["steps_101_200"]["median"])
    assert written["distance"]["steps_101_200"]["median"] > 0
    assert written["episode_median_distance_steps_101_200"] > 0
    # the comparison's 100 episodes from seed 1000: the very realisations of results/large/*.json
    assert (written["episodes"], written["seed"]) == (100, 1000)
    assert written["realisations_match_comparison"] is True
    assert written["training"]["frames"] >= 300 and written["normalized_actions"] is True
    assert {"model.zip", "vecnormalize.pkl", "config.json"} <= {p.name for p in model_dir.iterdir()}
    # the saved model, evaluated again, gives the same numbers
    again = _main(["--eval-only", str(model_dir), "--out", str(tmp_path / "again.json")])
    assert again["distance"] == written["distance"] and again["algo"] == algo
