"""The generator's player styles, mirroring the paper's three players."""

from __future__ import annotations

import dataclasses

from tennislab.humanoid.skeleton import BodyShape


@dataclasses.dataclass(frozen=True)
class Style:
    code: str
    player: str
    handedness: str
    backhand: str
    shape: BodyShape
    slice_rate: float
    """share of backhand-side balls answered with a slice"""


STYLES: dict[str, Style] = {
    "rh1": Style("rh1", "gen-rh1", "right", "one", BodyShape(height_m=1.85, mass_kg=85.0), slice_rate=0.3),
    "rh2": Style("rh2", "gen-rh2", "right", "two", BodyShape(height_m=1.88, mass_kg=77.0), slice_rate=0.12),
    "lh2": Style("lh2", "gen-lh2", "left", "two", BodyShape(height_m=1.85, mass_kg=85.0, arm_scale=1.02), slice_rate=0.15),
}
