"""What determines a trained model: :class:`TrainConfig`, its checks, and one command-line flag per field.

Every field carries its help text as dataclass field metadata (``metadata={"help": ...}``), so the flags of
``train.py`` / ``torchsil train`` are built from the config itself (:func:`add_config_arguments`) and a new
field gets a flag without anyone copying it into argparse by hand. Flag rules, from each field's default:

- ``--field-name`` for ``field_name``;
- a bool: ``--flag`` / ``--no-flag`` (:class:`argparse.BooleanOptionalAction`);
- a tuple (or a field whose metadata says ``"nargs": "+"``): ``nargs="+"``, elements parsed as the type of the
  first default element (or the metadata's ``"type"``);
- anything else: the type of the default (``int``, ``float``, ``str``).

``dampings`` takes ``learned`` or a number in [0, 1] per element (metadata ``"type"``: :func:`parse_damping`).

Example:
    >>> import argparse
    >>> p = argparse.ArgumentParser()
    >>> add_config_arguments(p)
    >>> config_from_args(p.parse_args([])) == TrainConfig()
    True
    >>> config_from_args(p.parse_args(["--views", "2", "--dampings", "learned", "0.5"])).dampings
    ('learned', 0.5)
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass, field, fields
from typing import Any, Callable, Sequence

from torchsil.runtime.checks import check_param

__all__ = ["TrainConfig", "DEFAULT_TRAIN", "DEFAULT_VAL", "DEFAULT_TEST", "add_config_arguments",
           "config_from_args", "parse_damping", "check_config"]

#: training clips (pybullet's DeepMimic data): straight walks, a run and turning walks both ways
DEFAULT_TRAIN = ("humanoid3d_walk:x4", "humanoid3d_run:x6", "walker/0walk_forward:x4",
                 "walker/turn_left0:x12", "walker/turn_right0:x12")
#: validation: a turning walk from the training distribution (a different clip), ~1 full turn
DEFAULT_VAL = "walker/turn_right1:x7"
#: test: a different turning walk, ~1.1 turns relative to the camera (the paper's spiral walk)
DEFAULT_TEST = "walker/turn_left1:x7"


def parse_damping(text: str) -> str | float:
    """One ``--dampings`` value: ``learned`` or a number s in [0, 1] (C = s·I).

    Raises:
        argparse.ArgumentTypeError: anything else (argparse turns it into a usage error naming the flag).
    """
    if text == "learned":
        return text
    try:
        s = float(text)
    except ValueError:
        s = None
    if s is None or not 0.0 <= s <= 1.0:
        raise argparse.ArgumentTypeError(f"expected 'learned' or a number in [0, 1], got {text!r}")
    return s


def _opt(default: Any, help: str, **meta: Any) -> Any:
    """A dataclass field with its help text (and optional flag overrides) as metadata."""
    return field(default=default, metadata={"help": help, **meta})


@dataclass
class TrainConfig:
    """Everything that determines a trained model (saved inside model.pt)."""

    train: Sequence[str] = _opt(DEFAULT_TRAIN, "training motions: .bvh or DeepMimic .txt paths or clip names; "
                                "':xN' repeats a looping clip")
    val: str = _opt(DEFAULT_VAL, "validation motion (hyperparameters are chosen on it and on held-out "
                           "training blocks, see holdout_fraction; make it turn)")
    test: str = _opt(DEFAULT_TEST, "test motion (reported only)")
    fps: float = _opt(30.0, "every motion is resampled to this rate")
    views: int = _opt(8, "camera azimuths rendered per training frame, evenly spaced")
    view_sweep: float = _opt(1.0, "sweep every training sequence's camera azimuth smoothly by up to this fraction "
                             "of half the view spacing (a sinusoid of view_sweep_period_s, its phase set per "
                             "sequence), so the training headings cover the circle between the views; 0: fixed "
                             "views")
    view_sweep_period_s: float = _opt(4.0, "period (seconds) of the view sweep")
    val_azimuth_deg: float = _opt(0.0, "camera azimuth (degrees) of the validation and test renders")
    image_size: int = _opt(128, "rendered silhouettes are image_size x image_size pixels")
    n_points: int = _opt(400, "outline points per silhouette (paper: 400-500)")
    codebook_k: int = _opt(100, "shape-context centres (paper: 100)")
    dynamics_lams: Sequence[float] | None = _opt(
        None, "lambda grid for the dynamics (eq. 2; relative units; unset: fit_dynamics' own grid)",
        nargs="+", type=float)
    normalised_kernels: bool = _opt(True, "regress on phi / sum(phi) (never all silent) instead of phi (paper eq. 3)")
    beta_x_scales: Sequence[float] = _opt((0.1, 0.3, 1.0), "multipliers of beta_x0 = 1 / mean ||x_hat - x||^2 of the "
                                          "dynamics, tried by cross-validation")
    heading_weights: Sequence[float] = _opt((1.0, 10.0, 30.0), "extra beta_x weights on the heading pair "
                                            "(the front/back key) to try")
    beta_z_scales: Sequence[float] = _opt((30.0, 100.0, 300.0), "multipliers of beta_z0 = 1 / median pairwise "
                                          "||z - z'||^2 to try")
    obs_beta_z_scales: Sequence[float] = _opt((3.0,), "the same, for the observation-only RVM")
    nus: Sequence[float] = _opt((3e4, 6e4, 1e5), "bridge sparsity weights nu of the joint regressor to try "
                                "(squared degrees)")
    obs_nus: Sequence[float] = _opt((3e2, 3e3, 1e4, 1.5e4, 2e4, 2.5e4, 3e4, 4e4),
                                    "the same, for the observation-only RVM")
    obs_linear_z: str = _opt("choose", "the observation-only RVM's linear-in-z term beside its kernels: 'choose' "
                             "(fit both forms, the validation picks), 'yes' or 'no'")
    dampings: Sequence[str | float] = _opt((0.0, "learned", 0.5), "choices of C: 'learned' or s in [0, 1] "
                                           "(C = s*I)", type=parse_damping)
    sparsity_tolerance: float = _opt(0.05, "take the largest nu whose validation error is within this fraction "
                                     "of the best")
    n_jitter: int = _opt(2, "artificial x_hat samples per training state (METHOD.md section 4)")
    jitter_scale: float = _opt(2.0, "spread of the jittered x_hat samples, times the local scatter")
    tangent_scale: float = _opt(4.0, "extra spread of the jittered samples along the trajectory tangent")
    closed_loop_rounds: int = _opt(2, "refits on the tracker's own states on the training sequences")
    val_starts: int = _opt(4, "validation windows, each tracked from its own true first two poses")
    val_window: int = _opt(130, "frames per validation window")
    holdout_fraction: float = _opt(0.2, "model selection: the last fraction of every training motion (of every "
                                   "cycle of a ':xN' loop; all its views) is held out of the regressor fits "
                                   "during the search and tracked closed-loop "
                                   "beside the validation windows (0: the validation sequence only)")
    holdout_views: int = _opt(2, "model selection: camera azimuths (evenly spread over the training views) at which "
                              "each held-out stretch is tracked")
    peer_mlp_max_epochs: int = _opt(120, "the MLP peer's epoch cap (early stopping on validation usually ends it "
                                    "sooner; the epochs used are in report.json)")
    hypotheses: int = _opt(20, "multiple-hypothesis tracking: K, for 2K candidate poses per frame (the 2K training "
                            "examples nearest in z, rendered mirrors included, or the K nearest and their copied "
                            "mirrors); the shipped tracker's default mode is offline Viterbi over them")
    mirror_examples: bool = _opt(False, "render the front/back mirror of every training pose and keep it among the "
                                        "hypothesis examples, scored by its own silhouette (off: each example's "
                                        "mirror is offered with the example's descriptor; the two tie on held-out "
                                        "clips, see benchmarks/generalisation.py, and off is smaller and faster)")
    hypothesis_examples: int = _opt(0, "training examples the hypothesis model keeps (0: all; a uniform subset "
                                       "otherwise: fewer is smaller and faster, and less accurate)")
    max_centres: int = _opt(1000, "candidate basis functions offered to the bridge (subsampled)")
    autoinit_stride: int = _opt(10, "stride of the start frames tried when measuring automatic initialisation")
    sweep_damping: bool = _opt(False, "also sweep s in [0, 1] on the test set (paper fig. 3)")
    seed: int = _opt(0, "random seed of every stage")
    device: str = _opt("cpu", "torch device, e.g. cpu or cuda")
    out: str = _opt("runs/default", "output folder (model.pt, report.json, plots)")

    # ---- appearance variation and the real-silhouette domain gap (issue 15). Checked by
    # torchsil.training.domain_gap.check_appearance_config (train() and render_sets call it), not by validate().
    appearance_copies: int = _opt(1, "extra renders of every training motion x view, each copy dressed as "
                                  "appearance_kind says (torchsil.render.variation); 0: capsule bodies only "
                                  "(measured: docs/studies/appearance_tradeoff.md)")
    appearance_kind: str = _opt("clothed", "what the appearance copies wear: 'sampled' (a random body shape and "
                                "outfit per sequence) or 'clothed' (copy c of N: the average body in everyday "
                                "clothes, ease 0.010-0.020 statures a side from the first copy to the last, and "
                                "shoes; the same person in every sequence of a copy)")
    keep_plain: bool = _opt(True, "with appearance_copies, keep the plain capsule-body renders too")
    augment: str = _opt("none", "mask augmentation of the appearance copies: 'none' or 'real_masks' "
                        "(torchsil.render.augment.REAL_MASKS)")
    appearance_seed: int = _opt(0, "seed of the sampled bodies, outfits and augmentations")
    real_masks: Sequence[str] = _opt((), "real silhouettes (a folder of mask PNGs or an .npz with 'masks'), any "
                                     "number: report.json 'domain_gap' measures how far they lie from the training z",
                                     nargs="+", type=str)

    def validate(self) -> None:
        """Check every field's type and range; raise a ValueError / TypeError that names the field."""
        if not self.train:
            raise ValueError("'train' must name at least one motion, got none")
        check_param("fps", self.fps, low=1.0)
        check_param("views", self.views, kind=int, low=1)
        check_param("view_sweep", self.view_sweep, kind=(int, float), low=0.0, high=1.0)
        check_param("view_sweep_period_s", self.view_sweep_period_s, kind=(int, float), low=0.0, low_open=True)
        check_param("image_size", self.image_size, kind=int, low=32)
        check_param("n_points", self.n_points, kind=int, low=16)
        check_param("codebook_k", self.codebook_k, kind=int, low=2)
        check_param("n_jitter", self.n_jitter, kind=int, low=0)
        check_param("closed_loop_rounds", self.closed_loop_rounds, kind=int, low=0)
        check_param("max_centres", self.max_centres, kind=int, low=10)
        check_param("autoinit_stride", self.autoinit_stride, kind=int, low=1)
        check_param("val_starts", self.val_starts, kind=int, low=1)
        check_param("val_window", self.val_window, kind=int, low=3)
        check_param("holdout_fraction", self.holdout_fraction, low=0.0, high=0.5)
        check_param("holdout_views", self.holdout_views, kind=int, low=1)
        check_param("peer_mlp_max_epochs", self.peer_mlp_max_epochs, kind=int, low=1)
        check_param("hypotheses", self.hypotheses, kind=int, low=1)
        check_param("hypothesis_examples", self.hypothesis_examples, kind=int, low=0)
        check_param("sparsity_tolerance", self.sparsity_tolerance, low=0.0)
        check_param("obs_linear_z", self.obs_linear_z, choices=("choose", "yes", "no"))
        for s in self.dampings:
            if s != "learned":
                check_param("dampings", s, kind=(int, float), low=0.0, high=1.0)


