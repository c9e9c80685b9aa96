"""Parameters of an imaging domain: the organ's shape and tissue, the light and the sensor.

Two presets live in conf/domain/: `phantom` (the paper's silicone EGD simulator) and `ex_vivo` (the real pig
stomachs). The YAML files are the single source of the values; this class only names and checks them.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any


@dataclass(frozen=True)
class Domain:
    name: str
    # geometry of the cavity (metres)
    axes_m: tuple[float, float, float]
    axes_jitter: float
    shape_variation: float
    fold_count: tuple[int, int]
    fold_amplitude_m: float
    fold_sharpness: float
    fold_meander_rad: float
    relief_amplitude_m: float
    relief_frequency: float
    deformation_amplitude: float
    deformation_period_s: float
    # tissue appearance (linear RGB albedo)
    base_color: tuple[float, float, float]
    secondary_color: tuple[float, float, float]
    color_variation: float
    mottling: float
    mottling_frequency: float
    vessel_contrast: float
    vessel_width: float
    vessel_color: tuple[float, float, float]
    specular_strength: float
    shininess: float
    wetness_patchiness: float
    # light and sensor
    light_power: float
    led_falloff: float
    vignetting: float
    noise_shot: float
    noise_read: float
    exposure_time_s: float
    blur_samples: int
    jpeg_quality: int | None

    def __post_init__(self) -> None:
        for name, value in vars(self).items():  # configs give lists; frozen dataclasses must stay hashable
            if isinstance(value, list):
                object.__setattr__(self, name, tuple(value))
        if any(a <= 0 for a in self.axes_m) or len(self.axes_m) != 3:
            raise ValueError(f"domain {self.name}: axes_m must be three positive lengths, got {self.axes_m}")
        if not 0 <= self.deformation_amplitude < 0.1:
            raise ValueError(
                f"domain {self.name}: deformation_amplitude must be in [0, 0.1) (a fraction of the radius)"
            )
        if self.jpeg_quality is not None and not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"domain {self.name}: jpeg_quality must be null or in 1..100")
        if self.blur_samples < 1:
            raise ValueError(f"domain {self.name}: blur_samples must be >= 1")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
