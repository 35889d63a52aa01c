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
import os
from dataclasses import dataclass, field, fields
from typing import Any, Callable, NamedTuple, Sequence

from torchsil.runtime.checks import check_param
from torchsil.runtime.conventions import MAX_MOTION_FRAMES

__all__ = ["TrainConfig", "DEFAULT_TRAIN", "DEFAULT_VAL", "DEFAULT_TEST", "add_config_arguments",
           "config_from_args", "parse_damping", "check_config", "Bounds", "ConfigError", "field_bounds",
           "MAX_GRID", "training_renders", "RenderCost", "render_cost", "MAX_TRAIN_RENDERS", "WARN_TRAIN_RENDERS",
           "DEFAULT_TRAIN_RENDERS", "MAX_TRAIN_RENDERS_ENV", "flag_name", "max_train_renders"]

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


class Bounds(NamedTuple):
    """The range of a numeric field (of every element for a sequence field): the one table
    :meth:`TrainConfig.validate` checks, stored beside each field as ``metadata["bounds"]``.

    The upper bounds bound the work (a run's time grows with each of them); the lower ones keep it well-posed.
    """

    kind: type | tuple[type, ...]  # int, or (int, float) for a real number
    low: float | None = None
    high: float | None = None
    low_open: bool = False  # (low, ...: the low end itself is refused


REAL = (int, float)
MAX_GRID = 64  # values per cross-validation grid (nus, beta_x_scales, ...): each value is one more fit per cell
_SEED_MAX = 2 ** 63 - 1


class ConfigError(ValueError):
    """A config value out of its :class:`Bounds` (or otherwise invalid); ``field`` names the field."""

    def __init__(self, field_name: str, message: str):
        super().__init__(message)
        self.field = field_name

    @property
    def flag(self) -> str:
        """The command-line flag of the field (``--obs-nus`` for ``obs_nus``)."""
        return flag_name(self.field)


def _opt(default: Any, help: str, bounds: Bounds | None = None, **meta: Any) -> Any:
    """A dataclass field with its help text, its :class:`Bounds` (numeric fields) and optional flag overrides as
    metadata."""
    return field(default=default, metadata={"help": help, **({"bounds": bounds} if bounds else {}), **meta})


