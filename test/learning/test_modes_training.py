"""``recog train --modes K``: the option, its refusals, and modes that do not collapse."""
from __future__ import annotations

import json

import numpy as np
import pytest
from recog_ros.accel.predict import predict_modes
from recog_ros.learning.evaluate import mode_spread
from recog_ros.learning.samples import build_samples
from recog_ros.model.checkpoint import load_checkpoint, save_checkpoint
from recog_ros.model.network import ModelConfig, ReCoG
from recog_ros.tools.cli import main as recog
import torch

TH, TF = 10, 10


def one_error_line(capsys) -> str:
    """Return the error line (argparse prints its usage before it), checking for no traceback."""
    err = capsys.readouterr().err.strip().splitlines()
    assert err and "Traceback" not in "\n".join(err) and "error: " in err[-1], err
    return err[-1]


@pytest.fixture
def cache(toy_root, tmp_path):
    path = tmp_path / "cache"
    build_samples(toy_root, None, th=TH, tf=TF, stride_s=0.2, progress=False).save(path)
    return path


@pytest.mark.parametrize("modes", ["0", "-2", "two"])
def test_modes_below_one_are_refused_in_one_line(cache, tmp_path, capsys, modes):
    with pytest.raises(SystemExit) as exit_info:
        recog(["train", "--data", str(cache), "--modes", modes, "--out", str(tmp_path / "x.pt")])
    assert exit_info.value.code == 2
    assert "argument --modes: must be a whole number of at least 1" in one_error_line(capsys)
    assert not (tmp_path / "x.pt").exists()


def test_the_mode_settings_default_for_k_modes_and_are_zero_for_one_path():
    from recog_ros.learning.train import MODE_DEFAULTS, mode_settings
    assert mode_settings(6) == MODE_DEFAULTS
    assert mode_settings(1) == dict.fromkeys(MODE_DEFAULTS, 0.0)
    assert mode_settings(6, endpoint_weight=0.0)["endpoint_weight"] == 0.0
    assert mode_settings(6, top_mode_weight=None)["top_mode_weight"] == 1.0


def test_k_modes_trained_stay_apart(cache, tmp_path, capsys):
    """Winner-takes-all on the toy road: the modes stay apart; the best is the most likely."""
    out = tmp_path / "k3.pt"
    assert recog(["train", "--data", str(cache), "--val", str(cache), "--modes", "3",
                  "--variant", "GR", "--epochs", "3", "--mode-schedule", "one",
                  "--out", str(out)]) == 0
    capsys.readouterr()
    model, payload = load_checkpoint(out)
    assert model.config.modes == 3 and payload["data_summary"]["modes"] == 3
    from recog_ros.learning.train import MODE_DEFAULTS
    assert {k: payload["data_summary"][k] for k in MODE_DEFAULTS} == MODE_DEFAULTS
    # the temperature was fitted on the validation data and stored with the model
    fitted = payload["metrics"]["calibration"]
    assert model.config.mode_temperature == fitted["temperature"]
    assert fitted["ece_after"] <= fitted["ece_before"] + 1e-9
    from recog_ros.learning.samples import SampleSet
    samples = SampleSet.load(cache)
    modes, probabilities = predict_modes(model, samples)
    assert modes.shape == (len(samples), 3, TF, 2)
    assert np.allclose(probabilities.sum(1), 1.0, atol=1e-5)
    assert (np.diff(probabilities, axis=1) <= 0).all()
    assert mode_spread(modes)["pairwise_m"] > 0.05  # not collapsed into one path
    error = np.linalg.norm(modes - samples.future[:, None], axis=-1).mean(-1)
    # one future per history on the toy road: the best mode is the one scored most likely
    assert (error.argmin(1) == 0).mean() > 0.9
    # recog eval reads K from the checkpoint and scores it as the benchmark does
    assert recog(["eval", "--data", str(cache), "--checkpoint", str(out),
                  "--json", str(tmp_path / "eval.json")]) == 0
    printed = capsys.readouterr().out
    assert "| GR-K3 | 5s | 3 |" not in printed  # Tf = 1 s here: 3 s and 5 s are out of reach
    rows = json.loads((tmp_path / "eval.json").read_text())["rows"]
    mine = next(r for r in rows if r["method"] == "GR-K3" and r["scenario"] == "ALL")
    assert mine["mode_spread"]["pairwise_m"] > 0.05
    assert sum(b["n"] for b in mine["calibration"]) == len(samples)


def test_a_single_mode_checkpoint_starts_a_k_mode_one_and_not_the_other_way(cache, tmp_path,
                                                                            capsys):
    torch.manual_seed(0)
    single = tmp_path / "k1.pt"
    save_checkpoint(single, ReCoG(ModelConfig(variant="GR", th=TH, tf=TF)), {})
    widened = tmp_path / "k4.pt"
    assert recog(["train", "--data", str(cache), "--val", str(cache), "--init", str(single),
                  "--modes", "4", "--epochs", "1", "--mode-schedule", "one",
                  "--out", str(widened)]) == 0
    assert load_checkpoint(widened)[0].config.modes == 4
    capsys.readouterr()
    assert recog(["train", "--data", str(cache), "--init", str(widened), "--modes", "2",
                  "--out", str(tmp_path / "x.pt")]) == 2
    assert "only a single-mode model starts a multi-mode one" in one_error_line(capsys)
    # the old single-mode checkpoint still loads and predicts one path
    model, payload = load_checkpoint(single)
    assert model.config.modes == 1 and payload["version"] == 2


