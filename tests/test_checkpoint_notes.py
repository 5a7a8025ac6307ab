"""``python -m traversability.checkpoint_notes``: the adaptation step and notes written into a real
(tiny) checkpoint, everything else kept, the step read back by the evaluation and the online
adaptation, bad input refused before the file is touched."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from traversability.checkpoint_notes import main
from traversability.model import MetaVerseNet, load_checkpoint, model_preset, save_checkpoint
from traversability.normalise import fit_normaliser
from traversability.online_config import OnlineConfig, inner_loop_of
from traversability.train_config import TrainConfig


@pytest.fixture
def checkpoint(tmp_path):
    torch.manual_seed(0)
    model = MetaVerseNet(model_preset("tiny"))
    norm = fit_normaliser(np.array([0.0, 0.5, 1.0, 2.0, 8.0, 30.0]))
    train_config = {"config": {"mode": "meta", "inner_lr": 0.01}, "data": "data/sim"}
    return save_checkpoint(tmp_path / "meta.pt", model, kind="metaverse", preset="tiny", normaliser=norm,
                           train_config=train_config, extra={"epoch": 3})


def test_the_step_and_notes_are_recorded_and_the_rest_kept(checkpoint, tmp_path, capsys) -> None:
    before_model, before = load_checkpoint(checkpoint)
    assert inner_loop_of(before["train_config"]).lr == 0.01  # no recorded step: the meta-training alpha
    out = tmp_path / "noted.pt"
    main([str(checkpoint), "--adapt-lr", "0.001", "--note", "selected=epoch 3 of 3", "--out", str(out)])
    printed = capsys.readouterr().out
    assert "adapt_lr: 0.001" in printed and "selected: epoch 3 of 3" in printed
    model, payload = load_checkpoint(out, preset="tiny", kind="metaverse")
    assert inner_loop_of(payload["train_config"]).lr == 0.001
    assert OnlineConfig().resolved(payload["train_config"]).lr == 0.001
    assert payload["train_config"]["selected"] == "epoch 3 of 3"
    assert payload["train_config"]["config"] == before["train_config"]["config"]
    assert payload["extra"] == {"epoch": 3} and payload["label_transform"] == before["label_transform"]
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), before_model.state_dict().values()))
    assert "adapt_lr" not in load_checkpoint(checkpoint)[1]["train_config"]  # --out: the source untouched


def test_the_evaluation_and_the_vehicle_read_one_inner_loop_from_a_checkpoint() -> None:
    """What a checkpoint records is used as recorded; what it lacks (trained before the option
    existed) is the training default such a run used, for the evaluation and the vehicle alike."""
    cpu = TrainConfig.for_preset("meta", "cpu")
    recorded = {"config": {"inner_steps": cpu.inner_steps, "inner_lr": cpu.inner_lr, "inner_grad_clip": 10.0,
                           "window_s": 3.0, "scope": "head"}, "adapt_lr": 0.001}
    inner = inner_loop_of(recorded)
    assert (inner.steps, inner.lr, inner.grad_clip, inner.window_s, inner.scope) == (3, 0.001, 10.0, 3.0, "head")
    online = OnlineConfig().resolved(recorded)
    assert (online.steps, online.lr, online.grad_clip, online.window_s) == (3, 0.001, 10.0, 3.0)
    old = inner_loop_of({"config": {}})
    paper = TrainConfig()
    assert (old.steps, old.lr, old.grad_clip, old.window_s, old.scope) == (
        paper.inner_steps, paper.inner_lr, paper.inner_grad_clip, paper.window_s, paper.scope)
    assert old.grad_clip == 0.0  # no clip before the option: the vehicle no longer assumes 10
    lacking = OnlineConfig().resolved({"config": {}})
    assert (lacking.steps, lacking.lr, lacking.grad_clip, lacking.window_s) == (old.steps, old.lr, 0.0, old.window_s)
    assert OnlineConfig(lr=0.5, grad_clip=2.0).resolved(recorded).lr == 0.5  # the user's value wins


def test_bad_input_names_the_field_and_leaves_the_file_alone(checkpoint, capsys) -> None:
    data = checkpoint.read_bytes()
    for argv, message in (([str(checkpoint), "--adapt-lr", "nan"], "adapt_lr must be a finite number > 0"),
                          ([str(checkpoint), "--adapt-lr", "-1"], "adapt_lr must be a finite number > 0"),
                          ([str(checkpoint), "--note", "config=x"], "--note config: a key the training commands write"),
                          ([str(checkpoint), "--note", "no equals sign"], "expected KEY=TEXT"),
                          ([str(checkpoint) + ".missing", "--adapt-lr", "0.001"], "no such checkpoint file")):
        with pytest.raises(SystemExit):
            main(argv)
        assert message in capsys.readouterr().err
    assert checkpoint.read_bytes() == data
