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

import pytorch_lightning as pl
from jsonargparse import ActionYesNo
from p2t.experiments.gradient.training import CartPoleTraining
from p2t.train.datamodule import DemonstrationsDataModule
from pytorch_lightning.callbacks import EarlyStopping, ModelCheckpoint
from pytorch_lightning.cli import LightningArgumentParser, LightningCLI
from pytorch_lightning.loggers import CSVLogger, TensorBoardLogger

from p2t_torch.errors import OptionError, P2TError

CONFIGS = Path(__file__).resolve().parent / "configs"


class ObserverCLI(LightningCLI):
    """The LightningCLI of observer training, with the run folder's loggers and checkpoints, and the options
    every ``p2t`` command shares: ``--out`` (the run folder, over ``trainer.default_root_dir``), ``--quiet``,
    ``--resume``."""

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        parser.add_argument("--out", type=Path | None, default=None,
                            help="run folder (default: trainer.default_root_dir, else runs/train)")
        parser.add_argument("--quiet", action=ActionYesNo, default=False, help="no progress bar")
        parser.add_argument("--resume", action=ActionYesNo, default=False,
                            help="continue from <out>/checkpoints/last.ckpt when it exists")
        parser.add_argument("--patience", type=int, default=20, help="early-stopping patience in validation epochs")

    def instantiate_trainer(self, **kwargs) -> pl.Trainer:
        trainer = self.config_init.get("trainer", {})
        root = Path(self.config_init.get("out") or trainer.get("default_root_dir") or "runs/train")
        callbacks = [*(trainer.get("callbacks") or []),
                     ModelCheckpoint(dirpath=root / "checkpoints", filename="best", monitor="val_loss"),
                     # unmonitored: saves every epoch, so last.ckpt is always the newest (a monitored one
                     # writes last.ckpt only when the monitored value improves)
                     ModelCheckpoint(dirpath=root / "checkpoints", filename="epoch-{epoch}", save_last=True),
                     EarlyStopping(monitor="val_loss", patience=self.config_init.get("patience"))]
        extra = {"default_root_dir": str(root), "callbacks": callbacks}
        if trainer.get("logger") in (None, True):
            extra["logger"] = [CSVLogger(str(root), name="logs")]
            if importlib.util.find_spec("tensorboard") is not None:
                extra["logger"].append(TensorBoardLogger(str(root), name="tensorboard"))
        if self.config_init.get("quiet"):
            extra["enable_progress_bar"] = False
        return super().instantiate_trainer(**extra, **kwargs)


def expand_preset(argv: list[str]) -> list[str]:
    """``--preset NAME`` as ``--config experiments/gradient/configs/NAME.yaml``, as in every ``p2t`` command."""
    expanded, k = [], 0
    presets = sorted(path.stem for path in CONFIGS.glob("*.yaml"))
    while k < len(argv):
        if argv[k] == "--preset" or argv[k].startswith("--preset="):
            name = argv[k + 1] if argv[k] == "--preset" and k + 1 < len(argv) else argv[k].partition("=")[2]
            if name not in presets:
                raise OptionError(f"preset: unknown preset {name!r}; expected one of {presets}")
            expanded += ["--config", str(CONFIGS / f"{name}.yaml")]
            k += 2 if argv[k] == "--preset" else 1
            continue
        expanded.append(argv[k])
        k += 1
    return expanded


def train_main(argv: list[str]) -> int:
    """Parse, train, print where the run is; returns the exit status."""
    try:
        argv = expand_preset(argv)
        with warnings.catch_warnings():  # argv is given on purpose: p2t's own "train" is in sys.argv
            warnings.filterwarnings("ignore", message=".*LightningCLI's args parameter.*")
            cli = ObserverCLI(CartPoleTraining, DemonstrationsDataModule, run=False, args=argv,
                              save_config_kwargs={"overwrite": True, "config_filename": "config.yaml"},
                              parser_kwargs={"exit_on_error": False, "prog": "p2t train"},
                              trainer_defaults={"enable_model_summary": False}, seed_everything_default=0)
        root = Path(cli.trainer.default_root_dir)
        last = root / "checkpoints" / "last.ckpt"
        resume = str(last) if cli.config.resume and last.is_file() else None  # --resume: keep the checkpoints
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