@dataclass
class TrainConfig:
    """Everything that determines a trained model (saved inside model.pt)."""

    train: Sequence[str] = _opt(DEFAULT_TRAIN, "training motions: .bvh or DeepMimic .txt paths or clip names; "
                                "':xN' repeats a looping clip")
    val: str = _opt(DEFAULT_VAL, "validation motion (hyperparameters are chosen on it and on held-out "
                           "training blocks, see holdout_fraction; make it turn)")
    test: str = _opt(DEFAULT_TEST, "test motion (reported only)")
    fps: float = _opt(30.0, "every motion is resampled to this rate; the work grows with it (training frames "
                      "rendered = frames at this rate x views x renders per view, see render_cost)",
        bounds=Bounds(REAL, 1.0, 1000.0))
    views: int = _opt(8, "camera azimuths rendered per training frame, evenly spaced",
        bounds=Bounds(int, 1, 360))
    view_sweep: float = _opt(1.0, "sweep every training sequence's camera azimuth smoothly by up to this fraction "
                             "of half the view spacing (a sinusoid of view_sweep_period_s, its phase set per "
                             "sequence), so the training headings cover the circle between the views; 0: fixed "
                             "views",
        bounds=Bounds(REAL, 0.0, 1.0))
    view_sweep_period_s: float = _opt(4.0, "period (seconds) of the view sweep",
        bounds=Bounds(REAL, 0.0, 3600.0, low_open=True))
    val_azimuth_deg: float = _opt(0.0, "camera azimuth (degrees) of the validation and test renders",
        bounds=Bounds(REAL, -360.0, 360.0))
    image_size: int = _opt(128, "rendered silhouettes are image_size x image_size pixels",
        bounds=Bounds(int, 32, 1024))
    n_points: int = _opt(400, "outline points per silhouette (paper: 400-500)",
        bounds=Bounds(int, 16, 2000))
    codebook_k: int = _opt(100, "shape-context centres (paper: 100)",
        bounds=Bounds(int, 2, 2000))
    dynamics_lams: Sequence[float] | None = _opt(
        None, "lambda grid for the dynamics (eq. 2; relative units; unset: fit_dynamics' own grid)",
        nargs="+", type=float,
        bounds=Bounds(REAL, 0.0, 1e12, low_open=True))
    normalised_kernels: bool = _opt(True, "regress on phi / sum(phi) (never all silent) instead of phi (paper eq. 3)")
    beta_x_scales: Sequence[float] = _opt((0.1, 0.3, 1.0), "multipliers of beta_x0 = 1 / mean ||x_hat - x||^2 of the "
                                          "dynamics, tried by cross-validation",
        bounds=Bounds(REAL, 0.0, 1e6, low_open=True))
    heading_weights: Sequence[float] = _opt((1.0, 10.0, 30.0), "extra beta_x weights on the heading pair "
                                            "(the front/back key) to try",
        bounds=Bounds(REAL, 0.0, 1e6, low_open=True))
    beta_z_scales: Sequence[float] = _opt((30.0, 100.0, 300.0), "multipliers of beta_z0 = 1 / median pairwise "
                                          "||z - z'||^2 to try",
        bounds=Bounds(REAL, 0.0, 1e6, low_open=True))
    obs_beta_z_scales: Sequence[float] = _opt((3.0,), "the same, for the observation-only RVM",
        bounds=Bounds(REAL, 0.0, 1e6, low_open=True))
    nus: Sequence[float] = _opt((3e4, 6e4, 1e5), "bridge sparsity weights nu of the joint regressor to try "
                                "(squared degrees)",
        bounds=Bounds(REAL, 0.0, 1e12, low_open=True))
    obs_nus: Sequence[float] = _opt((3e2, 3e3, 1e4, 1.5e4, 2e4, 2.5e4, 3e4, 4e4),
                                    "the same, for the observation-only RVM",
        bounds=Bounds(REAL, 0.0, 1e12, low_open=True))
    obs_linear_z: str = _opt("choose", "the observation-only RVM's linear-in-z term beside its kernels: 'choose' "
                             "(fit both forms, the validation picks), 'yes' or 'no'")
    dampings: Sequence[str | float] = _opt((0.0, "learned", 0.5), "choices of C: 'learned' or s in [0, 1] "
                                           "(C = s*I)", type=parse_damping)
    sparsity_tolerance: float = _opt(0.05, "take the largest nu whose validation error is within this fraction "
                                     "of the best",
        bounds=Bounds(REAL, 0.0, 1.0))
    n_jitter: int = _opt(2, "artificial x_hat samples per training state (METHOD.md section 4)",
        bounds=Bounds(int, 0, 100))
    jitter_scale: float = _opt(2.0, "spread of the jittered x_hat samples, times the local scatter",
        bounds=Bounds(REAL, 0.0, 100.0))
    tangent_scale: float = _opt(4.0, "extra spread of the jittered samples along the trajectory tangent",
        bounds=Bounds(REAL, 0.0, 100.0))
    closed_loop_rounds: int = _opt(2, "refits on the tracker's own states on the training sequences",
        bounds=Bounds(int, 0, 20))
    val_starts: int = _opt(4, "validation windows, each tracked from its own true first two poses",
        bounds=Bounds(int, 1, 1000))
    val_window: int = _opt(130, "frames per validation window",
        bounds=Bounds(int, 3, MAX_MOTION_FRAMES))
    holdout_fraction: float = _opt(0.2, "model selection: the last fraction of every training motion (of every "
                                   "cycle of a ':xN' loop; all its views) is held out of the regressor fits "
                                   "during the search and tracked closed-loop "
                                   "beside the validation windows (0: the validation sequence only)",
        bounds=Bounds(REAL, 0.0, 0.5))
    holdout_views: int = _opt(2, "model selection: camera azimuths (evenly spread over the training views) at which "
                              "each held-out stretch is tracked",
        bounds=Bounds(int, 1, 360))
    peer_mlp_max_epochs: int = _opt(120, "the MLP peer's epoch cap (early stopping on validation usually ends it "
                                    "sooner; the epochs used are in report.json)",
        bounds=Bounds(int, 1, 100_000))
    hypotheses: int = _opt(20, "multiple-hypothesis tracking: K, for 2K candidate poses per frame (the 2K training "
                            "examples nearest in z, rendered mirrors included, or the K nearest and their copied "
                            "mirrors); the shipped tracker's default mode is offline Viterbi over them",
        bounds=Bounds(int, 1, 1000))
    mirror_examples: bool = _opt(False, "render the front/back mirror of every training pose and keep it among the "
                                        "hypothesis examples, scored by its own silhouette (off: each example's "
                                        "mirror is offered with the example's descriptor; the two tie on held-out "
                                        "clips, see benchmarks/generalisation.py, and off is smaller and faster)")
    hypothesis_examples: int = _opt(0, "training examples the hypothesis model keeps (0: all; a uniform subset "
                                       "otherwise: fewer is smaller and faster, and less accurate)",
        bounds=Bounds(int, 0, 10_000_000))
    max_centres: int = _opt(1000, "candidate basis functions offered to the bridge (subsampled)",
        bounds=Bounds(int, 10, 100_000))
    autoinit_stride: int = _opt(10, "stride of the start frames tried when measuring automatic initialisation",
        bounds=Bounds(int, 1, MAX_MOTION_FRAMES))
    sweep_damping: bool = _opt(False, "also sweep s in [0, 1] on the test set (paper fig. 3)")
    seed: int = _opt(0, "random seed of every stage",
        bounds=Bounds(int, 0, _SEED_MAX))
    device: str = _opt("cpu", "torch device, e.g. cpu or cuda")
    out: str = _opt("runs/default", "output folder (model.pt, report.json, plots)")

    # ---- appearance variation and the real-silhouette domain gap (issue 15). Checked by
    # torchsil.training.domain_gap.check_appearance_config (train() and render_sets call it), not by validate().
    appearance_copies: int = _opt(1, "extra renders of every training motion x view, each copy dressed as "
                                  "appearance_kind says (torchsil.render.variation); 0: capsule bodies only "
                                  "(measured: docs/studies/appearance_tradeoff.md)",
        bounds=Bounds(int, 0, 16))
    appearance_kind: str = _opt("clothed", "what the appearance copies wear: 'sampled' (a random body shape and "
                                "outfit per sequence) or 'clothed' (copy c of N: the average body in everyday "
                                "clothes, ease 0.010-0.020 statures a side from the first copy to the last, and "
                                "shoes; the same person in every sequence of a copy)")
    keep_plain: bool = _opt(True, "with appearance_copies, keep the plain capsule-body renders too")
    augment: str = _opt("none", "mask augmentation of the appearance copies: 'none' or 'real_masks' "
                        "(torchsil.render.augment.REAL_MASKS)")
    appearance_seed: int = _opt(0, "seed of the sampled bodies, outfits and augmentations",
        bounds=Bounds(int, 0, _SEED_MAX))
    real_masks: Sequence[str] = _opt((), "real silhouettes (a folder of mask PNGs or an .npz with 'masks'), any "
                                     "number: report.json 'domain_gap' measures how far they lie from the training z",
                                     nargs="+", type=str)

    def validate(self) -> None:
        """Check every field against its :class:`Bounds` (the table beside the fields, :func:`field_bounds`),
        the choices and the grids' lengths (at most :data:`MAX_GRID` values each).

        Raises:
            ConfigError: a value out of range (a ValueError naming the field and its flag).
            TypeError: a value of the wrong type (naming the field).
        """
        if not self.train:
            raise ConfigError("train", "'train' (--train) must name at least one motion, got none")
        for f in fields(self):
            bounds = f.metadata.get("bounds")
            value = getattr(self, f.name)
            if bounds is None or value is None:
                continue
            if isinstance(value, (tuple, list)):
                if not value or len(value) > MAX_GRID:
                    raise ConfigError(f.name, f"The '{f.name}' parameter ({flag_name(f.name)}) must hold 1 to "
                                              f"{MAX_GRID} values, got {len(value)}")
                for v in value:
                    _check_bounds(f.name, v, bounds)
            else:
                _check_bounds(f.name, value, bounds)
        _check_choice("obs_linear_z", self.obs_linear_z, ("choose", "yes", "no"))
        if not self.dampings or len(self.dampings) > MAX_GRID:
            raise ConfigError("dampings", f"The 'dampings' parameter (--dampings) must hold 1 to {MAX_GRID} "
                                          f"values, got {len(self.dampings)}")
        for s in self.dampings:
            if s != "learned":
                _check_bounds("dampings", s, Bounds(REAL, 0.0, 1.0))


