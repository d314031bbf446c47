"""``p2t train --config FILE.yaml``: Lightning training of any observer on saved demonstrations.

A :class:`~pytorch_lightning.cli.LightningCLI` over :class:`~p2t.train.training.ObserverTraining` and
:class:`~p2t.train.datamodule.DemonstrationsDataModule`; the YAML files in
``experiments/gradient/configs/`` (one per model) hold every setting, and any of them can be overridden on
the command line (``--trainer.max_epochs 5``).
Every run writes into ``trainer.default_root_dir``: the resolved ``config.yaml``, CSV logs (and
TensorBoard's when it is installed), ``checkpoints/last.ckpt`` and the best checkpoint by validation loss.
``--resume`` continues from ``last.ckpt`` and reproduces the uninterrupted run (epoch-seeded shuffling,
optimiser and schedule restored). Early stopping watches the validation loss.

Bad input (an unknown key, a wrong type, a missing dataset, an empty split) ends with one line on
stderr and exit status 2, like every ``p2t`` command.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import warnings
from pathlib import Path

from p2t.train.datamodule import DemonstrationsDataModule
from p2t.experiments.gradient.training import CartPoleTraining
from pytorch_lightning.callbacks import EarlyStopping, ModelCheckpoint
from pytorch_lightning.cli import LightningArgumentParser, LightningCLI
from pytorch_lightning.loggers import CSVLogger, TensorBoardLogger

from p2t_torch.errors import P2TError

CONFIGS = Path(__file__).resolve().parent / "configs"


class ObserverCLI(LightningCLI):
    """The LightningCLI of observer training, with the run folder's loggers and checkpoints."""

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        parser.add_argument("--resume", type=bool, default=False,
                            help="continue from <default_root_dir>/checkpoints/last.ckpt when it exists")
        parser.add_argument("--patience", type=int, default=20, help="early-stopping patience in validation epochs")

    def _instantiate_trainer(self, config: dict, callbacks: list) -> object:
        root = Path(config.get("default_root_dir") or "runs/train")
        config["default_root_dir"] = str(root)
        if config.get("logger") in (None, True):
            config["logger"] = [CSVLogger(str(root), name="logs")]
            if importlib.util.find_spec("tensorboard") is not None:
                config["logger"].append(TensorBoardLogger(str(root), name="tensorboard"))
        callbacks = [*callbacks,
                     ModelCheckpoint(dirpath=root / "checkpoints", filename="best", monitor="val_loss"),
                     # unmonitored: saves every epoch, so last.ckpt is always the newest (a monitored one
                     # writes last.ckpt only when the monitored value improves)
                     ModelCheckpoint(dirpath=root / "checkpoints", filename="epoch-{epoch}", save_last=True),
                     EarlyStopping(monitor="val_loss", patience=self.config.patience)]
        return super()._instantiate_trainer(config, callbacks)


def train_main(argv: list[str]) -> int:
    """Parse, train, print where the run is; returns the exit status."""
    try:
        with warnings.catch_warnings():  # argv is given on purpose: p2t's own "train" is in sys.argv
            warnings.filterwarnings("ignore", message=".*LightningCLI's args parameter.*")
            cli = ObserverCLI(CartPoleTraining, DemonstrationsDataModule, run=False, args=argv,
                              save_config_kwargs={"overwrite": True, "config_filename": "config.yaml"},
                              parser_kwargs={"exit_on_error": False, "prog": "p2t train"},
                              trainer_defaults={"enable_model_summary": False}, seed_everything_default=0)
        root = Path(cli.trainer.default_root_dir)
        last = root / "checkpoints" / "last.ckpt"
        resume = str(last) if cli.config.resume and last.is_file() else None
        cli.trainer.fit(cli.model, datamodule=cli.datamodule, ckpt_path=resume)
    except (P2TError, OSError) as error:
        return _one_line(error)
    except argparse.ArgumentError as error:  # jsonargparse's: an unknown key, a wrong type
        return _one_line(error)
    metrics = {key: float(value) for key, value in cli.trainer.callback_metrics.items()}
    print(f"trained {type(cli.model.observer).__name__} for {cli.trainer.current_epoch} epochs into {root}; "
          + ", ".join(f"{key} {value:.4g}" for key, value in sorted(metrics.items())))
    return 0


def _one_line(error: BaseException) -> int:
    message = " ".join(str(error).split()) or type(error).__name__
    print(f"p2t train: error: {message}", file=sys.stderr)
    return 2


__all__ = ["CONFIGS", "ObserverCLI", "train_main"]