def check_config(config: Any) -> TrainConfig:
    """``config`` if it is a :class:`TrainConfig` (the stages' first argument), else a TypeError."""
    if not isinstance(config, TrainConfig):
        raise TypeError(f"'config' must be a TrainConfig, got {type(config).__name__} instead")
    return config


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _flag_spec(f) -> dict[str, Any]:
    """argparse keyword arguments for one TrainConfig field (see the module docstring for the rules)."""
    meta = f.metadata
    if "help" not in meta:
        raise TypeError(f"TrainConfig field '{f.name}' has no help text (metadata['help'])")
    default = f.default
    spec: dict[str, Any] = {"dest": f.name, "default": default,
                            "help": meta["help"].replace("%", "%%") + " (default: %(default)s)"}
    element: Callable[[str], Any] | None = meta.get("type")
    if isinstance(default, bool):
        spec["action"] = argparse.BooleanOptionalAction
    elif isinstance(default, (tuple, list)) or meta.get("nargs") == "+":
        spec["nargs"] = "+"
        if element is None:
            if not default:
                raise TypeError(f"TrainConfig field '{f.name}': give metadata['type'] for an empty default")
            element = type(default[0])
        spec["type"] = element
    else:
        spec["type"] = element or type(default)
    return spec


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """Add one flag per :class:`TrainConfig` field to ``parser`` (``--field-name``, help from the field's metadata).

    Args:
        parser: the parser (or sub-parser, or argument group) to add the flags to.
    """
    if not hasattr(parser, "add_argument"):
        raise TypeError(f"'parser' must be an argparse parser or argument group, got {type(parser).__name__} instead")
    for f in fields(TrainConfig):
        spec = _flag_spec(f)
        parser.add_argument(_flag(f.name), **spec)


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The :class:`TrainConfig` of parsed flags (from a parser given :func:`add_config_arguments`).

    Sequences become tuples, as the defaults are; other attributes of ``args`` (a sub-command's own flags) are
    ignored. The config is not validated here: :func:`torchsil.training.pipeline.train` does that.

    Args:
        args: the namespace ``parser.parse_args()`` returned.

    Returns:
        the config.
    """
    if not isinstance(args, argparse.Namespace):
        raise TypeError(f"'args' must be an argparse.Namespace, got {type(args).__name__} instead")
    missing = [f.name for f in fields(TrainConfig) if not hasattr(args, f.name)]
    if missing:
        raise ValueError(f"'args' lacks the TrainConfig flags {missing}; build the parser with add_config_arguments")
    values = {}
    for f in fields(TrainConfig):
        v = getattr(args, f.name)
        values[f.name] = tuple(v) if isinstance(v, list) else v
    return TrainConfig(**values)
