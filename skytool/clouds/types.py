"""Cloud types, their label ids and their optical properties.

Label ids are shared by everything that labels pixels (the renderer's label channel, ``classify``):
0 clear, 1 cumulus, 2 stratocumulus, 3 cirrus, 4 overcast (stratus), 255 masked.

Optics (the project's domain notes, with the sources below): water droplets scatter with a
Henyey-Greenstein + Draine blend whose parameters follow from the droplet diameter d (Jendersie &
d'Eon 2023, "An approximate Mie scattering function for fog and cloud rendering", fit for
5 um <= d <= 50 um); their single-scattering albedo at 550 nm is 0.9999996, and the extinction per
liquid water content is 0.157 m-1 per g m-3 at r_eff = 10 um. Ice (cirrus) scatters with one
Henyey-Greenstein lobe of g = 0.78 (crystals, not spheres; the literature's 0.75-0.8) and has an
optical depth of 0.03-3. Optics travel as :class:`Optics`, checked when made.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

CLEAR, CUMULUS, STRATOCUMULUS, CIRRUS, STRATUS, MASKED = 0, 1, 2, 3, 4, 255
LABEL_NAMES = {
    CLEAR: "clear",
    CUMULUS: "cumulus",
    STRATOCUMULUS: "stratocumulus",
    CIRRUS: "cirrus",
    STRATUS: "overcast",
}

PHASE_HG, PHASE_MIE = 0, 1
PHASES = {"hg": PHASE_HG, "mie": PHASE_MIE}


def mie_blend(diameter_um: float) -> dict[str, float]:
    """HG + Draine blend parameters for water droplets of diameter ``diameter_um`` (5-50 um)."""
    d = float(diameter_um)
    if not 5.0 <= d <= 50.0:
        raise ValueError(f"droplet diameter {d:g} um is outside the fit's range [5, 50] um")
    return {
        "g_hg": math.exp(-0.0990567 / (d - 1.67154)),
        "g_draine": math.exp(-2.20679 / (d + 3.91029) - 0.428934),
        "alpha": math.exp(3.62489 - 8.29288 / (d + 5.52825)),
        "w_draine": math.exp(-0.599085 / (d - 0.641583) - 0.665888),
    }


#: The optics fields each phase function needs, beyond name, label, phase and albedo.
PHASE_FIELDS = {"hg": ("g",), "mie": ("droplet_diameter_um", "g_hg", "g_draine", "alpha", "w_draine")}


@dataclass(frozen=True)
class Optics:
    """What the renderer needs of a cloud type: its label id, its phase function (``hg``: one
    Henyey-Greenstein lobe of mean cosine ``g``; ``mie``: the HG + Draine blend of :func:`mie_blend`)
    and its single-scattering albedo. Checked when made: a value out of its range is a ValueError that
    names it."""

    name: str
    label: int
    phase: str
    single_scattering_albedo: float
    g: float = 0.0
    droplet_diameter_um: float = 0.0
    g_hg: float = 0.0
    g_draine: float = 0.0
    alpha: float = 0.0
    w_draine: float = 0.0

    def __post_init__(self) -> None:
        if self.phase not in PHASES:
            raise ValueError(f"optics of {self.name!r}: phase must be one of {', '.join(PHASES)}, got {self.phase!r}")
        if self.label not in LABEL_NAMES or self.label == CLEAR:
            raise ValueError(f"optics of {self.name!r}: label must be a cloud label 1-4, got {self.label!r}")
        checks = [("single_scattering_albedo", 0.0, 1.0)]
        checks += [("g", -1.0, 1.0)] if self.phase == "hg" else [
            ("g_hg", -1.0, 1.0), ("g_draine", -1.0, 1.0), ("alpha", 0.0, 1e6), ("w_draine", 0.0, 1.0)
        ]  # fmt: skip
        for key, lo, hi in checks:
            value = getattr(self, key)
            if not (isinstance(value, int | float) and math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"optics of {self.name!r}: {key} must be in [{lo:g}, {hi:g}], got {value!r}")

    def to_dict(self) -> dict[str, Any]:
        """The fields the phase function uses, as a clouds.npz header records them."""
        keys = ("name", "label", "phase", "single_scattering_albedo", *PHASE_FIELDS[self.phase])
        return {k: getattr(self, k) for k in keys}

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> Optics:
        """Optics from a header's record; an unknown or missing field is a ValueError that names it."""
        if not isinstance(values, dict):
            raise ValueError(f"optics must be a table of fields, got {type(values).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"optics: unknown field(s) {', '.join(unknown)}")
        needed = ("name", "label", "phase", "single_scattering_albedo", *PHASE_FIELDS.get(values.get("phase", ""), ()))
        missing = [k for k in needed if k not in values]
        if missing:
            raise ValueError(f"optics of {values.get('name')!r}: missing {', '.join(missing)}")
        return cls(**values)

    def with_(self, **changes: Any) -> Optics:
        """A copy with ``changes``, checked again."""
        return replace(self, **changes)


def as_optics(value: Optics | dict[str, Any]) -> Optics:
    return value if isinstance(value, Optics) else Optics.from_dict(value)


def mean_cosine(optics: Optics | dict[str, Any]) -> float:
    """The mean scattering cosine of a type's phase function (HG: g; HG + Draine: the blend's).

    Draine's phase function has the mean cosine g (1 + alpha (3 + 2 g^2) / 5) / (1 + alpha (1 + 2 g^2) / 3).
    """
    o = as_optics(optics)
    if o.phase != "mie":
        return float(o.g)
    g, alpha = o.g_draine, o.alpha
    draine = g * (1 + alpha * (3 + 2 * g * g) / 5) / (1 + alpha * (1 + 2 * g * g) / 3)
    return (1 - o.w_draine) * o.g_hg + o.w_draine * draine


@dataclass(frozen=True)
class CloudType:
    """One cloud type: its label id, its optics and its typical geometry (used by ``make-clouds``).

    ``extinction`` [m-1] is the typical extinction coefficient inside the cloud; ``base`` and
    ``thickness`` [m] are above the curved ground.
    """

    name: str
    label: int
    phase: str  # "hg" or "mie"
    g: float  # HG asymmetry (phase "hg")
    droplet_diameter_um: float  # phase "mie"
    single_scattering_albedo: float
    extinction: float
    base: float
    thickness: float

    def optics(self) -> Optics:
        """What the renderer needs: phase kind and parameters, single-scattering albedo."""
        base = Optics(self.name, self.label, self.phase, self.single_scattering_albedo)
        if self.phase == "mie":
            return base.with_(droplet_diameter_um=self.droplet_diameter_um, **mie_blend(self.droplet_diameter_um))
        return base.with_(g=self.g)

    def describe(self) -> dict[str, Any]:
        return asdict(self)


TYPES: dict[str, CloudType] = {
    # LWC about 0.5 g m-3 at r_eff 10 um: 0.08 m-1 (DOMAIN.md: 80-160 km-1)
    "cumulus": CloudType("cumulus", CUMULUS, "mie", 0.0, 20.0, 0.9999996, 0.08, 1200.0, 1200.0),
    # a 400 m layer of optical depth about 25 (DOMAIN.md: about 62 km-1)
    "stratocumulus": CloudType("stratocumulus", STRATOCUMULUS, "mie", 0.0, 20.0, 0.9999996, 0.062, 1500.0, 400.0),
    # optical depth about 0.6 over 1.5 km (DOMAIN.md: 0.03-3; heights 7-20 km)
    "cirrus": CloudType("cirrus", CIRRUS, "hg", 0.78, 0.0, 0.9999, 4.0e-4, 9000.0, 1500.0),
    # a continuous low layer, optical depth about 20, r_eff 8 um
    "stratus": CloudType("stratus", STRATUS, "mie", 0.0, 16.0, 0.9999996, 0.04, 500.0, 500.0),
}


def cloud_type(name: str) -> CloudType:
    key = "stratus" if name == "overcast" else name
    if key not in TYPES:
        raise ValueError(f"unknown cloud type {name!r}; known: {', '.join(TYPES)}")
    return TYPES[key]