def weights_of(path) -> dict:
    """Return a checkpoint's state dict and temperature, to compare two trainings exactly."""
    model, _ = load_checkpoint(path)
    return {**model.state_dict(), "T": torch.tensor(model.config.mode_temperature)}


def test_k_modes_train_in_stages_by_default_as_the_commands_by_hand(cache, tmp_path, capsys):
    """``--modes K`` alone is one path, then MODE_STAGES: bit for bit the commands they name."""
    from recog_ros.learning.stages import MODE_STAGES, stage_path
    base = ["train", "--data", str(cache), "--val", str(cache), "--batch-size", "16",
            "--max-samples", "64"]
    out = tmp_path / "staged.pt"
    assert recog(base + ["--variant", "GR", "--modes", "3", "--epochs", "1",
                         "--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert len(printed["stages"]) == 1 + len(MODE_STAGES)
    start = tmp_path / "one.pt"
    assert recog(base + ["--variant", "GR", "--epochs", "1", "--out", str(start)]) == 0
    for number, stage in enumerate(MODE_STAGES, start=1):
        flags = [f"--{name.replace('_', '-')}={value}" for name, value in stage.items()]
        target = tmp_path / f"hand{number}.pt"
        assert recog(base + ["--init", str(start), "--mode-schedule", "one", *flags,
                             *(["--modes", "3"] if number == 1 else []),
                             "--out", str(target)]) == 0
        start = target
    capsys.readouterr()
    one_path = weights_of(stage_path(out, "one_path"))
    assert all(torch.equal(v, w) for v, w in zip(one_path.values(),
                                                 weights_of(tmp_path / "one.pt").values()))
    staged, by_hand = weights_of(out), weights_of(start)
    assert staged.keys() == by_hand.keys()
    assert all(torch.equal(staged[k], by_hand[k]) for k in staged)
    model, payload = load_checkpoint(out)
    assert model.config.modes == 3 and payload["data_summary"]["top_mode_weight"] == 2.0
    assert stage_path(out, "stage1").is_file() and stage_path(out, "stage2").is_file()


@pytest.mark.parametrize("flags, says", [
    (["--top-mode-weight", "2"], "sets --top-mode-weight itself"),
    (["--init", "SINGLE", "--epochs", "2"], "sets --epochs itself"),
    (["--init", "K2", "--mode-schedule", "staged"], "a single-path --init"),
    (["--mode-schedule", "staged"], "give --modes K > 1"),
])
def test_the_staged_schedule_refuses_the_flags_it_sets_itself(cache, tmp_path, capsys,
                                                              flags, says):
    torch.manual_seed(0)
    paths = {"SINGLE": tmp_path / "k1.pt", "K2": tmp_path / "k2.pt"}
    save_checkpoint(paths["SINGLE"], ReCoG(ModelConfig(variant="GR", th=TH, tf=TF)), {})
    save_checkpoint(paths["K2"], ReCoG(ModelConfig(variant="GR", th=TH, tf=TF, modes=2)), {})
    flags = [str(paths.get(flag, flag)) for flag in flags]
    modes = [] if flags == ["--mode-schedule", "staged"] else ["--modes", "2"]
    assert recog(["train", "--data", str(cache), *modes, *flags,
                  "--out", str(tmp_path / "x.pt")]) == 2
    assert says in one_error_line(capsys)
    assert not (tmp_path / "x.pt").exists()


def test_a_k_mode_model_is_scored_for_adaptation_on_its_modes_and_a_single_path_on_its_ade(
        cache):
    from recog_ros.learning.acceptance import validation_scores
    from recog_ros.learning.samples import SampleSet
    samples = SampleSet.load(cache)
    torch.manual_seed(0)
    k3 = validation_scores(ReCoG(ModelConfig(variant="GR", th=TH, tf=TF, modes=3)).eval(),
                           samples)
    assert set(k3) == {"ade", "brier_min_fde", "ece"} and all(np.isfinite(v) for v in k3.values())
    assert 0.0 <= k3["ece"] <= 1.0
    one = validation_scores(ReCoG(ModelConfig(variant="GR", th=TH, tf=TF)).eval(), samples)
    assert set(one) == {"ade"} and np.isfinite(one["ade"])


def test_recog_calibrate_writes_the_fitted_temperature_and_refuses_one_path(cache, tmp_path,
                                                                            capsys):
    k3, one, out = tmp_path / "k3.pt", tmp_path / "one.pt", tmp_path / "k3_calibrated.pt"
    torch.manual_seed(0)
    save_checkpoint(k3, ReCoG(ModelConfig(variant="GR", th=TH, tf=TF, modes=3)), {"seed": 7})
    save_checkpoint(one, ReCoG(ModelConfig(variant="GR", th=TH, tf=TF)), {})
    assert recog(["calibrate", "--checkpoint", str(k3), "--data", str(cache),
                  "--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out)
    model, payload = load_checkpoint(out)
    assert model.config.mode_temperature == printed["temperature"]
    assert payload["metrics"]["calibration"]["data"] == str(cache)
    assert payload["data_summary"] == {"seed": 7}  # the rest of the checkpoint kept
    assert recog(["calibrate", "--checkpoint", str(one), "--data", str(cache),
                  "--out", str(tmp_path / "x.pt")]) == 2
    assert "single-mode model has no mode probabilities" in one_error_line(capsys)
    assert not (tmp_path / "x.pt").exists()