def flag_name(name: str) -> str:
    """The command-line flag of a :class:`TrainConfig` field: ``obs_nus`` → ``--obs-nus``."""
    return "--" + name.replace("_", "-")


def field_bounds() -> dict[str, Bounds]:
    """The table: field name → :class:`Bounds`, for every numeric field of :class:`TrainConfig`."""
    return {f.name: f.metadata["bounds"] for f in fields(TrainConfig) if "bounds" in f.metadata}


def _check_bounds(name: str, value: Any, b: Bounds) -> None:
    """``value`` within ``b`` (NaN and inf fail: every bound is finite); a ConfigError (or a TypeError) naming the
    field and its flag, in the template of :func:`torchsil.runtime.checks.check_param`."""
    kinds = b.kind if isinstance(b.kind, tuple) else (b.kind,)
    if isinstance(value, bool) or not isinstance(value, kinds):
        what = "an int" if kinds == (int,) else "a number"
        raise TypeError(f"The '{name}' parameter ({flag_name(name)}) must be {what}, got {value!r} instead")
    below = b.low is not None and (value < b.low or (b.low_open and value == b.low))
    above = b.high is not None and value > b.high
    if below or above or value != value:
        what = "an int" if kinds == (int,) else "a number"
        lo = "-inf" if b.low is None else _num(b.low)
        hi = "inf" if b.high is None else _num(b.high)
        raise ConfigError(name, f"The '{name}' parameter ({flag_name(name)}) must be {what} in "
                                f"{'(' if b.low_open else '['}{lo}, {hi}], got {value!r} instead")


