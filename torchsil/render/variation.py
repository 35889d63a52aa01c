"""Bodies that vary like people do: seeded body shapes and outfits for :func:`torchsil.render.body.body_model`.

A :class:`BodyShape` holds multipliers of the default capsule radii (:data:`torchsil.render.body.RADII`, an
average adult); an :class:`Outfit` names clothing and accessories that change the silhouette (skirts and
dresses that fill between the legs, long coats, loose trousers and sleeves, long hair, a bun, a ponytail, a
handbag, a shoulder bag or a backpack). :func:`sample_body_shape` and :func:`sample_outfit` draw them from a
CPU ``torch.Generator``, so a training set can give each sequence its own body and clothes reproducibly.

Anthropometric ranges (the sampled 5th–95th-percentile spans, as ratios to the mean adult; body widths are
what a silhouette shows):

* **height** 0.90–1.10: adult stature, 5th-percentile women 152 cm to 95th-percentile men 187 cm around a
  170 cm mean (ANSUR II, Gordon et al. 2014, *2012 Anthropometric Survey of U.S. Army Personnel*, Natick
  TR-15/007). The renderer frames every body by its stature, so absolute height cannot show; what shows is
  girth *per stature*: every radius is divided by ``height`` (a taller person of the same girth is slimmer).
* **girth** 0.85–1.35 (trunk radii): the waist-to-height ratio of adults spans about 0.40–0.62 (Ashwell &
  Hsieh 2005, *Int. J. Food Sci. Nutr.* 56:303; 0.5 is the usual "keep your waist to less than half your
  height" boundary, above 0.6 is obese); the default trunk is a WHtR of about 0.46.
* **limbs** girth^0.6 × 0.90–1.10 (arm and leg radii): thigh circumference / stature spans 0.30–0.39 and
  upper-arm circumference / stature 0.16–0.22 in ANSUR II, and both grow with trunk girth (r ≈ 0.7).
* **shoulders** 0.90–1.10 (shoulder-corner and clavicle radii, so the trunk's top widens): biacromial
  breadth / stature is 0.22 ± 0.012 (women) and 0.235 ± 0.012 (men) in ANSUR II.
* **hips** 0.90–1.20 × girth^0.5 (hip-corner and pelvis radii): hip breadth / stature 0.20 (men) to 0.23
  (women), ± 0.012, plus soft tissue with girth.
* **head** 0.93–1.07: head breadth 14–16.5 cm (ANSUR II 5th–95th).

Each factor is drawn from a triangular distribution (the mean of two uniforms) over its span, so the
extremes are rarer than the middle, as in a population.

Implements no paper equation: the paper's POSER renders used one body; varying it is our addition.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import torch

from torchsil._checks import check_param

__all__ = ["BodyShape", "Outfit", "sample_body_shape", "sample_outfit", "LEGWEAR", "HAIR", "BAGS"]

LEGWEAR = ("fitted", "loose", "skirt")
HAIR = ("none", "long", "bun", "ponytail")
BAGS = ("none", "handbag", "shoulder_bag", "backpack")

# sampled spans (see the module docstring for their sources)
_HEIGHT = (0.90, 1.10)
_GIRTH = (0.85, 1.35)
_LIMB_JITTER = (0.90, 1.10)
_SHOULDERS = (0.90, 1.10)
_HIPS = (0.90, 1.20)
_HEAD = (0.93, 1.07)
_EASE = (0.005, 0.025)  # clothing thickness per side, statures (see Outfit.ease)
_SHOES = (0.004, 0.012)  # shoe allowance on the foot radii, statures


@dataclass(frozen=True)
class BodyShape:
    """Multipliers of the default capsule radii (1.0 everywhere: the average body of ``body_model``).

    Args:
        height: stature relative to the average; every radius is divided by it (framing hides absolute size).
        girth: trunk radii (torso, neck).
        limbs: arm and leg radii (thigh, shin, upper arm, forearm; hands and feet by its square root).
        shoulders: shoulder-corner and clavicle radii (the trunk's top width).
        hips: hip-corner and pelvis radii (the trunk's bottom width).
        head: head radii.
    """

    height: float = 1.0   # stature / average stature
    girth: float = 1.0    # trunk thickness
    limbs: float = 1.0    # arm and leg thickness
    shoulders: float = 1.0  # shoulder breadth
    hips: float = 1.0     # hip breadth
    head: float = 1.0     # head size

    def __post_init__(self) -> None:
        for f in fields(self):
            check_param(f.name, getattr(self, f.name), kind=(int, float), low=0.5, high=2.0)

    def is_default(self) -> bool:
        return all(float(getattr(self, f.name)) == 1.0 for f in fields(self))


@dataclass(frozen=True)
class Outfit:
    """Clothing and accessories drawn as extra capsules (kinds ``"cloth"``, ``"hair"``, ``"bag"``).

    Args:
        legwear: ``"fitted"`` (the plain legs), ``"loose"`` (trousers as wide at the ankle as at the knee) or
            ``"skirt"`` (a skirt or dress filling between the legs down to ``hem``).
        hem: where a skirt ends, as a fraction of the hip → ankle length (0.45: above the knee, 1: the ankle).
        flare: a skirt's hem radius in statures (0.05: straight, 0.10: wide).
        coat: coat length as a fraction of hip → ankle (0: no coat; a coat fills from the shoulders to its
            hem, between the legs too, and thickens the sleeves).
        looseness: radius multiplier of loose trousers and of coat sleeves (1.0 – 1.6).
        hair: ``"none"``, ``"long"`` (down to the shoulders, behind the head), ``"bun"`` or ``"ponytail"``.
        hair_length: long hair's reach below the crown, in statures (0.15 – 0.32).
        bag: ``"none"``, ``"handbag"`` (hanging from a hand), ``"shoulder_bag"`` (at a hip) or ``"backpack"``.
        bag_side: ``"left"`` or ``"right"`` (handbag and shoulder bag).
        bag_size: bag radius in statures (0.03 – 0.07).
        ease: clothing thickness in statures, added to the radius of the trunk, arms and legs (0: the bare
            capsule body; everyday clothes 0.005 – 0.025, i.e. 1 – 4 cm a side on a 170 cm person).
        shoes: added to the foot radii, in statures (0: bare capsule feet; shoes 0.004 – 0.012).
    """

    legwear: str = "fitted"
    hem: float = 0.55
    flare: float = 0.07
    coat: float = 0.0
    looseness: float = 1.25
    hair: str = "none"
    hair_length: float = 0.22
    bag: str = "none"
    bag_side: str = "right"
    bag_size: float = 0.045
    ease: float = 0.0
    shoes: float = 0.0

    def __post_init__(self) -> None:
        check_param("legwear", self.legwear, choices=LEGWEAR)
        check_param("hem", self.hem, kind=(int, float), low=0.2, high=1.0)
        check_param("flare", self.flare, kind=(int, float), low=0.02, high=0.15)
        check_param("coat", self.coat, kind=(int, float), low=0.0, high=1.0)
        check_param("looseness", self.looseness, kind=(int, float), low=1.0, high=2.0)
        check_param("hair", self.hair, choices=HAIR)
        check_param("hair_length", self.hair_length, kind=(int, float), low=0.1, high=0.4)
        check_param("bag", self.bag, choices=BAGS)
        check_param("bag_side", self.bag_side, choices=("left", "right"))
        check_param("bag_size", self.bag_size, kind=(int, float), low=0.02, high=0.1)
        check_param("ease", self.ease, kind=(int, float), low=0.0, high=0.05)
        check_param("shoes", self.shoes, kind=(int, float), low=0.0, high=0.03)

    def is_plain(self) -> bool:
        return (self.legwear == "fitted" and self.coat == 0.0 and self.hair == "none" and self.bag == "none"
                and self.ease == 0.0 and self.shoes == 0.0)


def _check_generator(generator) -> None:
    if not isinstance(generator, torch.Generator):
        raise TypeError(f"'generator' must be a torch.Generator, got {type(generator).__name__} instead")


def _tri(g: torch.Generator, span: tuple[float, float]) -> float:
    u = torch.rand(2, generator=g, dtype=torch.float64).mean()
    return float(span[0] + (span[1] - span[0]) * u)


def sample_body_shape(generator: torch.Generator) -> BodyShape:
    """A random adult body (ranges and sources in the module docstring).

    Args:
        generator: a CPU ``torch.Generator``; six draws of two uniforms each.

    Returns:
        the body shape.

    Example:
        >>> s = sample_body_shape(torch.Generator().manual_seed(0))
        >>> 0.85 <= s.girth <= 1.35 and 0.9 <= s.height <= 1.1
        True
    """
    _check_generator(generator)
    g = generator
    height = _tri(g, _HEIGHT)
    girth = _tri(g, _GIRTH)
    limbs = girth ** 0.6 * _tri(g, _LIMB_JITTER)
    shoulders = _tri(g, _SHOULDERS)
    hips = _tri(g, _HIPS) * girth ** 0.5
    head = _tri(g, _HEAD)
    return BodyShape(height=height, girth=girth, limbs=limbs, shoulders=shoulders, hips=hips, head=head)


def sample_outfit(generator: torch.Generator, *, p_skirt: float = 0.25, p_loose: float = 0.3,
                  p_coat: float = 0.2, p_long_hair: float = 0.3, p_bun: float = 0.1, p_ponytail: float = 0.1,
                  p_bag: float = 0.35) -> Outfit:
    """Random clothes and accessories.

    Args:
        generator: a CPU ``torch.Generator`` (a fixed number of draws whatever comes out).
        p_skirt, p_loose: probabilities of a skirt / dress and of loose trousers (else fitted legs).
        p_coat: probability of a coat (length 0.3 – 0.8 of hip → ankle).
        p_long_hair, p_bun, p_ponytail: hair style probabilities (the rest: none).
        p_bag: probability of a bag (handbag, shoulder bag, backpack equally likely).

    Returns:
        the outfit.

    Example:
        >>> o = sample_outfit(torch.Generator().manual_seed(0), p_skirt=1.0, p_loose=0.0)
        >>> o.legwear
        'skirt'
    """
    _check_generator(generator)
    for name, p in (("p_skirt", p_skirt), ("p_loose", p_loose), ("p_coat", p_coat), ("p_long_hair", p_long_hair),
                    ("p_bun", p_bun), ("p_ponytail", p_ponytail), ("p_bag", p_bag)):
        check_param(name, p, kind=(int, float), low=0.0, high=1.0)
    if p_skirt + p_loose > 1 + 1e-12:
        raise ValueError(f"'p_skirt' + 'p_loose' must be <= 1, got {p_skirt + p_loose} instead")
    if p_long_hair + p_bun + p_ponytail > 1 + 1e-12:
        raise ValueError(f"'p_long_hair' + 'p_bun' + 'p_ponytail' must be <= 1, got "
                         f"{p_long_hair + p_bun + p_ponytail} instead")
    u = torch.rand(14, generator=generator, dtype=torch.float64).tolist()
    legwear = "skirt" if u[0] < p_skirt else "loose" if u[0] < p_skirt + p_loose else "fitted"
    hair = ("long" if u[1] < p_long_hair else "bun" if u[1] < p_long_hair + p_bun
            else "ponytail" if u[1] < p_long_hair + p_bun + p_ponytail else "none")
    coat = 0.3 + 0.5 * u[3] if u[2] < p_coat else 0.0
    bag = BAGS[1 + min(int(u[5] * 3), 2)] if u[4] < p_bag else "none"
    return Outfit(legwear=legwear, hem=0.4 + 0.6 * u[6], flare=0.05 + 0.05 * u[7], coat=coat,
                  looseness=1.2 + 0.4 * u[8], hair=hair, hair_length=0.15 + 0.17 * u[9], bag=bag,
                  bag_side="left" if u[10] < 0.5 else "right", bag_size=0.035 + 0.03 * u[11],
                  ease=_EASE[0] + (_EASE[1] - _EASE[0]) * u[12], shoes=_SHOES[0] + (_SHOES[1] - _SHOES[0]) * u[13])
