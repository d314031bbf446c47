"""The experiment's settings: one dataclass, written to (and read from) YAML in every run folder.

Presets: ``"paper"`` reproduces the paper's sweep (10-150 training trajectories, 100 test rollouts);
``"main"`` is the README's main job, the same pipeline reduced to fit in minutes on 2 cores.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar, Literal, get_args

from p2t.envs.image_ops import GaussianBlur
from p2t.envs.pixel_cartpole import PixelCartPoleConfig
from p2t.experiments.settings import Settings, check_device

from p2t_torch.errors import OptionError
from p2t_torch.robust import NoiseModel
from p2t_torch.validation import check_int, check_number

Variant = Literal["none", "spectral", "lyapunov"]
Form = Literal["unfolded", "folded"]
Selection = Literal["best", "sparsest"]
VARIANTS, FORMS, SELECTIONS = get_args(Variant), get_args(Form), get_args(Selection)


@dataclass
class ExperimentConfig(Settings):
    """Every choice of a run (defaults: the paper's setting on dm-control's cart-pole).

    Attributes:
        env: the pixel cart-pole (:class:`~p2t.envs.pixel_cartpole.PixelCartPoleConfig` as plain data); by default
            the frames are Gaussian-blurred (9x9, σ = 2 px) before the student sees them, which lets a
            linear observer read pixel positions it never saw lit in training (measured: 93% → 100% test
            success at 40 trajectories on the main job's 30 test starts; see ``BENCHMARKS.md``).
        sizes: numbers of training trajectories of the sweep.
        variants: ``"none"`` (no constraint), ``"spectral"`` (``||A - B K||_2 <= 1``, the paper's) and
            ``"lyapunov"`` (``||P^{1/2}(A - B K)P^{-1/2}||_2 <= 1`` with ``P`` from the fit's own Lyapunov equation).
        form: ``"unfolded"`` (``x̂' = A x̂ + B u + L y' + d`` with the clipped torque fed back) or ``"folded"``
            (``A`` holds ``A - B K``, the paper's stability section).
        l1_grid, ridge: candidate L1 weights on ``L`` (chosen per size and variant on validation starts) and
            the ridge on ``L`` that every fit adds.
        validation, test: numbers of closed-loop starts used to choose the weights and to score.
        horizon: samples per demonstration (151: 2.5 s at 60 Hz); test_horizon: states per test rollout (601: 10 s).
        box_scale: the balance box, a scale of the paper's (see :mod:`~p2t.envs.initial_states`).
        workers: processes for collection and evaluation.
        device: where the fits run (``"cpu"``, ``"cuda"``, ``"cuda:N"``); the fitted observers come back to the
            CPU for the closed loops.
        seed: base of every seed (training, validation and test starts are drawn from distinct seeds).
        robustness: run the robustness table on the largest size's unconstrained observer.
        selection: how a cell's L1 weight is chosen on the validation starts: ``"best"`` (the highest
            success; ties go to the smaller L1 weight) or ``"sparsest"`` (the fewest non-zero gains among the
            weights whose success is within ``sparsity_margin`` of the best; ties as ``"best"``). Either
            way the run also records the sparsest candidate, and the report shows its heat maps.
        sparsity_margin: that margin, as a fraction of the validation starts (0.05: 5 points).
        noise_std: the robust fit's marginalised pixel noise σ in grey levels (``p2t_torch.robust.NoiseModel``:
            exactly a ridge ``N σ²`` on ``L`` for ``N`` samples); 0, the default, is the plain fit. σ = 1 is what
            ``p2t robustness`` chose at 150 demonstrations.
        mirror: fit every observer on the demonstrations and their mirrors (frames flipped left to right, states
            and forces negated: the cart-pole's reflection symmetry), twice the samples from the same
            demonstrations (see ``benchmarks/symmetry_small_data.py``).
        translate: fit every observer also on the demonstrations moved along the rail by each whole number of
            pixels up to ``translate`` either way (frames shifted, ``x`` moved by the camera's metres per pixel:
            the plant does not depend on ``x``), ``2 translate + 1`` times the samples; 0, the default, is off.
            The clean look only.
        excitation: the standard deviation (N) of white noise the teacher adds to its commands while it
            demonstrates (:class:`~p2t.envs.teachers.DitheredLQG`), so that an input matrix can be identified
            from the demonstrations; 0, the default, is the paper's undithered teacher.
    """

    PRESETS: ClassVar[str] = "sweep"

    env: dict = field(default_factory=lambda: PixelCartPoleConfig(image_ops=(GaussianBlur(9, 2.0),)).to_dict())
    sizes: list[int] = field(default_factory=lambda: [10, 20, 40, 80, 150])
    variants: list[Variant] = field(default_factory=lambda: list(VARIANTS))
    form: Form = "unfolded"
    l1_grid: list[float] = field(default_factory=lambda: [0.0, 1e-5, 1e-4, 1e-3])
    ridge: float = 1e-2
    validation: int = 20
    test: int = 100
    horizon: int = 151
    test_horizon: int = 601
    box_scale: float = 0.6
    workers: int = 2
    device: str = "cpu"
    seed: int = 0
    robustness: bool = True
    selection: Selection = "best"
    sparsity_margin: float = 0.05
    noise_std: float = 0.0
    mirror: bool = False
    translate: int = 0
    excitation: float = 0.0

    def __post_init__(self) -> None:
        """Every value's type and range, checked when a config is made or read: one line naming the key."""
        for variant in self.variants:
            if variant not in VARIANTS:
                raise OptionError(f"variants: unknown variant {variant!r}; expected some of {list(VARIANTS)}")
        if self.form not in FORMS:
            raise OptionError(f"form: unknown option {self.form!r}; expected one of {list(FORMS)}")
        if not self.sizes or any(not isinstance(s, int) or s < 1 for s in self.sizes):
            raise OptionError(f"sizes: expected positive whole numbers of trajectories, found {self.sizes!r}")
        for name in ("validation", "test", "workers"):
            check_int(getattr(self, name), name, low=1)
        check_device(self.device)
        for name, low in (("horizon", 2), ("test_horizon", 31), ("seed", 0), ("translate", 0)):
            check_int(getattr(self, name), name, low=low)
        check_number(self.ridge, "ridge", low=0.0)
        check_number(self.box_scale, "box_scale", low=0.0, strict=True)
        if not isinstance(self.l1_grid, list) or not self.l1_grid:
            raise OptionError(f"l1_grid: expected a non-empty list of L1 weights, found {self.l1_grid!r}")
        for weight in self.l1_grid:
            check_number(weight, "l1_grid", low=0.0)
        if self.selection not in SELECTIONS:
            raise OptionError(f"selection: unknown option {self.selection!r}; expected one of {list(SELECTIONS)}")
        check_number(self.sparsity_margin, "sparsity_margin", low=0.0)
        check_number(self.noise_std, "noise_std", low=0.0)
        check_number(self.excitation, "excitation", low=0.0)
        if self.sparsity_margin > 1.0:
            raise OptionError(f"sparsity_margin: expected a fraction in [0, 1], found {self.sparsity_margin!r}")
        for name in ("robustness", "mirror"):
            if not isinstance(getattr(self, name), bool):
                raise OptionError(f"{name}: expected true or false, found {getattr(self, name)!r}")
        if not isinstance(self.env, dict):
            raise OptionError(f"env: expected a mapping of camera and plant settings, found {self.env!r}")
        env = self.env_config()  # validates the env fields
        if self.translate and env.look != "clean":
            raise OptionError(f"translate: needs the clean look's black background, found look {env.look!r}")

    def env_config(self) -> PixelCartPoleConfig:
        return PixelCartPoleConfig.from_dict(self.env)

    def disturbances(self) -> list | None:
        """The robust fit's disturbance models (``None``: the plain fit)."""
        return [NoiseModel(self.noise_std)] if self.noise_std > 0 else None



def augmentation_note(config: ExperimentConfig, fits: str = "every fit") -> str:
    """``"; <fits> on ..."`` when the fits see mirrored or moved copies of the demonstrations, else ``""``."""
    copies = (["their mirrors"] if config.mirror else []) + (
        [f"copies moved along the rail by up to ±{config.translate} px"] if config.translate else [])
    return f"; {fits} on the demonstrations and " + " and ".join(copies) if copies else ""