def _num(v: float) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def _check_choice(name: str, value: Any, choices: Sequence[Any]) -> None:
    try:
        check_param(name, value, choices=choices)
    except ValueError as err:
        raise ConfigError(name, str(err)) from None


# ------------------------------------------------------------------ what a run costs (bounded before any work)
#: the default run (the five DeepMimic clips at 30 fps: 1,335 frames, 8 views, the plain render and one clothed
#: copy) renders 21,360 training silhouettes and trains in about 4 minutes on 2 cores
#: (docs/guides/train_on_your_captures.md). Every stage after rendering grows at least linearly with the number of
#: training silhouettes N (the descriptors, the kernel designs N x max_centres, the closed-loop tracks), some faster
#: (the peers' and the hypothesis model's nearest-neighbour searches).
DEFAULT_TRAIN_RENDERS = 21_360
WARN_TRAIN_RENDERS = 64_000  # 3x the default: tens of minutes; `train` warns (one line) above it
MAX_TRAIN_RENDERS = 250_000  # ~12x the default: an hour at linear cost, hours in practice; `train` refuses above it
MAX_TRAIN_RENDERS_ENV = "TORCHSIL_MAX_TRAIN_RENDERS"  # set it to a larger number to allow a larger run


class RenderCost(NamedTuple):
    """What a config renders: ``frames`` (training motions at ``fps``) × ``views`` × ``per_view`` = ``renders``."""

    frames: int
    views: int
    per_view: int  # renders of one frame from one view: the plain body, the appearance copies, their mirrors
    renders: int
    driver: str  # the flag that raises the count most relative to the default run


def training_renders(config: TrainConfig, frames: int) -> int:
    """Training silhouettes a config renders for ``frames`` training frames (at ``config.fps``, all motions)."""
    return render_cost(config, frames).renders


def render_cost(config: TrainConfig, frames: int) -> RenderCost:
    """The cost of a run before it starts: training frames × views × renders per view (plain + appearance
    copies, doubled with ``mirror_examples``), and the flag that drives it.

    Args:
        config: the settings (``views``, ``appearance_copies``, ``keep_plain``, ``mirror_examples``, ``fps``).
        frames: the training motions' total frame count at ``config.fps`` (frames ∝ fps).

    Example:
        >>> c = render_cost(TrainConfig(), 1335)
        >>> c.renders == DEFAULT_TRAIN_RENDERS, c.per_view
        (True, 2)
        >>> render_cost(TrainConfig(fps=1000.0), 44500).driver
        '--fps'
    """
    per_view = (int(bool(config.keep_plain)) + int(config.appearance_copies)) * (2 if config.mirror_examples else 1)
    renders = int(frames) * int(config.views) * per_view
    default = TrainConfig()
    ratios = {"--fps": config.fps / default.fps, "--views": config.views / default.views,
              "--appearance-copies": (config.appearance_copies + 1) / (default.appearance_copies + 1),
              "--mirror-examples": 2.0 if config.mirror_examples else 1.0,
              "--train": frames * default.fps / (config.fps * 1335.0)}  # the motions' length at 30 fps
    driver = max(ratios, key=lambda k: ratios[k])
    return RenderCost(int(frames), int(config.views), per_view, renders, driver)


def max_train_renders() -> int:
    """:data:`MAX_TRAIN_RENDERS`, or the environment's ``TORCHSIL_MAX_TRAIN_RENDERS`` where set.

    Raises:
        ConfigError: the environment variable is not a positive integer.
    """
    text = os.environ.get(MAX_TRAIN_RENDERS_ENV)
    if text is None:
        return MAX_TRAIN_RENDERS
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise ConfigError("fps", f"{MAX_TRAIN_RENDERS_ENV} must be a positive integer, got {text!r}")
    return n


def check_config(config: Any) -> TrainConfig:
    """``config`` if it is a :class:`TrainConfig` (the stages' first argument), else a TypeError."""
    if not isinstance(config, TrainConfig):
        raise TypeError(f"'config' must be a TrainConfig, got {type(config).__name__} instead")
    return config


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
        parser.add_argument(flag_name(f.name), **spec)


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
