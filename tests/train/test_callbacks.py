"""``BestEpochOnValidation``: which epochs are checked, which weights are kept, and which epoch a tie keeps."""

import pytest
import pytorch_lightning as pl
import torch
from p2t.train.callbacks import BestEpochOnValidation
from torch import nn

from p2t_torch.errors import OptionError


class Regression(pl.LightningModule):
    def __init__(self):
        super().__init__()
        self.net = nn.Linear(3, 1)

    def training_step(self, batch, batch_index):
        x, y = batch
        return (self.net(x) - y).square().mean()

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.1)


def _loader():
    torch.manual_seed(0)
    x = torch.randn(32, 3)
    return torch.utils.data.DataLoader(torch.utils.data.TensorDataset(x, x.sum(1, keepdim=True)), batch_size=8)


def _train(epochs, every, scores, ties="earlier"):
    module = Regression()
    seen = []  # (epoch's weights, score) in the order checked

    def score(policy):
        seen.append(policy.weight.detach().clone())
        return scores[len(seen) - 1]

    check = BestEpochOnValidation(module.net, {"net": lambda model: model}, score, every, ties=ties)
    pl.Trainer(max_epochs=epochs, logger=False, enable_checkpointing=False, enable_progress_bar=False,
               enable_model_summary=False, callbacks=[check]).fit(module, _loader())
    return module, check, seen


def test_the_best_epoch_is_kept_and_a_tie_keeps_the_earlier_one():
    module, check, seen = _train(4, 1, [0.2, 0.5, 0.5, 0.1])
    assert check.history["net"] == [(1, 0.2), (2, 0.5), (3, 0.5), (4, 0.1)]
    assert check.best_epoch("net") == (2, 0.5)
    kept = check.best_model("net")
    assert torch.equal(kept.weight, seen[1]) and not torch.equal(kept.weight, seen[2])
    assert not torch.equal(module.net.weight, seen[1])  # the trained module keeps its last weights
    assert module.net.training and check.seconds > 0


def test_a_tie_keeps_the_later_epoch_by_default():
    _, check, seen = _train(4, 1, [0.2, 0.5, 0.5, 0.1], ties="later")
    assert check.best_epoch("net") == (3, 0.5)
    assert torch.equal(check.best_model("net").weight, seen[2])
    _, check, seen = _train(3, 1, [0.0, 0.0, 0.0], ties="later")  # nothing held: the last epoch, as without checks
    assert check.best_epoch("net") == (3, 0.0) and torch.equal(check.best_model("net").weight, seen[2])
    assert BestEpochOnValidation(nn.Linear(1, 1), {"net": lambda m: m}, lambda p: 0.0, 1).ties == "later"


def test_checks_fall_every_n_epochs_and_after_the_last():
    _, check, _ = _train(5, 2, [0.0, 0.3, 0.1])
    assert [epoch for epoch, _ in check.history["net"]] == [2, 4, 5]
    assert check.best_epoch("net") == (4, 0.3)


def test_bad_checks_are_named():
    with pytest.raises(OptionError, match="every_n_epochs: expected an int >= 1"):
        BestEpochOnValidation(nn.Linear(1, 1), {"net": lambda m: m}, lambda p: 0.0, 0)
    with pytest.raises(OptionError, match="controllers: expected at least one"):
        BestEpochOnValidation(nn.Linear(1, 1), {}, lambda p: 0.0, 1)
    with pytest.raises(OptionError, match=r"ties: expected one of \['later', 'earlier'\], found 'first'"):
        BestEpochOnValidation(nn.Linear(1, 1), {"net": lambda m: m}, lambda p: 0.0, 1, ties="first")
    check = BestEpochOnValidation(nn.Linear(1, 1), {"net": lambda m: m}, lambda p: 0.0, 1)
    with pytest.raises(OptionError, match="name: no check of controller 'other'"):
        check.best_model("other")
