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
from traversability.online_config import OnlineConfig, adaptation_lr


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
    assert adaptation_lr(before["train_config"]) == 0.01  # no recorded step: the meta-training alpha
    out = tmp_path / "noted.pt"
    main([str(checkpoint), "--adapt-lr", "0.001", "--note", "selected=epoch 3 of 3", "--out", str(out)])
    printed = capsys.readouterr().out
    assert "adapt_lr: 0.001" in printed and "selected: epoch 3 of 3" in printed
    model, payload = load_checkpoint(out, preset="tiny", kind="metaverse")
    assert adaptation_lr(payload["train_config"]) == 0.001
    assert OnlineConfig().resolved(payload["train_config"]).lr == 0.001
    assert payload["train_config"]["selected"] == "epoch 3 of 3"
    assert payload["train_config"]["config"] == before["train_config"]["config"]
    assert payload["extra"] == {"epoch": 3} and payload["label_transform"] == before["label_transform"]
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), before_model.state_dict().values()))
    assert "adapt_lr" not in load_checkpoint(checkpoint)[1]["train_config"]  # --out: the source untouched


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
