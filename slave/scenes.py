"""Named scenes for the slave world: plain geometry, built into pymunk by ``slave.world``.

Coordinates: the slave world frame of docs/contracts.md (base at the origin,
x forward, y left, z up, metres). Every object stands on the table (z = 0) and
is ``height`` tall; the tip collides with it only while the tip is below that
height (the planar physics ignores z otherwise).

``lee2010`` (the default):

- ``wall``: fixed, face is the plane x = 0.335 m (touched from x < 0.335),
  spanning y in [-0.12, 0.12], 0.02 m thick (x 0.335 ... 0.355), friction 0.3.
- ``box``: movable 0.04 x 0.04 m box, 0.2 kg, centre (0.18, 0.24), friction 0.5,
  sliding on the table with Coulomb friction mu = 0.3 (top-down friction joint).
- ``compliant``: a 0.12 m wide plate on a spring (500 N/m, 5 N s/m, 0.05 kg)
  whose face is the plane y = -0.20 at rest (touched from y > -0.20), spanning
  x in [0.18, 0.30]; it moves along y only, ±0.04 m.

The default operator task (tip from x = 0.28 to a commanded 0.350 near
y = 0 ... 0.06, sliding in y) touches only the wall; the box and the compliant
surface are off its path (nearest: box 0.18 m away in y, plate 0.20 m).

``free``: no objects (the table is always there), for tests.
"""
from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["SceneObject", "Scene", "SCENES", "get_scene", "scene_names"]


@dataclass(frozen=True)
class SceneObject:
    """One object. ``kind``: "static_box" | "box" (movable) | "compliant" (plate on a spring).

    ``center`` (x, y) and ``size`` (extent along x, extent along y) in m; ``angle``
    rad about +z. For "box": ``mass`` kg and ``table_friction`` (Coulomb mu
    against the table). For "compliant": ``mass`` of the plate, ``stiffness``
    N/m, ``damping`` N s/m, ``normal`` (unit, the face's outward direction, the
    axis it moves along) and ``travel`` m each way. ``friction`` is this shape's
    pymunk friction; the tip's is 1.0, so it is the tip-object coefficient
    (pymunk multiplies both shapes' values).
    """

    name: str
    kind: str
    center: tuple[float, float]
    size: tuple[float, float]
    angle: float = 0.0
    height: float = 0.10
    friction: float = 0.3
    mass: float = 0.0
    table_friction: float = 0.3
    stiffness: float = 0.0
    damping: float = 0.0
    normal: tuple[float, float] = (1.0, 0.0)
    travel: float = 0.04

    def as_dict(self) -> dict:
        d = {"name": self.name, "kind": self.kind, "center": list(self.center),
             "size": list(self.size), "angle": self.angle, "height": self.height,
             "friction": self.friction}
        if self.kind == "box":
            d.update(mass=self.mass, table_friction=self.table_friction)
        if self.kind == "compliant":
            d.update(mass=self.mass, stiffness=self.stiffness, damping=self.damping,
                     normal=list(self.normal), travel=self.travel)
        return d


@dataclass(frozen=True)
class Scene:
    """A named set of objects and the arm's home pose (x, y, z, roll)."""

    name: str
    description: str
    objects: tuple[SceneObject, ...] = field(default_factory=tuple)
    home: tuple[float, float, float, float] = (0.28, 0.0, 0.05, 0.0)
    table_z: float = 0.0


_WALL_FACE_X = 0.335
_WALL_THICK = 0.02

LEE2010 = Scene(
    name="lee2010",
    description="Lee et al. 2010 task: a fixed wall at x = 0.335 m in front of the tip, "
                "a movable box and a compliant plate off the task path",
    objects=(
        SceneObject("wall", "static_box", center=(_WALL_FACE_X + _WALL_THICK / 2, 0.0),
                    size=(_WALL_THICK, 0.24), friction=0.3),
        SceneObject("box", "box", center=(0.18, 0.24), size=(0.04, 0.04), friction=0.5,
                    mass=0.2, table_friction=0.3),
        SceneObject("compliant", "compliant", center=(0.24, -0.20 - 0.005), size=(0.12, 0.01),
                    friction=0.4, mass=0.05, stiffness=500.0, damping=5.0,
                    normal=(0.0, 1.0), travel=0.04),
    ),
)

FREE = Scene(name="free", description="no objects, only the table at z = 0")

SCENES: dict[str, Scene] = {s.name: s for s in (LEE2010, FREE)}


def scene_names() -> list[str]:
    return sorted(SCENES)


def get_scene(name: str | Scene) -> Scene:
    """The scene called ``name`` (a :class:`Scene` passes through); ValueError lists the valid names."""
    if isinstance(name, Scene):
        return name
    try:
        return SCENES[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown scene {name!r}; valid scenes: {', '.join(scene_names())}") from None
