"""World files: the typed schema of ``configs/worlds/*.yaml``.

A world file says what a scene is made of (ground materials, sun, how many
targets, distractors and occluders of which styles and colours); a seed turns it
into one layout. ``objects`` pins objects at given places on top of (or instead
of, with counts of 0) the random ones. Errors name the file, the field and the
reason (:class:`vantage_shared.configfile.ConfigError`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator, model_validator

from flightsim.world.ground import MATERIALS
from flightsim.world.meshes import CAR_STYLES, DISTRACTOR_STYLES, TREE_STYLES
from vantage_shared.configfile import StrictModel, load_yaml

WORLD_DIR = Path(__file__).resolve().parents[2] / "configs" / "worlds"

RGB = tuple[float, float, float]
CAR_LAYOUTS = ("rows", "scattered")
Range = tuple[float, float]


def _check_range(v: Range) -> Range:
    if v[0] > v[1]:
        raise ValueError(f"range [{v[0]}, {v[1]}] has min > max")
    return v


def _nonempty(v: list) -> list:
    if not v:
        raise ValueError("a list to draw from must not be empty")
    return v


def _check_rgb(v: RGB) -> RGB:
    if not all(0.0 <= c <= 1.0 for c in v):
        raise ValueError("colour components must be in [0, 1]")
    return v


class PatchConfig(StrictModel):
    material: str
    center_ne_m: tuple[float, float]
    size_m: tuple[float, float] = Field(description="(along, across) m")
    yaw_deg: float = 0.0

    @field_validator("material")
    @classmethod
    def _material(cls, v: str) -> str:
        if v not in MATERIALS:
            raise ValueError(f"unknown material {v!r}; known: {', '.join(sorted(MATERIALS))}")
        return v

    @field_validator("size_m")
    @classmethod
    def _size(cls, v: tuple[float, float]) -> tuple[float, float]:
        if min(v) <= 0:
            raise ValueError("patch sizes must be > 0")
        return v


class GroundConfig(StrictModel):
    base: str | list[str] = Field("grass", description="a material, or a list of them: "
                                  "each seed takes one (WorldConfig.for_seed)")
    patches: list[PatchConfig] = []
    random_patches: int = Field(0, ge=0, le=50)
    patch_materials: list[str] = ["dirt"]
    parking_lot: bool = Field(True, description="asphalt with bay markings under car rows")
    texture_size: Literal[512, 1024, 2048, 4096] = 2048

    @field_validator("base")
    @classmethod
    def _base(cls, v: str | list[str]) -> str | list[str]:
        if isinstance(v, list):
            return [PatchConfig._material(m) for m in _nonempty(v)]
        return PatchConfig._material(v)

    @field_validator("patch_materials")
    @classmethod
    def _mats(cls, v: list[str]) -> list[str]:
        return [PatchConfig._material(m) for m in v]


class SunConfig(StrictModel):
    azimuth_deg: Range = (120.0, 240.0)  # from north, clockwise; drawn per seed
    elevation_deg: Range = (30.0, 65.0)
    shadow_strength: float = Field(0.55, ge=0, le=1)

    _r1 = field_validator("azimuth_deg", "elevation_deg")(_check_range)

    @field_validator("elevation_deg")
    @classmethod
    def _elev(cls, v: Range) -> Range:
        if not (5.0 <= v[0] and v[1] <= 90.0):
            raise ValueError("sun elevation must be within [5, 90] deg")
        return v


class PopulationConfig(StrictModel):
    cars: int = Field(6, ge=0, le=200)
    persons: int = Field(8, ge=0, le=200)
    persons_beside_cars: float = Field(0.0, ge=0, le=1, description=(
        "share of the persons placed by a car (0.4-1.5 m from its side, front or "
        "back), as people at a car park are; the others stand anywhere"))
    trees: int = Field(12, ge=0, le=500)
    hedges: int = Field(3, ge=0, le=100)
    walls: int = Field(2, ge=0, le=100)
    buildings: int = Field(2, ge=0, le=50)
    distractors: int = Field(12, ge=0, le=500)


class StylesConfig(StrictModel):
    car_styles: list[str] = ["saloon", "hatchback", "suv"]
    car_colors: list[RGB] = [(0.8, 0.1, 0.1), (0.1, 0.2, 0.6), (0.9, 0.9, 0.9), (0.1, 0.1, 0.1)]
    car_color_jitter: float = Field(0.08, ge=0, le=0.5)
    shirt_colors: list[RGB] = [(0.8, 0.2, 0.2), (0.2, 0.4, 0.8), (0.9, 0.9, 0.9)]
    trouser_colors: list[RGB] = [(0.15, 0.2, 0.4), (0.2, 0.2, 0.2), (0.5, 0.45, 0.35)]
    person_height_m: Range = (1.5, 1.95)
    child_height_m: Range = (0.95, 1.35)
    child_fraction: float = Field(0.2, ge=0, le=1)
    walking_fraction: float = Field(0.5, ge=0, le=1)
    tree_styles: list[str] = ["deciduous"]
    greens: list[RGB] = [(0.2, 0.4, 0.15), (0.25, 0.45, 0.2)]
    wall_colors: list[RGB] = [(0.6, 0.58, 0.55), (0.55, 0.3, 0.22)]
    building_colors: list[RGB] = [(0.85, 0.8, 0.7), (0.7, 0.72, 0.75)]
    distractor_styles: list[str] = list(DISTRACTOR_STYLES)

    _ranges = field_validator("person_height_m", "child_height_m")(_check_range)

    @field_validator("car_colors", "shirt_colors", "trouser_colors", "greens", "wall_colors",
                     "building_colors")
    @classmethod
    def _colors(cls, v: list[RGB]) -> list[RGB]:
        if not v:
            raise ValueError("needs at least one colour")
        return [_check_rgb(c) for c in v]

    @field_validator("car_styles")
    @classmethod
    def _car_styles(cls, v: list[str]) -> list[str]:
        return _known(v, CAR_STYLES, "car style")

    @field_validator("tree_styles")
    @classmethod
    def _tree_styles(cls, v: list[str]) -> list[str]:
        return _known(v, TREE_STYLES, "tree style")

    @field_validator("distractor_styles")
    @classmethod
    def _dis_styles(cls, v: list[str]) -> list[str]:
        return _known(v, DISTRACTOR_STYLES, "distractor style")


def _known(v: list[str], known, what: str) -> list[str]:
    if not v:
        raise ValueError(f"needs at least one {what}")
    for s in v:
        if s not in known:
            raise ValueError(f"unknown {what} {s!r}; known: {', '.join(sorted(known))}")
    return v


class OcclusionConfig(StrictModel):
    """Occluders (trees, hedges, walls) set beside targets so that each such
    target is partly hidden from some directions."""

    fraction: float = Field(0.5, ge=0, le=1, description="share of targets given an occluder")
    distance_m: Range = (1.5, 4.0)
    kinds: list[Literal["tree", "hedge", "wall"]] = ["tree", "hedge", "wall"]

    _r = field_validator("distance_m")(_check_range)


class ObjectConfig(StrictModel):
    """One pinned object."""

    kind: Literal["car", "person", "tree", "hedge", "wall", "building", "distractor"]
    pos_ne_m: tuple[float, float]
    yaw_deg: float = 0.0
    style: str | None = None  # car style, "standing"/"walking", tree or distractor style
    color: RGB | None = None  # car body / shirt colour
    height_m: float | None = Field(None, gt=0.3, lt=2.5, description="person or wall height")

    @model_validator(mode="after")
    def _style(self) -> ObjectConfig:
        known = {"car": CAR_STYLES, "person": ("standing", "walking"), "tree": TREE_STYLES,
                 "distractor": DISTRACTOR_STYLES}.get(self.kind)
        if self.style is not None and known is not None and self.style not in known:
            raise ValueError(f"unknown {self.kind} style {self.style!r}; known: "
                             f"{', '.join(sorted(known))}")
        if self.color is not None:
            _check_rgb(self.color)
            if self.kind not in ("car", "person"):
                raise ValueError(f"color is for cars and persons, not {self.kind}")
        if self.height_m is not None and self.kind not in ("person", "wall"):
            raise ValueError(f"height_m is for persons and walls, not {self.kind}")
        return self


class WorldConfig(StrictModel):
    name: str = "world"
    extent_m: float = Field(100.0, ge=10, le=1000, description="ground covers ±extent (N, E)")
    spawn_radius_m: float = Field(45.0, gt=0, description="random objects within this radius")
    clear_radius_m: float = Field(6.0, ge=0, description="kept free round home (take-off)")
    car_layout: str | list[str] = Field(
        "rows", description="a layout, or a list of them: each seed takes one")
    ground: GroundConfig = GroundConfig()
    sun: SunConfig = SunConfig()
    population: PopulationConfig = PopulationConfig()
    styles: StylesConfig = StylesConfig()
    occlusion: OcclusionConfig = OcclusionConfig()
    sky_zenith: RGB = (0.32, 0.5, 0.78)
    sky_horizon: RGB = (0.75, 0.8, 0.86)
    haze_m: float = Field(450.0, gt=10)
    objects: list[ObjectConfig] = []

    @field_validator("car_layout")
    @classmethod
    def _layouts(cls, v: str | list[str]) -> str | list[str]:
        for name in _nonempty(v) if isinstance(v, list) else [v]:
            if name not in CAR_LAYOUTS:
                raise ValueError(f"unknown car layout {name!r}; known: {', '.join(CAR_LAYOUTS)}")
        return v

    def for_seed(self, seed: int) -> WorldConfig:
        """The config of the one world ``seed`` makes: each list-valued field
        replaced by one of its values. The seed counts through the combinations,
        ``ground.base`` fastest, then ``car_layout``: any run of consecutive
        seeds as long as the product of the lists' lengths covers every
        combination once (seeds 0-7 for four bases and two layouts). A config
        with no lists comes back as it is, so the worlds it makes do not change."""
        if not isinstance(self.ground.base, list) and not isinstance(self.car_layout, list):
            return self
        k = int(seed)

        def pick(v):
            nonlocal k
            if not isinstance(v, list):
                return v
            k, i = divmod(k, len(v))
            return v[i]

        ground = self.ground.model_copy(update={"base": pick(self.ground.base)})
        return self.model_copy(update={"ground": ground, "car_layout": pick(self.car_layout)})

    @model_validator(mode="after")
    def _fits(self) -> WorldConfig:
        if self.spawn_radius_m > self.extent_m:
            raise ValueError(f"spawn_radius_m ({self.spawn_radius_m}) exceeds extent_m "
                             f"({self.extent_m})")
        return self


def load_world_config(name_or_path: str | Path) -> WorldConfig:
    """``"train"`` → ``configs/worlds/train.yaml``; a path is loaded as is."""
    p = Path(name_or_path)
    if p.suffix not in (".yaml", ".yml"):
        p = WORLD_DIR / f"{name_or_path}.yaml"
    return load_yaml(WorldConfig, p)
